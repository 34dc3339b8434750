"""The run verdicts (cotransport_sim.safety) at their boundaries, and the metrics they are
judged on (cotransport_sim.recording): the true barriers, their statistics, the path
deviation, and ``compute_metrics`` on a real closed-loop run against the truth recomputed
here from the record."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_sim.recording import (
    barrier_stats,
    compute_metrics,
    leader_trajectory,
    path_deviation,
    true_barriers,
)
from cotransport_sim.run import run_scenario
from cotransport_sim.safety import (
    H_D_FLOOR,
    H_D_LIMIT_S,
    RATE_LIMIT_S,
    collision_failures,
    is_collision_free,
    is_safe,
    safety_failures,
    verdict,
)
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def clean(**over) -> dict:
    """The metrics of a run that breaks no rule, with ``over`` replacing some of them."""
    m = {
        "status": "completed",
        "collisions": 0,
        "min_clearance_m": 0.31,
        "h_d_violation_s": 0.0,
        "min_h_d": 0.05,
        "h_v_violation_s": 0.0,
        "h_omega_violation_s": 0.0,
    }
    m.update(over)
    return m


# -- safety.py: the rules at their boundaries ----------------------------------------------------
def test_the_documented_limits():
    assert H_D_LIMIT_S == 0.2 and RATE_LIMIT_S == 0.2 and H_D_FLOOR == -0.02
    assert verdict(clean()) == "barrier-safe"
    assert safety_failures(clean()) == [] and collision_failures(clean()) == []


@pytest.mark.parametrize(
    ("key", "passes", "fails", "message"),
    [
        ("h_d_violation_s", 0.2, 0.21, "h_d < 0 for 0.21 s"),
        ("min_h_d", -0.02, -0.0201, "min h_d -0.0201 m^2"),
        ("h_v_violation_s", 0.2, 0.21, "h_v < 0 for 0.21 s"),
        ("h_omega_violation_s", 0.2, 0.21, "h_omega < 0 for 0.21 s"),
    ],
)
def test_barrier_rules_at_their_boundary(key, passes, fails, message):
    """Exactly at the limit passes; just beyond it breaks barrier-safe, not collision-free."""
    ok, bad = clean(**{key: passes}), clean(**{key: fails})
    assert is_safe(ok) and safety_failures(ok) == [] and verdict(ok) == "barrier-safe"
    assert not is_safe(bad)
    assert safety_failures(bad) == [message]
    assert is_collision_free(bad) and collision_failures(bad) == []
    assert verdict(bad) == "collision-free"


def test_the_barrier_time_counts_from_samples_as_the_metrics_do():
    """20 samples below zero at 100 Hz are exactly the 0.2 s allowed (barrier_stats' count
    times dt, at every common rate); 21 are not."""
    for hz in (10, 20, 30, 50, 100, 200, 1000):
        n = round(0.2 * hz)
        h = np.concatenate([np.ones(5), -np.ones(n), np.ones(5)])
        t = barrier_stats(h, 1.0 / hz)["below_zero_s"]
        assert is_safe(clean(h_d_violation_s=t, h_v_violation_s=t, h_omega_violation_s=t)), hz
        t = barrier_stats(np.concatenate([h, [-1.0]]), 1.0 / hz)["below_zero_s"]
        assert not is_safe(clean(h_d_violation_s=t)), hz


def test_several_broken_rules_are_all_listed():
    m = clean(h_d_violation_s=0.5, min_h_d=-0.1, h_v_violation_s=0.3, h_omega_violation_s=1.0)
    assert safety_failures(m) == [
        "h_d < 0 for 0.50 s",
        "min h_d -0.1000 m^2",
        "h_v < 0 for 0.30 s",
        "h_omega < 0 for 1.00 s",
    ]
    assert verdict(m) == "collision-free"


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"collisions": 1}, "1 collisions"),
        ({"min_clearance_m": 0.0}, "clearance not > 0"),
        ({"min_clearance_m": -0.01}, "clearance not > 0"),
        ({"status": "diverged"}, "status diverged"),
        ({"status": "aborted"}, "status aborted"),
        ({"status": "collision"}, "status collision"),
    ],
)
def test_collision_rules(over, message):
    """Touching, zero clearance or an incomplete run: neither collision-free nor barrier-safe,
    even with every barrier within its limits."""
    m = clean(**over)
    assert collision_failures(m) == [message]
    assert safety_failures(m) == [message]
    assert not is_collision_free(m) and not is_safe(m)
    assert verdict(m) == "unsafe"


def test_smallest_positive_clearance_is_collision_free():
    m = clean(min_clearance_m=1e-12)
    assert is_collision_free(m) and is_safe(m)


def test_missing_keys_default_to_passing_but_garbage_fails():
    """A metrics dict without the optional keys (an old run) is judged on what it has; a value
    that is not a number breaks its rule rather than passing silently."""
    assert is_safe({"status": "completed"})
    assert is_safe(clean(min_h_d=None, h_v_violation_s=""))
    assert not is_safe(clean(h_d_violation_s="n/a"))
    assert not is_safe(clean(min_h_d=math.nan))
    assert not is_collision_free(clean(min_clearance_m=math.nan))
    assert not is_collision_free(clean(collisions="many"))


@settings(max_examples=200, deadline=None)
@given(
    t_d=fl(0.0, 1.0),
    low=fl(-0.2, 0.5),
    t_v=fl(0.0, 1.0),
    t_w=fl(0.0, 1.0),
    collisions=st.integers(0, 2),
    clearance=fl(-0.1, 1.0),
    status=st.sampled_from(["completed", "diverged", "aborted", "collision"]),
)
def test_verdict_is_the_conjunction_of_the_rules(t_d, low, t_v, t_w, collisions, clearance, status):
    m = {
        "status": status,
        "collisions": collisions,
        "min_clearance_m": clearance,
        "h_d_violation_s": t_d,
        "min_h_d": low,
        "h_v_violation_s": t_v,
        "h_omega_violation_s": t_w,
    }
    free = status == "completed" and collisions == 0 and clearance > 0
    safe = free and t_d <= 0.2 and low >= -0.02 and t_v <= 0.2 and t_w <= 0.2
    assert is_collision_free(m) == free
    assert is_safe(m) == safe
    assert verdict(m) == ("barrier-safe" if safe else "collision-free" if free else "unsafe")


# -- recording.py: the true barriers and their statistics ----------------------------------------
def test_true_barriers_hand_worked():
    """h_d = c^2 - delta_p^2, h_v = delta_v^2 - |v|^2, h_omega = delta_omega^2 - omega^2."""
    states = np.array(
        [
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [1.0, 2.0, 0.3, 0.6, 0.8, -0.5],
            [1.0, 2.0, 0.3, 3.0, 4.0, 2.0],
        ]
    )
    out = true_barriers(states, np.array([1.0, 0.3, 0.1]), 0.3, 1.0, 0.6)
    np.testing.assert_allclose(out["d"], [1.0 - 0.09, 0.0, 0.01 - 0.09], atol=1e-15)
    np.testing.assert_allclose(out["v"], [1.0, 0.0, 1.0 - 25.0], atol=1e-15)
    np.testing.assert_allclose(out["omega"], [0.36, 0.36 - 0.25, 0.36 - 4.0], atol=1e-15)


def test_true_barriers_without_obstacles_are_infinite_not_negative():
    out = true_barriers(np.zeros((3, 6)), np.full(3, np.inf), 0.3, 1.0, 0.6)
    assert np.all(out["d"] == np.inf)
    assert barrier_stats(out["d"], 0.01) == {
        "below_zero_s": 0.0,
        "longest_below_zero_s": 0.0,
        "min": None,
    }


def test_barrier_stats_hand_worked():
    """Below zero at samples 1-2 and 5-8 (0 itself is not below): 6 samples, the longest
    stretch 4, the minimum -3."""
    h = np.array([1.0, -0.5, -1.0, 0.0, 2.0, -0.1, -3.0, -0.2, -0.1, 0.5])
    assert barrier_stats(h, 0.1) == pytest.approx(
        {"below_zero_s": 0.6, "longest_below_zero_s": 0.4, "min": -3.0}
    )
    # a non-finite sample is not counted, neither as below zero nor as the minimum
    h = np.array([1.0, np.nan, -0.5, np.inf, -np.inf, 2.0])
    assert barrier_stats(h, 0.5) == pytest.approx(
        {"below_zero_s": 0.5, "longest_below_zero_s": 0.5, "min": -0.5}
    )
    assert barrier_stats(np.zeros(0), 0.01)["min"] is None


@settings(max_examples=100, deadline=None)
@given(
    h=st.lists(st.one_of(fl(-2.0, 2.0), st.just(0.0)), min_size=0, max_size=60),
    dt=st.sampled_from([0.01, 0.02, 0.05, 0.2]),
)
def test_barrier_stats_equal_a_plain_count(h, dt):
    arr = np.asarray(h, dtype=float)
    below = [v < 0.0 for v in h]
    longest = max((len(list(g)) for k, g in itertools.groupby(below) if k), default=0)
    stats = barrier_stats(arr, dt)
    assert stats["below_zero_s"] == pytest.approx(sum(below) * dt)
    assert stats["longest_below_zero_s"] == pytest.approx(longest * dt)
    assert stats["min"] == (min(h) if h else None)


# -- recording.py: the deviation from the desired path as a curve --------------------------------
def test_path_deviation_from_a_straight_segment():
    path = np.array([[0.0, 0.0], [4.0, 0.0]])
    pos = np.array([[1.0, 2.0], [2.0, -0.5], [-3.0, 4.0], [6.0, 0.0], [4.0, 0.0], [7.0, -4.0]])
    np.testing.assert_allclose(path_deviation(pos, path), [2.0, 0.5, 5.0, 2.0, 0.0, 5.0])


def test_path_deviation_from_an_l_shaped_polyline():
    """(0,0) -> (4,0) -> (4,4): inside the corner the nearer leg counts, outside it the corner
    point itself; beyond the far end its end point."""
    path = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    pos = np.array(
        [[3.0, 1.0], [5.0, 2.0], [2.0, 3.0], [5.0, -1.0], [3.5, 2.0], [4.0, 7.0], [1.0, 0.0]]
    )
    np.testing.assert_allclose(
        path_deviation(pos, path), [1.0, 1.0, 2.0, math.sqrt(2.0), 0.5, 3.0, 0.0], atol=1e-15
    )


def test_path_deviation_of_a_single_point_or_no_path():
    pos = np.array([[3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(path_deviation(pos, np.array([[0.0, 0.0]])), [5.0, 0.0])
    assert np.all(np.isnan(path_deviation(pos, np.zeros((0, 2)))))


def test_path_deviation_far_away_and_at_infinity():
    """Squares that overflow still give the distance (hypot); a point at infinity or a NaN
    vertex gives NaN, as numpy's broadcast min did; a read-only input is taken."""
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    pos = np.array([[1e200, 1e200], [np.inf, 0.0], [0.5, 0.5]])
    pos.flags.writeable = False
    got = path_deviation(pos, path)
    assert got[0] == pytest.approx(math.hypot(1e200 - 1.0, 1e200 - 1.0), rel=1e-12)
    assert np.isnan(got[1]) and got[2] == 0.5
    bad = path.copy()
    bad[1, 0] = np.nan
    assert np.isnan(path_deviation(pos[2:], bad)).all()


