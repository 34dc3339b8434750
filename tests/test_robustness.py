"""Robust safety (beyond the paper) in closed loop, on shortened runs and a few seeds.

The full tables (30 s, all seeds, every scene) are in docs/robustness.md, made by
docs/sweeps/robustness.sh; these tests assert the same claims where a short run shows them.
The default course meets its first obstacle, the wall at (3, 3), at about 5-8 s.
"""

from __future__ import annotations

import pytest

from cotransport_sim.recording import compute_metrics
from cotransport_sim.run import run_scenario
from cotransport_sim.safety import is_safe, safety_failures
from cotransport_sim.scenario import CONFIG_DIR, DEFAULT_CONFIG, NOISE_LEVELS, load_scenario

pytestmark = pytest.mark.slow

L2 = NOISE_LEVELS["L2"]
L3 = NOISE_LEVELS["L3"]


def metrics(overrides=None, duration=9.0, seed=1, config=DEFAULT_CONFIG):
    return compute_metrics(
        run_scenario(load_scenario(config, overrides or {}), duration_s=duration, seed=seed)
    )


@pytest.mark.parametrize("seed", [1, 2])
def test_default_scene_at_l2_is_safe_and_smooth(seed):
    """The issue's bound on the follower force variation at L2 (<= 60 N/s) is over the whole
    30 s run (measured: at most 44 N/s over seeds 1-10). Over the first 9 s alone, the wall
    included, it is 57-62 N/s since trust starts alone (40 N/s from n - 1)."""
    m = metrics(L2, duration=30.0, seed=seed)
    assert is_safe(m), safety_failures(m)
    assert m["force_within_bound"] and m["saturation_s"] == 0.0
    assert m["max_follower_force_tv_nps"] <= 60.0
    assert m["tracking_rmse_m"] <= 0.8
    assert m["qp_failures"] == 0


def test_default_scene_at_l3_is_safe():
    m = metrics(L3, seed=3)
    assert is_safe(m), safety_failures(m)


def test_the_paper_reading_diverges_under_velocity_noise_where_the_default_does_not():
    """The issue's first measurement: noise.odom.velocity_std = 0.02 alone, seed 7. The
    literal method (config/paper.yaml) is unbounded and diverges within 3 s; the default
    completes with every force within its bound."""
    noise = {"noise.odom.velocity_std": 0.02}
    paper = metrics(noise, duration=3.0, seed=7, config=CONFIG_DIR / "paper.yaml")
    assert paper["status"] == "diverged"
    m = metrics(noise, duration=3.0, seed=7)
    assert m["status"] == "completed" and m["force_within_bound"]
    assert m["peak_force_n"] < 100.0


@pytest.mark.parametrize("mass", [5.0, 60.0])
def test_light_and_heavy_loads_are_safe(mass):
    m = metrics({"load.mass": mass}, seed=7)
    assert is_safe(m), safety_failures(m)


@pytest.mark.parametrize("followers", [1, 15])
def test_generated_teams_of_2_and_16_are_safe_at_l2(followers):
    m = metrics({**L2, "team.followers": followers}, duration=6.0 if followers < 10 else 2.5)
    assert is_safe(m), safety_failures(m)
    assert m["qp_failures"] == 0


def test_a_team_of_16_keeps_its_spin_because_trust_starts_alone():
    """15 followers, noise-free, past the first wall (5.5-7.5 s, seed 1). Trust starting at
    n - 1 (``start: team``, the paper) makes each follower's correction a lag of about 15 steps;
    as trust falls the team's moment oscillates with growing amplitude (±500 N m, true omega
    ±6 rad/s; h_omega < 0 for 1.55 s over 30 s). Starting alone (the default), trust rises only
    as the team shares the correction, and no spin barrier is lost (docs/method.md)."""
    team = {"team.followers": 15}
    m = metrics(team, duration=8.0)
    assert m["barrier_safe"], safety_failures(m)
    assert m["h_omega_violation_s"] == 0.0
    paper_start = metrics({**team, "controller.follower.trust.start": "team"}, duration=8.0)
    assert paper_start["h_omega_violation_s"] > 0.2


def test_a_team_of_12_pushes_smoothly_because_the_assist_is_not_divided_by_falling_trust():
    """Around the obstacles trust is below n - 1 in a team of 12 (it starts at 1 and rises as
    the team shares the correction). Divided by that trust (``nominal_share: trust``) the
    followers' assist grows, and the team fights its own push: split over the expected team
    (the default) it does not. Measured (12 s through the first wall, seed 1): follower force
    variation 24 N/s and peak force 42 N by default, 165 N/s and 183 N divided by trust (30 s
    behind the blind leader: 13 N/s and 26 N against 234 N/s and 147 N; docs/robustness.md)."""
    team = {"team.followers": 11}
    m = metrics(team, duration=12.0)
    assert is_safe(m), safety_failures(m)
    assert m["tracking_rmse_m"] <= 1.0
    by_trust = metrics({**team, "controller.follower.trust.nominal_share": "trust"}, 12.0)
    assert by_trust["max_follower_force_tv_nps"] > 3.0 * m["max_follower_force_tv_nps"]
    assert by_trust["peak_force_n"] > 2.0 * m["peak_force_n"]


@pytest.mark.parametrize(
    "option",
    [
        {"controller.follower.trust.apply_to": "correction"},
        {"controller.follower.trust.predict_with": "applied"},
        {"controller.follower.trust.nominal_share": "trust"},
        {"controller.follower.qp.solver": "osqp"},
        {"controller.follower.qp.max_constraints": 8},
    ],
    ids=["apply_to_correction", "predict_with_applied", "share_by_trust", "osqp", "cut_to_8"],
)
def test_each_trust_and_qp_option_runs_past_the_first_wall_safely(option):
    """The options beside the defaults run in closed loop past the wall at (3, 3): safe, and
    with ``qp.max_constraints: 8`` never more than 8 rows."""
    from cotransport_agent.controller import make_controller

    rows: list[int] = []

    def factory(cfg):
        ctrl = make_controller(cfg)
        if cfg.role == "follower":
            step = ctrl.step

            def counted(obs):
                cmd = step(obs)
                rows.append(cmd.diagnostics["n_constraints"])
                return cmd

            ctrl.step = counted
        return ctrl

    sc = load_scenario(DEFAULT_CONFIG, option)
    rec = run_scenario(sc, duration_s=9.0, seed=1, factory=factory)
    m = compute_metrics(rec)
    assert is_safe(m), safety_failures(m)
    if "controller.follower.qp.max_constraints" in option:
        assert max(rows) == 8  # the nearest 6 h_d pairs kept, beside h_v and h_omega
    else:
        assert max(rows) > 8


UNSEEN = sorted((CONFIG_DIR.parent / "docs" / "sweeps" / "scenes").glob("*.yaml"))


@pytest.mark.parametrize("scene", UNSEEN, ids=[p.stem for p in UNSEEN])
def test_scenes_never_tuned_on_are_safe_at_l2(scene):
    """docs/sweeps/scenes: other loads (a hexagon, a 2 m bar, a triangle, a 1.2 m square), masses
    (5 to 60 kg), team sizes (3 to 10) and obstacle layouts, with the defaults unchanged; each
    run is long enough to come within 0.5 m of its first obstacle (at 2-8 s)."""
    m = metrics(L2, duration=12.0, seed=1, config=scene)
    assert is_safe(m), safety_failures(m)
    assert m["min_clearance_m"] < 0.5
