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


# -- injected faults (faults:) -------------------------------------------------------------------
def world_readings(overrides: dict, steps: int):
    from cotransport_sim.world import World

    w = World()
    out = [w.reset(load_scenario(DEFAULT_CONFIG, overrides))]
    for _ in range(steps):
        out.append(w.step({}))
    return w, out


def test_sensor_delay_hands_out_readings_k_steps_old_stamped_now():
    _, clean = world_readings({}, 12)
    _, late = world_readings({"faults.sensor_delay_steps": 3}, 12)
    for k in range(3, 13):
        for name in clean[k]:
            assert late[k][name].stamp_ns == clean[k][name].stamp_ns
            assert late[k][name].odom == clean[k - 3][name].odom
            for a, b in zip(late[k][name].scans, clean[k - 3][name].scans, strict=True):
                np.testing.assert_array_equal(a.ranges, b.ranges)
                assert a.stamp_ns == clean[k][name].stamp_ns


def test_scan_dropouts_are_seeded_counted_and_leave_the_noise_alone():
    w1, a = world_readings({"faults.scan_dropout_probability": 0.3}, 200)
    w2, _ = world_readings({"faults.scan_dropout_probability": 0.3}, 200)
    _, clean = world_readings({}, 200)
    empty = sum(len(s.ranges) == 0 for r in a for x in r.values() for s in x.scans)
    assert empty == sum(w1.dropped_scans.values()) == sum(w2.dropped_scans.values())
    assert 0.2 < empty / (201 * 3) < 0.4  # three lasers
    for ra, rc in zip(a, clean, strict=True):
        for name in ra:
            assert ra[name].odom == rc[name].odom  # the odometry noise draws are unchanged
            for sa, sc in zip(ra[name].scans, rc[name].scans, strict=True):
                if len(sa.ranges):
                    np.testing.assert_array_equal(sa.ranges, sc.ranges)


def test_a_failed_laser_delivers_empty_scans_from_its_time_on():
    failure = {"faults.laser_failures": [{"agent": "follower_2", "at_s": 0.5}]}
    _, r = world_readings(failure, 100)
    for k, step in enumerate(r):
        (scan,) = step["follower_2"].scans
        assert (len(scan.ranges) == 0) == (k >= 50)
        assert all(len(s.ranges) > 0 for s in step["follower_1"].scans)


def test_odometry_bias_is_added_to_that_agent_only():
    bias = {"faults.odom_bias": [{"agent": "follower_1", "position": [0.1, -0.2], "omega": 0.3}]}
    _, r = world_readings(bias, 5)
    _, clean = world_readings({}, 5)
    for rb, rc in zip(r, clean, strict=True):
        d = rb["follower_1"].odom.as_array() - rc["follower_1"].odom.as_array()
        np.testing.assert_allclose(d, [0.1, -0.2, 0.0, 0.0, 0.0, 0.3], atol=1e-12)
        assert rb["follower_2"].odom == rc["follower_2"].odom


@pytest.mark.parametrize("mode", ["silent", "frozen"])
def test_a_failed_agent_is_silent_or_frozen_from_its_time_on(mode):
    fail = {"faults.agent_failures": [{"agent": "follower_2", "at_s": 1.0, "mode": mode}]}
    sc = load_scenario(DEFAULT_CONFIG, fail)
    rec = run_scenario(sc, duration_s=2.0)
    f = np.array(rec.agents["follower_2"].forces)
    before, after = f[:100], f[100:]
    if mode == "silent":
        assert np.all(after == 0.0) and np.any(before != 0.0)
    else:
        assert np.all(after == before[-1])
    m = compute_metrics(rec)
    assert m["faults"]["failed_steps"] == {"follower_2": 100}
    assert m["faults"]["agent_failures"][0]["mode"] == mode


def test_faults_name_agents_and_lasers_that_exist():
    from cotransport_sim.scenario import ConfigError

    with pytest.raises(ConfigError, match=r"faults.agent_failures\[0\].agent"):
        load_scenario(DEFAULT_CONFIG, {"faults.agent_failures": [{"agent": "nobody"}]})
    with pytest.raises(ConfigError, match=r"faults.laser_failures\[0\].laser"):
        load_scenario(DEFAULT_CONFIG, {"faults.laser_failures": [{"agent": "leader"}]})


# -- run limits --------------------------------------------------------------------------------
def pusher_run(run_options: dict, steps: int = 300):
    """One agent pushing a 1 x 0.5 m load at 20 N towards a wall 1 m ahead."""
    from cotransport_sim.scenario import scenario_from_dict

    data = {
        "timing": {"control_hz": 100, "physics_hz": 1000},
        "world": {"obstacles": [{"type": "segment", "points": [[1.5, -3.0], [1.5, 3.0]]}]},
        "load": {"shape": {"type": "rectangle", "width": 1.0, "height": 0.5}, "mass": 4.0},
        "agents": [{"name": "pusher", "role": "leader", "attachments": [[0.5, 0.1], [0.5, -0.1]]}],
        "controller": {
            "leader": {"trajectory": {"type": "circle", "radius": 1.0, "period_s": 10.0}}
        },
        "run": run_options,
    }

    class Push:
        name = "pusher"

        def __init__(self, cfg) -> None: ...

        def reset(self) -> None: ...

        def step(self, obs):
            return Command(np.zeros(4), Wrench(20.0, 0.0, 0.0, obs.stamp_ns), {})

    rec = run_scenario(scenario_from_dict(data), duration_s=steps / 100, factory=Push)
    return compute_metrics(rec)


def test_a_collision_sets_the_status_and_stop_on_collision_ends_the_run():
    # 1 m to go at 5 m/s^2: contact after about 0.63 s
    m = pusher_run({})
    assert m["status"] == "collision" and m["collisions"] >= 1 and m["steps"] == 300
    ms = pusher_run({"stop_on_collision": True})
    assert ms["status"] == "collision" and ms["collisions"] == 1
    assert 60 <= ms["steps"] <= 66 < 300


def test_divergence_speed_ends_the_run_as_diverged():
    # 5 m/s^2 from rest: 0.75 m/s after 0.15 s, 0.8 m/s after 0.16 s
    m = pusher_run({"divergence_speed_mps": 0.78})
    assert m["status"] == "diverged"
    assert "beyond run.divergence_speed_mps" in m["status_reason"]
    assert m["status_time_s"] == pytest.approx(0.16)
    assert m["steps"] == 16
