"""Nominal control laws (section IV-A, eqs. 20-26) and the leader's desired trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.config import CircleTrajectory, LeaderGains, WaypointTrajectory
from cotransport_agent.nominal import follower_force, heading_error, leader_force, leader_moment
from cotransport_agent.trajectory import Circle, Waypoints, make_trajectory


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


GAINS = LeaderGains(kp=(40.0, 20.0), kd=(30.0, 10.0), k_theta=8.0, k_omega=3.0)


# -- leader PD, eq. (20) ----------------------------------------------------------------------
def test_leader_force_hand_worked():
    pos, vel = np.array([1.0, 2.0]), np.array([0.1, -0.2])
    p_d, v_d = np.array([0.5, 2.5]), np.array([0.3, 0.0])
    # -kp (p - p_d) - kd (v - v_d) = -(40, 20)(0.5, -0.5) - (30, 10)(-0.2, -0.2)
    np.testing.assert_allclose(
        leader_force(pos, vel, p_d, v_d, GAINS), [-20.0 + 6.0, 10.0 + 2.0], atol=1e-12
    )
    # On the trajectory with the right velocity there is nothing to correct.
    np.testing.assert_allclose(leader_force(p_d, v_d, p_d, v_d, GAINS), [0.0, 0.0], atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(
    e=st.tuples(fl(-5, 5), fl(-5, 5)),
    ev=st.tuples(fl(-5, 5), fl(-5, 5)),
    p_d=st.tuples(fl(-5, 5), fl(-5, 5)),
    v_d=st.tuples(fl(-2, 2), fl(-2, 2)),
)
def test_leader_force_is_pd_per_axis(e, ev, p_d, v_d):
    p_d, v_d, e, ev = map(np.array, (p_d, v_d, e, ev))
    f = leader_force(p_d + e, v_d + ev, p_d, v_d, GAINS)
    for k in range(2):
        expected = -GAINS.kp[k] * e[k] - GAINS.kd[k] * ev[k]
        assert f[k] == pytest.approx(expected, rel=1e-9, abs=1e-9)


# -- heading, eqs. (21)-(23) ------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    tangent_angle=fl(-math.pi, math.pi),
    delta=fl(1e-3, math.pi - 1e-3),
    speed=fl(0.01, 5.0),
    length=fl(0.05, 2.0),
    omega=fl(-2.0, 2.0),
)
def test_heading_error_sign_convention(tangent_angle, delta, speed, length, omega):
    """r_l rotated CCW by delta from the tangent: beta = -delta, a clockwise (negative) moment;
    rotated CW: beta = +delta, a counter-clockwise moment. |beta| is eq. (23)."""
    v_d = speed * unit(tangent_angle)
    p_d = np.array([0.3, -0.7])
    for sgn in (1.0, -1.0):
        r_l = length * unit(tangent_angle + sgn * delta)
        beta = heading_error(r_l, p_d, v_d, "velocity")
        assert beta == pytest.approx(-sgn * delta, abs=1e-9)
        m = leader_moment(beta, 0.0, GAINS)
        assert np.sign(m) == -sgn
        # eq. (21): M_d = -k_theta sign(gamma) |beta| - k_omega omega, gamma = det[t, r_l]
        t, r = unit(tangent_angle), unit(tangent_angle + sgn * delta)
        gamma = t[0] * r[1] - t[1] * r[0]
        expected = -GAINS.k_theta * np.sign(gamma) * delta - GAINS.k_omega * omega
        assert leader_moment(beta, omega, GAINS) == pytest.approx(expected, abs=1e-8)


def test_heading_error_aligned_and_nearly_opposite():
    v_d = np.array([0.0, 0.7])
    p_d = np.array([1.0, 1.0])
    assert heading_error(np.array([0.0, 0.3]), p_d, v_d, "velocity") == pytest.approx(0.0, abs=1e-7)
    assert leader_moment(0.0, 0.0, GAINS) == 0.0
    near = 0.3 * unit(math.pi / 2 + math.pi - 1e-4)  # almost opposite, slightly CCW of -tangent
    assert abs(heading_error(near, p_d, v_d, "velocity")) == pytest.approx(math.pi - 1e-4, abs=1e-9)


def test_heading_error_exactly_opposite_has_magnitude_pi():
    """gamma = 0 here; |beta| is still acos(-1) = pi and the leader must turn (either way)."""
    v_d = np.array([0.5, 0.0])
    r_l = np.array([-0.4, 0.0])
    beta = heading_error(r_l, np.array([1.0, 0.0]), v_d, "velocity")
    assert abs(beta) == pytest.approx(math.pi)
    assert leader_moment(beta, 0.0, GAINS) != 0.0


def test_heading_error_sign_from_position_uses_p_d():
    """gamma of the literal eq. (22) uses p_d; the magnitude (23) still uses the tangent."""
    v_d = np.array([1.0, 0.0])
    r_l = 0.5 * unit(0.5)  # CCW of the tangent by 0.5 rad
    p_d = 2.0 * unit(1.0)  # r_l is CW of p_d: det[p_d, r_l] = sin(0.5 - 1) < 0
    assert heading_error(r_l, p_d, v_d, "velocity") == pytest.approx(-0.5, abs=1e-12)
    assert heading_error(r_l, p_d, v_d, "position") == pytest.approx(+0.5, abs=1e-12)
    p_d = 2.0 * unit(0.2)  # now r_l is CCW of p_d as well: both agree
    assert heading_error(r_l, p_d, v_d, "position") == pytest.approx(-0.5, abs=1e-12)


@pytest.mark.parametrize("sign_from", ["velocity", "position"])
def test_heading_error_zero_desired_speed(sign_from):
    assert heading_error(np.array([0.0, 1.0]), np.array([2.0, 0.0]), np.zeros(2), sign_from) == 0.0


# -- follower assist, eqs. (25)-(26) ----------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(angle=fl(-math.pi, math.pi), speed=fl(1e-6, 10.0), k_a=fl(0.1, 50.0), eps=fl(1e-3, 0.2))
def test_follower_force_along_velocity(angle, speed, k_a, eps):
    v = speed * unit(angle)
    f = follower_force(v, k_a, eps)
    mag = float(np.hypot(*f))
    assert mag <= k_a * (1 + 1e-12)
    assert mag == pytest.approx(k_a * speed / math.sqrt(speed**2 + eps**2), rel=1e-9)
    # parallel and in the same direction as v
    assert abs(f[0] * v[1] - f[1] * v[0]) <= 1e-9 * (mag * speed + 1e-300)
    assert f @ v > 0
    # continuity: the push vanishes with v (|F| <= k_a |v| / eps)
    assert mag <= k_a * speed / eps * (1 + 1e-12)
    if speed > 100 * eps:  # eq. (25) proper: k_a v / |v|
        np.testing.assert_allclose(f, k_a * unit(angle), rtol=0, atol=1e-4 * k_a)


def test_follower_force_at_rest_and_small_speed():
    np.testing.assert_array_equal(follower_force(np.zeros(2), 20.0, 0.05), [0.0, 0.0])
    small = follower_force(np.array([1e-6, 0.0]), 20.0, 0.05)
    assert 0 < small[0] < 1e-3 and small[1] == 0.0
    big = follower_force(np.array([0.0, -3.0]), 20.0, 0.05)
    assert big[1] == pytest.approx(-20.0, rel=1e-3)


# -- trajectories -----------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    t=fl(0.0, 100.0),
    center=st.tuples(fl(-5, 5), fl(-5, 5)),
    radius=fl(0.1, 10.0),
    period=fl(1.0, 60.0),
    phase=fl(-math.pi, math.pi),
    direction=st.sampled_from(["ccw", "cw"]),
)
def test_circle_analytic_and_consistent(t, center, radius, period, phase, direction):
    spec = CircleTrajectory(
        type="circle",
        center=center,
        radius=radius,
        period_s=period,
        phase=phase,
        direction=direction,
    )
    traj = make_trajectory(spec)
    assert isinstance(traj, Circle)
    s = 1.0 if direction == "ccw" else -1.0
    w = s * 2 * math.pi / period
    phi = phase + w * t
    p, v = traj(t)
    np.testing.assert_allclose(p, np.array(center) + radius * unit(phi), atol=1e-9)
    np.testing.assert_allclose(v, radius * w * unit(phi + math.pi / 2), atol=1e-9)
    assert np.hypot(*v) == pytest.approx(radius * abs(w), rel=1e-9)
    # v_d is the time derivative of p_d
    e = 1e-5
    fd = (traj(t + e)[0] - traj(t - e)[0]) / (2 * e)
    np.testing.assert_allclose(fd, v, atol=1e-6 * (1 + radius * abs(w)))
    # going the right way round: the angular momentum sign is the direction
    rel = p - np.array(center)
    assert np.sign(rel[0] * v[1] - rel[1] * v[0]) == s


@st.composite
def waypoint_specs(draw):
    n = draw(st.integers(2, 6))
    gaps = [draw(fl(0.2, 5.0)) for _ in range(n - 1)]
    t0 = draw(fl(-5.0, 5.0))
    times = [t0 + sum(gaps[:k]) for k in range(n)]
    pts = [(t, draw(fl(-5, 5)), draw(fl(-5, 5))) for t in times]
    return WaypointTrajectory(type="waypoints", points=pts)


@settings(max_examples=40, deadline=None)
@given(spec=waypoint_specs(), frac=fl(0.0, 1.0))
def test_waypoints_analytic_and_consistent(spec, frac):
    traj = make_trajectory(spec)
    assert isinstance(traj, Waypoints)
    pts = np.array(spec.points)
    times, xy = pts[:, 0], pts[:, 1:]
    # passes through every point at its time
    for t, p in zip(times, xy, strict=True):
        np.testing.assert_allclose(traj(float(t))[0], p, atol=1e-9)
    # rests at both ends and holds outside [t0, tN]
    for t_end in (times[0], times[-1]):
        np.testing.assert_allclose(traj(float(t_end))[1], [0.0, 0.0], atol=1e-12)
    for t in (times[0] - 3.0, times[0] - 1e-9):
        p, v = traj(float(t))
        np.testing.assert_allclose(p, xy[0], atol=1e-9)
        np.testing.assert_array_equal(v, [0.0, 0.0])
    for t in (times[-1] + 1e-9, times[-1] + 7.0):
        p, v = traj(float(t))
        np.testing.assert_allclose(p, xy[-1], atol=1e-9)
        np.testing.assert_array_equal(v, [0.0, 0.0])
    # v_d is the derivative of p_d anywhere inside
    t = float(times[0] + frac * (times[-1] - times[0]))
    e = 1e-6
    assume(times[0] + e < t < times[-1] - e)
    _, v = traj(t)
    fd = (traj(t + e)[0] - traj(t - e)[0]) / (2 * e)
    np.testing.assert_allclose(fd, v, atol=1e-4 * (1 + np.abs(xy).max()))


@settings(max_examples=25, deadline=None)
@given(spec=waypoint_specs())
def test_waypoints_c1_with_catmull_rom_tangents(spec):
    traj = make_trajectory(spec)
    pts = np.array(spec.points)
    times, xy = pts[:, 0], pts[:, 1:]
    e = 1e-7
    for k in range(1, len(times) - 1):
        tangent = (xy[k + 1] - xy[k - 1]) / (times[k + 1] - times[k - 1])
        t = float(times[k])
        np.testing.assert_allclose(traj(t)[1], tangent, atol=1e-9)
        left, right = traj(t - e)[1], traj(t + e)[1]
        np.testing.assert_allclose(left, right, atol=1e-4 * (1 + np.abs(xy).max()))
        # positions continuous too
        np.testing.assert_allclose(
            traj(t - e)[0], traj(t + e)[0], atol=1e-5 * (1 + np.abs(tangent).max())
        )


def test_two_waypoints_hand_worked():
    """Rest to rest in 2 s from (0, 0) to (2, -4): the cubic smoothstep, half-way at t = 1."""
    traj = make_trajectory(WaypointTrajectory(type="waypoints", points=[(0, 0, 0), (2, 2, -4)]))
    p, v = traj(1.0)
    np.testing.assert_allclose(p, [1.0, -2.0], atol=1e-12)
    # p = p0 + (p1 - p0)(3 s^2 - 2 s^3), s = t/2: dp/dt = (p1 - p0)(6 s - 6 s^2)/2 = 1.5 (p1 - p0)/2
    np.testing.assert_allclose(v, [1.5, -3.0], atol=1e-12)
    p, _ = traj(0.5)
    np.testing.assert_allclose(p, np.array([2.0, -4.0]) * (3 * 0.0625 - 2 * 0.015625), atol=1e-12)
