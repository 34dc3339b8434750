"""The leader's law as rates (docs/method.md "Nominal leader"): the trajectories' accelerations
it feeds forward, the force and moment laws, the gains' validation, the reference governor,
and the closed loop on the obstacle-free circle at three load masses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from cotransport_agent.allocation import allocate, wrench_of
from cotransport_agent.config import (
    CircleTrajectory,
    LeaderGains,
    LeaderYield,
    ReferenceGovernor,
    WaypointTrajectory,
)
from cotransport_agent.controller import ASSIST_SMOOTHING, LeaderController, make_controller
from cotransport_agent.nominal import (
    desired_yaw_rate,
    follower_force,
    tracking_force,
    tracking_moment,
)
from cotransport_agent.observation import Command, Observation
from cotransport_agent.prediction import rotate
from cotransport_agent.qp import scale_into_octagon
from cotransport_agent.trajectory import Circle, Waypoints
from cotransport_msgs_py.types import LoadState, Wrench
from cotransport_sim.recording import compute_metrics
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario

H = 1e-4


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


# -- the trajectories' accelerations ---------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(
    t=fl(-50.0, 200.0),
    center=st.tuples(fl(-5, 5), fl(-5, 5)),
    radius=fl(0.1, 10.0),
    period=fl(2.0, 120.0),
    phase=fl(-math.pi, math.pi),
    direction=st.sampled_from(["ccw", "cw"]),
)
def test_circle_acceleration_is_the_derivative_of_its_velocity(
    t, center, radius, period, phase, direction
):
    c = Circle(
        CircleTrajectory(
            type="circle",
            center=center,
            radius=radius,
            period_s=period,
            phase=phase,
            direction=direction,
        )
    )
    fd = (c(t + H)[1] - c(t - H)[1]) / (2 * H)
    w = 2 * math.pi / period
    np.testing.assert_allclose(c.acceleration(t), fd, rtol=1e-6, atol=1e-8 * radius * w * w)
    # centripetal: |a| = R w^2, pointing at the centre
    np.testing.assert_allclose(
        c.acceleration(t), -w * w * (c(t)[0] - np.asarray(center)), rtol=1e-9, atol=1e-12
    )


@st.composite
def waypoints(draw):
    n = draw(st.integers(2, 6))
    gaps = [draw(fl(0.5, 10.0)) for _ in range(n - 1)]
    times = np.concatenate([[draw(fl(-5.0, 5.0))], np.cumsum(gaps)])
    times[1:] += times[0]
    pts = [(float(tk), draw(fl(-10, 10)), draw(fl(-10, 10))) for tk in times]
    return WaypointTrajectory(type="waypoints", points=pts)


@settings(max_examples=100, deadline=None)
@given(spec=waypoints(), where=fl(0.0, 1.0), segment=st.integers(0, 10))
def test_waypoint_acceleration_is_the_derivative_of_its_velocity(spec, where, segment):
    """Inside each segment (the spline is C1: its acceleration jumps at the knots)."""
    w = Waypoints(spec)
    k = segment % (len(w.t) - 1)
    lo, hi = w.t[k], w.t[k + 1]
    t = lo + 1e-3 + where * (hi - lo - 2e-3)
    fd = (w(t + H)[1] - w(t - H)[1]) / (2 * H)
    scale = float(np.abs(w.p).max() + 1.0) / (hi - lo) ** 2
    np.testing.assert_allclose(w.acceleration(t), fd, rtol=1e-5, atol=1e-6 * scale)
    # and the velocity is the derivative of the position
    fd_v = (w(t + H)[0] - w(t - H)[0]) / (2 * H)
    np.testing.assert_allclose(w(t)[1], fd_v, rtol=1e-5, atol=1e-6 * scale * (hi - lo))


def test_waypoint_acceleration_is_zero_at_rest():
    w = Waypoints(WaypointTrajectory(type="waypoints", points=[(1.0, 0.0, 0.0), (3.0, 2.0, 0.0)]))
    assert np.all(w.acceleration(0.5) == 0.0) and np.all(w.acceleration(3.5) == 0.0)
    # two points: p = p0 + (p1 - p0)(3 s^2 - 2 s^3), a = (p1 - p0)(6 - 12 s) / h^2
    np.testing.assert_allclose(w.acceleration(1.5), [2.0 * (6 - 12 * 0.25) / 4.0, 0.0])


# -- the force and moment laws ---------------------------------------------------------------------
def test_tracking_force_hand_worked():
    """m = 2, omega_n = 1, zeta = 0.5, ki = 0.2: F = 2 (a_d + (v_d - v) + (p_d - p) + 0.2 I)."""
    gains = LeaderGains(omega_n=1.0, zeta=0.5, ki=0.2)
    f = tracking_force(
        pos=np.array([1.0, 2.0]),
        vel=np.array([0.5, -0.5]),
        p_d=np.array([1.5, 1.0]),
        v_d=np.array([1.0, 0.0]),
        a_d=np.array([0.0, -0.3]),
        integral=np.array([2.0, 1.0]),
        mass=2.0,
        gains=gains,
    )
    # a_d (0, -0.3) + e_dot (0.5, 0.5) + e (0.5, -1) + 0.2 I (0.4, 0.2) = (1.4, -0.6)
    np.testing.assert_allclose(f, [2.8, -1.2], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    wn=fl(0.1, 3.0),
    zeta=fl(0.1, 2.0),
    mass=fl(1.0, 100.0),
    e=st.tuples(fl(-1, 1), fl(-1, 1)),
)
def test_tracking_force_is_the_rate_law_times_the_mass(wn, zeta, mass, e):
    """kp = m wn^2 and kd = 2 m zeta wn: the same loop at any mass."""
    gains = LeaderGains(omega_n=wn, zeta=zeta, ki=0.0)
    zero = np.zeros(2)
    pos_only = tracking_force(zero, zero, np.array(e), zero, zero, zero, mass, gains)
    vel_only = tracking_force(zero, zero, zero, np.array(e), zero, zero, mass, gains)
    np.testing.assert_allclose(pos_only, mass * wn * wn * np.array(e), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(vel_only, 2 * mass * zeta * wn * np.array(e), rtol=1e-12, atol=1e-14)


def test_desired_yaw_rate_hand_worked():
    assert desired_yaw_rate(np.array([1.0, 0.0]), np.array([0.0, 2.0])) == pytest.approx(2.0)
    # (v x a) / |v|^2 = (0 * 0 - 2 * 1) / 4
    assert desired_yaw_rate(np.array([0.0, 2.0]), np.array([1.0, 0.0])) == pytest.approx(-0.5)
    assert desired_yaw_rate(np.array([3.0, 0.0]), np.array([5.0, 0.0])) == 0.0  # straight
    assert desired_yaw_rate(np.zeros(2), np.array([1.0, 1.0])) == 0.0  # at rest


@settings(max_examples=50, deadline=None)
@given(t=fl(0.0, 100.0), period=fl(2.0, 100.0), direction=st.sampled_from(["ccw", "cw"]))
def test_desired_yaw_rate_on_a_circle_is_its_angular_rate(t, period, direction):
    c = Circle(
        CircleTrajectory(
            type="circle", center=(0, 3), radius=3, period_s=period, phase=0, direction=direction
        )
    )
    w = (1 if direction == "ccw" else -1) * 2 * math.pi / period
    assert desired_yaw_rate(c(t)[1], c.acceleration(t)) == pytest.approx(w, rel=1e-9)


def test_tracking_moment_hand_worked():
    """I = 3, heading omega_n = 2, zeta = 0.9: M = 3 (4 beta + 3.6 (omega_d - omega))."""
    gains = LeaderGains(heading_omega_n=2.0, heading_zeta=0.9)
    assert tracking_moment(0.1, 0.5, 0.2, 3.0, gains) == pytest.approx(3 * (0.4 - 1.08))
    assert tracking_moment(0.0, 0.3, 0.3, 3.0, gains) == 0.0


# -- validation --------------------------------------------------------------------------------
def routh_stable(wn: float, zeta: float, ki: float) -> bool:
    """The closed loop s^3 + 2 zeta wn s^2 + wn^2 s + ki = 0, by its roots."""
    return bool(np.all(np.roots([1.0, 2 * zeta * wn, wn * wn, ki]).real < 0.0))


@settings(max_examples=100, deadline=None)
@given(wn=fl(0.2, 3.0), zeta=fl(0.1, 2.0), frac=fl(0.0, 2.0))
def test_leader_gains_refuse_an_unstable_integral(wn, zeta, frac):
    limit = 2.0 * zeta * wn**3
    ki = frac * limit
    assume(abs(frac - 1.0) > 1e-6 and (frac == 0.0 or frac > 1e-6))  # np.roots resolves
    stable = ki < limit
    assert routh_stable(wn, zeta, ki) == stable or ki == 0.0  # ki = 0: a root at 0
    if stable:
        LeaderGains(omega_n=wn, zeta=zeta, ki=ki)
    else:
        with pytest.raises(ValidationError, match="ki must be below 2 zeta omega_n"):
            LeaderGains(omega_n=wn, zeta=zeta, ki=ki)
    # the paper's force law has no such integral: not checked
    LeaderGains(law="paper", omega_n=wn, zeta=zeta, ki=ki)


def test_leader_gains_refuse_ki_at_the_limit():
    with pytest.raises(ValidationError):
        LeaderGains(omega_n=1.0, zeta=0.5, ki=1.0)
    LeaderGains(omega_n=1.0, zeta=0.5, ki=0.999)


@pytest.mark.parametrize(
    ("fields", "ok"),
    [
        ({}, True),
        ({"error_free_m": 0.5, "error_stop_m": 0.5}, False),
        ({"error_free_m": 0.6, "error_stop_m": 0.5}, False),
        ({"error_free_m": 0.0, "error_stop_m": 0.1}, True),
        ({"sigma_min": 0.0}, False),
        ({"sigma_min": 1.0}, True),
        ({"sigma_min": 1.01}, False),
        ({"sigma_max": 0.99}, False),
        ({"sigma_max": 2.0}, True),
        ({"sigma_max": 2.01}, False),
        ({"catch_up_per_s": -0.1}, False),
    ],
)
def test_reference_governor_validator(fields, ok):
    if ok:
        ReferenceGovernor(**fields)
    else:
        with pytest.raises(ValidationError):
            ReferenceGovernor(**fields)


# -- the closed loop on the obstacle-free circle --------------------------------------------------
FREE = {
    "world.obstacles": [],
    "world.moving_obstacles": [],
    "world.bounds.walls": False,
    "noise.laser_range_std": 0.0,
}
# the circle's speed at its start, 2 pi 3 / 30 m/s along +x: a load started on the reference
ON_REFERENCE = {"load.initial": {"x": 0.0, "y": 0.0, "theta": 0.0, "vx": 0.2 * math.pi}}


@pytest.fixture(scope="module")
def free_runs():
    out = {}
    for mass in (5.0, 20.0, 60.0):
        sc = load_scenario(DEFAULT_CONFIG, {**FREE, "load.mass": mass})
        out[mass] = compute_metrics(run_scenario(sc, duration_s=12.0))
    return out


def test_the_leader_tracks_alike_at_every_mass(free_runs):
    """Gains as rates: time-indexed tracking RMSE <= 0.15 m at 5, 20 and 60 kg (12 s from
    rest, noise-free, obstacle-free), and within +-25 % of each other."""
    rmse = {mass: m["tracking_rmse_m"] for mass, m in free_runs.items()}
    assert all(v <= 0.15 for v in rmse.values()), rmse
    assert max(rmse.values()) <= 1.25 * min(rmse.values()), rmse
    for m in free_runs.values():
        assert m["barrier_safe"] and m["backup_steps"] == 0
        assert m["path_deviation_rms_m"] <= m["tracking_rmse_m"]


def test_the_governor_is_inert_in_free_space():
    """With the governor on, a load started on its reference tracks within error_free_m, so
    the reference's clock never slows: the delay t - tau is 0 at every step, and the run is
    the one without the governor."""
    on = load_scenario(
        DEFAULT_CONFIG, {**FREE, **ON_REFERENCE, "controller.leader.governor.enabled": True}
    )
    off = load_scenario(DEFAULT_CONFIG, {**FREE, **ON_REFERENCE})
    rec_on, rec_off = run_scenario(on, duration_s=6.0), run_scenario(off, duration_s=6.0)
    delay = np.asarray(rec_on.path_delay)
    assert delay.size == len(rec_on.t) and np.all(delay == 0.0)
    np.testing.assert_array_equal(np.asarray(rec_on.states), np.asarray(rec_off.states))
    m = compute_metrics(rec_on)
    assert m["path_delay_max_s"] == 0.0 and m["tracking_rmse_m"] < 0.05


class HoldingFollower:
    """A follower that holds the load at its start: a stiff spring to where the load began,
    within its own actuator bound (it ignores the protocol)."""

    name = "holder"

    def __init__(self, config) -> None:
        self.config = config
        self.name = config.name
        self.a1 = np.asarray(config.attachments[0], dtype=float)
        self.a2 = np.asarray(config.attachments[1], dtype=float)
        self.anchor: np.ndarray | None = None

    def reset(self) -> None:
        self.anchor = None

    def step(self, obs) -> Command:
        s = obs.odom
        pos, vel = np.array([s.x, s.y]), np.array([s.vx, s.vy])
        if self.anchor is None:
            self.anchor = pos
        force = -2000.0 * (pos - self.anchor) - 400.0 * vel
        r1, r2 = rotate(s.theta, self.a1), rotate(s.theta, self.a2)
        u, _ = scale_into_octagon(allocate(force, 0.0, r1, r2), 95.0)
        fx, fy, mz = wrench_of(u, r1, r2)
        return Command(u, Wrench(float(fx), float(fy), float(mz), obs.stamp_ns), {"status": "ok"})


def holding_factory(config):
    return HoldingFollower(config) if config.name == "follower_2" else make_controller(config)


@pytest.mark.parametrize("governed", [True, False])
def test_the_governor_slows_the_reference_while_the_load_is_held(governed):
    """One follower holds the load back with up to 190 N against the leader's 200 N: the
    leader's error grows past error_stop_m; with the governor the reference's clock slows
    (the delay grows, at most by 1 - sigma_min per second), without it tau = t."""
    sc = load_scenario(
        DEFAULT_CONFIG, {**FREE, **ON_REFERENCE, "controller.leader.governor.enabled": governed}
    )
    rec = run_scenario(sc, duration_s=8.0, factory=holding_factory)
    delay = np.asarray(rec.path_delay)
    t = np.asarray(rec.t)
    if not governed:
        assert np.all(delay == 0.0)
        return
    assert delay[-1] > 2.0  # seconds behind the time-indexed reference
    assert np.all(np.diff(delay[t > 3.0]) >= -1e-9)  # still falling behind while held
    gov = sc.controller.leader.governor
    assert np.all(np.diff(delay) <= (1.0 - gov.sigma_min) * 0.01 + 1e-9)


# -- the leader gives way to the team's resistance (leader.yield_to_team) -------------------------
def yield_leader(**fields) -> LeaderController:
    cfg = load_scenario(
        DEFAULT_CONFIG, {"controller.leader.yield_to_team": {"enabled": True, **fields}}
    ).agent_configs()["leader"]
    return LeaderController(cfg)


def test_give_way_hand_worked():
    """20 kg, onset 0.5, full 1.5 m/s^2, floor 0.25, fall 0.2 s, rise 1 s, 100 Hz. The
    leader pulls 100 N along +x from rest (no promised push): others of -40 N along x are
    2 m/s^2 of resistance, past full, so s moves towards 0.25 by 1 - exp(-0.01 / 0.2) of the
    way; -20 N is 1 m/s^2, half way up the ramp (target 0.625); a push along the pull or
    across it is no resistance, and s rises back with the slower rise time."""
    ctrl = yield_leader()
    force, rest = np.array([100.0, 0.0]), np.zeros(2)
    fall, rise = 1.0 - math.exp(-0.01 / 0.2), 1.0 - math.exp(-0.01 / 1.0)
    out = ctrl._give_way(force, np.array([-40.0, 0.0, 0.0]), rest)
    s1 = 1.0 + (0.25 - 1.0) * fall
    np.testing.assert_allclose(out, force * s1, rtol=1e-12)
    out = ctrl._give_way(force, np.array([-20.0, 5.0, 3.0]), rest)
    s2 = s1 + (0.625 - s1) * fall
    np.testing.assert_allclose(out, force * s2, rtol=1e-12)
    for others in ([30.0, 0.0, 0.0], [0.0, -80.0, 0.0]):
        before = ctrl._yield
        out = ctrl._give_way(force, np.array(others), rest)
        assert ctrl._yield == pytest.approx(before + (1.0 - before) * rise, rel=1e-12)
    # the push (25) the protocol promises is not resistance: a braking leader (force against
    # the motion) and followers pushing along it at exactly the promised k_a
    ctrl = yield_leader()
    vel = np.array([0.5, 0.0])
    promised = 20.0 * 0.5 * 0.5 / math.sqrt(0.25 + ASSIST_SMOOTHING**2)
    push = follower_force(vel, 20.0 * 0.5, ASSIST_SMOOTHING)
    np.testing.assert_allclose(push, [promised, 0.0], rtol=1e-15)
    out = ctrl._give_way(np.array([-50.0, 0.0]), np.array([promised, 0.0, 0.0]), push)
    assert ctrl._yield == 1.0
    np.testing.assert_array_equal(out, [-50.0, 0.0])
    # no force, nothing to resist
    np.testing.assert_array_equal(ctrl._give_way(np.zeros(2), np.array([-99.0, 0, 0]), push), 0)
    assert ctrl._yield == 1.0


@pytest.mark.parametrize(
    "fields, ok",
    [({}, True), ({"onset_mps2": 1.0, "full_mps2": 1.0}, False), ({"floor": 1.5}, False)],
)
def test_leader_yield_validator(fields, ok):
    if ok:
        LeaderYield(**fields)
    else:
        with pytest.raises(ValidationError):
            LeaderYield(**fields)


@pytest.mark.parametrize(
    "extra", [{"controller.leader.law": "paper"}, {"controller.leader.odometry_filter": False}]
)
def test_the_yield_is_inactive_without_the_leaders_observer(extra):
    """With the paper's law, or without its odometry filter, the leader has no estimate of
    the others' force to feel the team with: it pulls blindly, s stays 1."""
    sc = load_scenario(DEFAULT_CONFIG, {**extra, "controller.leader.yield_to_team.enabled": True})
    leader = LeaderController(sc.agent_configs()["leader"])
    assert leader.estimator is None
    for k in range(50):
        cmd = leader.step(Observation("leader", k * 10_000_000, LoadState(0, -1, 0, 0, 0, 0)))
        assert cmd.diagnostics["yield"] == 1.0


