"""Bad commands never reach the physics: they are refused, counted and logged once."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cotransport_agent.controller import make_controller
from cotransport_agent.observation import Command
from cotransport_msgs_py.types import Wrench
from cotransport_sim.episode import Episode
from cotransport_sim.recording import command_limits, compute_metrics
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario


class Faulty:
    """Wraps a controller; every ``every``-th step its wrench is replaced by ``bad``."""

    def __init__(self, cfg, bad: Wrench, every: int) -> None:
        self.inner, self.bad, self.every, self.k = make_controller(cfg), bad, every, 0
        self.name = self.inner.name

    def reset(self) -> None:
        self.inner.reset()

    def step(self, obs):
        cmd = self.inner.step(obs)
        self.k += 1
        if self.k % self.every:
            return cmd
        w = Wrench(self.bad.fx, self.bad.fy, self.bad.mz, obs.stamp_ns)
        return Command(cmd.u, w, cmd.diagnostics)


def run_with(bad: Wrench, every: int = 10, steps: int = 200):
    def factory(cfg):
        return Faulty(cfg, bad, every) if cfg.name == "follower_1" else make_controller(cfg)

    sc = load_scenario(DEFAULT_CONFIG)
    return compute_metrics(run_scenario(sc, duration_s=steps / 100, factory=factory)), sc


@pytest.mark.parametrize(
    "bad",
    [
        Wrench(math.nan, 0.0, 0.0),
        Wrench(0.0, math.inf, 0.0),
        Wrench(0.0, 0.0, -math.inf),
        Wrench(1e4, 0.0, 0.0),  # far beyond 2 x 100 N
        Wrench(0.0, 0.0, 500.0),  # a moment no two 100 N points can make
    ],
)
def test_bad_commands_are_rejected_counted_and_logged_once(bad, capsys):
    m, _ = run_with(bad)
    assert m["status"] == "completed"
    assert m["agents"]["follower_1"]["rejected_commands"] == 20
    assert m["rejected_commands"] == 20
    assert all(a["rejected_commands"] == 0 for n, a in m["agents"].items() if n != "follower_1")
    assert m["force_within_bound"]
    err = capsys.readouterr().err
    assert err.count("follower_1: command rejected") == 1


def test_the_world_applies_zero_for_a_rejected_step():
    sc = load_scenario(DEFAULT_CONFIG)
    ep = Episode(sc)
    ep.step({"follower_1": Wrench(math.nan, 1.0, 0.0, 0)})
    applied = ep.steps[-1].applied["follower_1"]
    assert (applied.fx, applied.fy, applied.mz) == (0.0, 0.0, 0.0)
    assert ep.steps[-1].truth.state.is_finite() and ep.status == "completed"
    assert ep.rejected["follower_1"] == 1


def test_command_limits_hand_worked():
    """Two points of 100 N: at most 200 N of force and (|a1| + |a2|) 100 N m of moment."""
    limits = command_limits(load_scenario(DEFAULT_CONFIG))
    f_max, m_max = limits["follower_1"]  # attachments (0.15, 0.4) and (-0.15, 0.4)
    assert f_max == 200.0
    assert m_max == pytest.approx(2 * math.hypot(0.15, 0.4) * 100.0)
    ep = Episode(load_scenario(DEFAULT_CONFIG))
    at_bound = Wrench(200.0 / math.sqrt(2), 200.0 / math.sqrt(2), m_max, 0)
    assert ep.screen("follower_1", at_bound) == at_bound
    beyond = Wrench(200.0 * (1 + 1e-3), 0.0, 0.0, 0)
    assert ep.screen("follower_1", beyond).as_array().tolist() == [0.0, 0.0, 0.0]
    unbounded = load_scenario(DEFAULT_CONFIG, {"controller.follower.max_point_force_n": None})
    assert command_limits(unbounded)["follower_1"] is None
    assert np.isfinite(list(limits["leader"])).all()