def brute_deviation(p: np.ndarray, path: np.ndarray) -> float:
    best = math.inf
    for a, b in itertools.pairwise(path):
        ab = b - a
        t = min(max(float((p - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0), 1.0)
        best = min(best, math.dist(p, a + t * ab))
    return best


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 1300), vertices=st.integers(2, 12))
def test_path_deviation_equals_a_point_by_point_loop(seed, n, vertices):
    """Many positions at once give each one's own distance (the compiled loop,
    ``geometry.polyline_distances``); a position with a NaN coordinate has none."""
    rng = np.random.default_rng(seed)
    path = np.cumsum(rng.normal(0.0, 1.0, (vertices, 2)), axis=0)
    pos = rng.normal(0.0, 3.0, (n, 2))
    pos[n // 2, n % 2] = np.nan
    got = path_deviation(pos, path)
    assert np.isnan(got[n // 2]) and np.isfinite(np.delete(got, n // 2)).all()
    pick = [k for k in range(0, n, max(1, n // 60)) if k != n // 2]
    want = [brute_deviation(pos[k], path) for k in pick]
    np.testing.assert_allclose(got[pick], want, rtol=1e-12, atol=1e-12)


# -- compute_metrics on a real run ----------------------------------------------------------------
@pytest.fixture(scope="module")
def weak_team():
    """default.yaml with a wall 0.5 m ahead of the load's front edge and followers too weak
    (5 N per point) to hold the leader: the truth's h_d goes below zero, the followers brake
    (backup), and within 1.5 s the load is inside the margin but has not touched the wall yet."""
    sc = load_scenario(
        DEFAULT_CONFIG,
        {
            "world.obstacles": [{"type": "segment", "points": [[1.0, -1.0], [1.0, 1.0]]}],
            "world.moving_obstacles": [],
            "controller.follower.max_point_force_n": 5.0,
        },
    )
    rec = run_scenario(sc, duration_s=1.5)
    return rec, compute_metrics(rec)


def test_metrics_verdict_keys_are_the_verdict_functions(weak_team):
    _, m = weak_team
    assert m["safety_failures"] == safety_failures(m)
    assert m["barrier_safe"] is is_safe(m) is (not m["safety_failures"])
    assert m["collision_free"] is is_collision_free(m)
    # this run breaks the rules, so the test sees the keys carry a verdict, not a default
    assert m["barrier_safe"] is False and m["collision_free"] is True
    assert m["collisions"] == 0 and 0.0 < m["min_clearance_m"] < 0.3
    assert verdict(m) == "collision-free"
    assert any(f.startswith("h_d < 0 for") for f in m["safety_failures"])


def test_metrics_barriers_are_the_truth_of_the_record(weak_team):
    rec, m = weak_team
    sc = rec.scenario
    f = sc.controller.follower
    dt = 1.0 / sc.timing.control_hz
    st_ = np.asarray(rec.states)
    clear = np.asarray(rec.clearance)
    truth = {
        "d": clear**2 - f.delta_p**2,
        "v": f.delta_v**2 - (st_[:, 3] ** 2 + st_[:, 4] ** 2),
        "omega": f.delta_omega**2 - st_[:, 5] ** 2,
    }
    assert np.count_nonzero(truth["d"] < 0) > 20  # h_d's rule is really at stake here
    for kind, h in truth.items():
        below = h < 0.0
        longest = max((len(list(g)) for k, g in itertools.groupby(below) if k), default=0)
        stats = m["barriers"][kind]
        assert stats["below_zero_s"] == pytest.approx(np.count_nonzero(below) * dt, abs=1e-12)
        assert stats["longest_below_zero_s"] == pytest.approx(longest * dt, abs=1e-12)
        assert stats["min"] == pytest.approx(float(h.min()), abs=1e-12)
        assert m[f"h_{kind}_violation_s"] == stats["below_zero_s"]
        assert m[f"h_{kind}_longest_violation_s"] == stats["longest_below_zero_s"]
        assert m[f"min_h_{kind}"] == stats["min"]
    assert m["min_h_d"] == pytest.approx(float(clear.min()) ** 2 - f.delta_p**2)


def test_metrics_path_deviation_and_tracking(weak_team):
    """The path deviation is the distance of each true position from the desired curve (here
    the traversed arc of the circle, sampled at 50 Hz as the metrics do), never more than the
    distance to the time-indexed reference on it."""
    rec, m = weak_team
    dt = 1.0 / rec.scenario.timing.control_hz
    traj = leader_trajectory(rec.scenario)
    pos = np.asarray(rec.states)[:, :2]
    t = np.asarray(rec.t) - dt
    end = float(rec.t[-1])
    curve = np.array([traj(float(tk))[0] for tk in np.linspace(0.0, end, int(end * 50) + 1)])
    dev = np.array([brute_deviation(p, curve) for p in pos])
    assert m["path_deviation_rms_m"] == pytest.approx(float(np.sqrt(np.mean(dev**2))), rel=1e-9)
    assert m["path_deviation_max_m"] == pytest.approx(float(dev.max()), rel=1e-9)
    ref = np.array([traj(float(tk))[0] for tk in t])
    err = np.hypot(*(pos - ref).T)
    assert m["tracking_rmse_m"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-9)
    assert np.all(dev <= err + 0.01)  # a chord of the 50 Hz curve is within 1 cm of the arc
    assert m["path_deviation_rms_m"] <= m["tracking_rmse_m"] + 1e-9


def test_metrics_backup_steps_are_the_agents_backup_flags(weak_team):
    rec, m = weak_team
    per_agent = {n: int(sum(tr.backup)) for n, tr in rec.agents.items()}
    assert m["backup_steps"] == sum(per_agent.values()) > 0
    dt = 1.0 / rec.scenario.timing.control_hz
    for name, a in m["agents"].items():
        assert a["backup_steps"] == per_agent[name]
        assert a["backup_s"] == pytest.approx(per_agent[name] * dt)
    assert m["agents"]["leader"]["backup_steps"] == 0