def leader_log(sc, factory=None):
    """The leader's yield s and force, step by step."""
    log = []

    def wrap(config):
        c = factory(config) if factory is not None else make_controller(config)
        if config.role == "leader":
            step = c.step

            def logged(obs):
                cmd = step(obs)
                log.append((cmd.diagnostics["yield"], math.hypot(cmd.wrench.fx, cmd.wrench.fy)))
                return cmd

            c.step = logged
        return c

    rec = run_scenario(sc, duration_s=6.0, factory=wrap)
    return rec, np.array(log)


def test_the_yield_is_inert_in_free_space():
    """Started on its reference with nothing in the way, the team never resists its leader
    beyond the promised push: s stays 1 at every step and the run is the one without it."""
    on = load_scenario(
        DEFAULT_CONFIG, {**FREE, **ON_REFERENCE, "controller.leader.yield_to_team.enabled": True}
    )
    off = load_scenario(
        DEFAULT_CONFIG, {**FREE, **ON_REFERENCE, "controller.leader.yield_to_team.enabled": False}
    )
    rec_on, log = leader_log(on)
    assert log.shape[0] == len(rec_on.t) and np.all(log[:, 0] == 1.0)
    rec_off = run_scenario(off, duration_s=6.0)
    np.testing.assert_array_equal(np.asarray(rec_on.states), np.asarray(rec_off.states))


def test_the_leader_gives_way_to_a_holding_follower():
    """One follower holds the load at its start (up to 190 N). Without the yield the
    leader's pull grows with its error as the reference runs away (66 N by 6 s, s = 1); with
    it s falls as soon as the holder resists and the pull stays where the resistance it meets
    is on the ramp, below full_mps2 m = 30 N however far the reference runs."""
    free = {**FREE, **ON_REFERENCE}
    key = "controller.leader.yield_to_team.enabled"
    sc_on = load_scenario(DEFAULT_CONFIG, {**free, key: True})
    _, on = leader_log(sc_on, holding_factory)
    sc_off = load_scenario(DEFAULT_CONFIG, {**free, key: False})
    _, off = leader_log(sc_off, holding_factory)
    y = sc_on.controller.leader.yield_to_team
    late = slice(300, None)  # after 3 s
    assert np.all(off[:, 0] == 1.0)
    assert np.all(on[late, 0] < 0.6) and np.all(np.diff(on[late, 0]) < 0.0)
    assert on[late, 1].max() < y.full_mps2 * sc_on.load.mass
    assert off[-1, 1] > 2.0 * on[-1, 1]
