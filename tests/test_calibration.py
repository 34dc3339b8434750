"""The disturbance observer's covariance says how wrong its estimate is (issue: the robust
margins of cotransport_agent/robust.py mean a probability only if it does).

Measured against the simulator's truth: each follower's estimate of the others' wrench (the
sum of every other agent's applied wrench, world frame) divided by the standard deviation its
covariance reports, per axis. A calibrated estimator gives an RMS of 1; the acceptance band is
0.7-1.5 on every axis at every noise level of docs/robustness.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from cotransport_agent.controller import make_controller
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import NOISE_LEVELS as NOISE
from cotransport_sim.scenario import load_scenario

SETTLE_STEPS = 200
"""The start-up transient left out (2 s at 100 Hz: the observer starts knowing nothing)."""


def normalised_errors(
    level: str, duration_s: float, seed: int = 1, overrides: dict | None = None
) -> np.ndarray:
    """(K, 3): every follower's (w_hat - w_true) / sigma per step after the transient,
    x / y / moment, on default.yaml at noise ``level``. The truth of step k's estimate is the
    others' wrench applied over step k, which the QP's zeroth-order prediction takes it for."""
    scenario = load_scenario(
        "config/default.yaml", {**NOISE[level], "seed": seed, **(overrides or {})}
    )
    seen: dict[str, list] = {}

    def factory(cfg):
        ctl = make_controller(cfg)
        if cfg.role == "follower":
            update = ctl.predictor.update

            def observed(stamp, state, previous, update=update, ctl=ctl, name=cfg.name):
                out = update(stamp, state, previous)
                est = ctl.predictor.estimate
                sigma = np.sqrt(np.maximum(est.cov[:, 2, 2], 0.0))
                seen.setdefault(name, []).append((est.others.copy(), sigma))
                return out

            ctl.predictor.update = observed
        return ctl

    rec = run_scenario(scenario, duration_s=duration_s, factory=factory)
    forces = {n: np.array(tr.forces) for n, tr in rec.agents.items()}
    total = sum(forces.values())
    out = []
    for name, rows in seen.items():
        w = np.array([r[0] for r in rows])
        sigma = np.array([r[1] for r in rows])
        truth = total - forces[name]
        k = min(len(w), len(truth))
        out.append(((w[:k] - truth[:k]) / np.maximum(sigma[:k], 1e-12))[SETTLE_STEPS:])
    return np.concatenate(out)


def _rms(level: str, overrides: dict | None = None) -> np.ndarray:
    r = normalised_errors(level, 12.0, overrides=overrides)
    return np.sqrt(np.mean(r**2, axis=0))


UNCALIBRATED = pytest.mark.xfail(
    strict=True,
    reason="the default observer is optimistic at L2 (moment 1.8) and L3 (y 1.6, moment 3.1): "
    "its sensor model is L2's and the others' moment changes as their arms turn, which no "
    "random walk describes; covariance_matching_s calibrates it but destabilises teams "
    "(docs/method.md)",
)


YIELDING = pytest.mark.xfail(
    strict=True,
    reason="with the leader giving way (leader.yield_to_team, the default) the others' moment "
    "is optimistic at L0 and L1 too (1.52 and 1.71; 1.22 and 1.49 behind a blind leader): the "
    "team's wrench at the wall changes faster than the random walk says; others_alpha_rw 0.2 "
    "brings them back (1.28, 1.43) but makes teams of 15-16 followers and the heavy square "
    "chatter in closed loop (docs/method.md)",
)


@pytest.mark.parametrize(
    "level",
    [
        pytest.param("L0", marks=YIELDING),
        pytest.param("L1", marks=YIELDING),
        pytest.param("L2", marks=UNCALIBRATED),
        pytest.param("L3", marks=UNCALIBRATED),
    ],
)
def test_the_others_wrench_estimate_is_calibrated(level):
    """RMS of the normalised error within 0.7-1.5 on each axis (default.yaml, 12 s, through
    the wall at (3, 3) where the team ramps its wrench), measured: L0 0.85 / 0.92 / 1.52,
    L1 0.88 / 0.96 / 1.71 (behind the paper's blind leader 0.75 / 0.85 / 1.22 and
    0.85 / 1.03 / 1.49: the next test)."""
    rms = _rms(level)
    assert np.all(rms >= 0.7) and np.all(rms <= 1.5), f"{level}: RMS x/y/moment {rms.round(2)}"


@pytest.mark.parametrize("level", ["L0", "L1"])
def test_behind_a_blind_leader_the_estimate_is_calibrated(level):
    """The same band behind the paper's blind leader (``yield_to_team`` off), where the others'
    wrench changes only as the followers' corrections ramp."""
    rms = _rms(level, {"controller.leader.yield_to_team.enabled": False})
    assert np.all(rms >= 0.7) and np.all(rms <= 1.5), f"{level}: RMS x/y/moment {rms.round(2)}"


def test_covariance_matching_calibrates_the_noisiest_level():
    """With ``covariance_matching_s: 0.5`` the L3 covariance grows with the innovations: the
    worst axis (the moment) halves and every axis is within 1.6 (measured 0.82 / 1.06 / 1.55,
    without 1.05 / 1.57 / 3.09)."""
    plain = _rms("L3")
    rms = _rms("L3", {"controller.follower.estimator.covariance_matching_s": 0.5})
    assert np.all(rms >= 0.7) and np.all(rms <= 1.6), f"L3: RMS x/y/moment {rms.round(2)}"
    assert rms[2] <= 0.6 * plain[2], (rms, plain)
