"""Barrier functions (27)-(29) and their Lie derivatives along the predictive dynamics (40)-(41).

Every Lie derivative is checked against finite differences of h along the *true* flow of
z_dot = f_hat(z) + g_hat(z) u (constant predicted wrench of the others and constant u),
integrated with RK4 a tiny time forward and backward. Richardson extrapolation of the central
differences makes the check accurate to ~1e-10, so a tolerance of 1e-6 catches any wrong term.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.barrier import (
    distance_barrier,
    distance_barriers,
    omega_barrier,
    step_barriers,
    velocity_barrier,
)
from cotransport_agent.prediction import PredictiveDynamics, f_vector, g_matrix

EPS = 1e-3
RK_STEPS = 8


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


vec2 = st.tuples(fl(-1.0, 1.0), fl(-1.0, 1.0))


@st.composite
def setups(draw):
    """A random state z, load model, body attachments, predicted others' wrench and input u."""
    z = np.array(
        [
            draw(fl(-5, 5)),  # x
            draw(fl(-3, 3)),  # x_dot
            draw(fl(-5, 5)),  # y
            draw(fl(-3, 3)),  # y_dot
            draw(fl(-math.pi, math.pi)),  # theta
            draw(fl(-3, 3)),  # omega
        ]
    )
    mass, inertia = draw(fl(0.5, 50)), draw(fl(0.1, 20))
    a1, a2 = np.array(draw(vec2)), np.array(draw(vec2))
    assume(np.hypot(*(a1 - a2)) > 0.05)
    others = np.array([draw(fl(-50, 50)), draw(fl(-50, 50)), draw(fl(-20, 20))])
    u = np.array([draw(fl(-30, 30)) for _ in range(4)])
    return z, mass, inertia, a1, a2, others, u


def dynamics(z, mass, inertia, a1, a2, others) -> PredictiveDynamics:
    g, r1, r2 = g_matrix(z[4], a1, a2, mass, inertia)
    f = f_vector(z, others, mass, inertia)
    return PredictiveDynamics(z.copy(), f, g, others.copy(), r1, r2, mass, inertia)


def field(z, mass, inertia, a1, a2, others, u):
    g, _, _ = g_matrix(z[4], a1, a2, mass, inertia)
    return f_vector(z, others, mass, inertia) + g @ u


def flow(z0, t, *args):
    """RK4 of the true vector field from z0 over time t (negative t integrates backwards)."""
    z = z0.astype(float).copy()
    dt = t / RK_STEPS
    for _ in range(RK_STEPS):
        k1 = field(z, *args)
        k2 = field(z + 0.5 * dt * k1, *args)
        k3 = field(z + 0.5 * dt * k2, *args)
        k4 = field(z + dt * k3, *args)
        z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def derivatives(h, z0, args):
    """(h_dot, h_ddot) at t = 0 along the flow: Richardson-extrapolated central differences."""

    def d1(e):
        return (h(flow(z0, e, *args)) - h(flow(z0, -e, *args))) / (2 * e)

    def d2(e):
        return (h(flow(z0, e, *args)) - 2 * h(z0) + h(flow(z0, -e, *args))) / (e * e)

    return (4 * d1(EPS / 2) - d1(EPS)) / 3, (4 * d2(EPS / 2) - d2(EPS)) / 3


def close(a, b, scale, rel=1e-6):
    return math.isclose(a, b, rel_tol=rel, abs_tol=rel * (1.0 + scale))


# -- hand-computed barrier values, eqs. (27)-(29) -------------------------------------------
def h_v_of(z, delta_v):
    return delta_v**2 - (z[1] ** 2 + z[3] ** 2)


def h_omega_of(z, delta_omega):
    return delta_omega**2 - z[5] ** 2


def h_d_of(z, point_body, obstacle, delta_p):
    c, s = math.cos(z[4]), math.sin(z[4])
    px = z[0] + c * point_body[0] - s * point_body[1]
    py = z[2] + s * point_body[0] + c * point_body[1]
    return (px - obstacle[0]) ** 2 + (py - obstacle[1]) ** 2 - delta_p**2


# -- h_v: relative degree 1 -------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(setup=setups(), delta_v=fl(0.1, 3.0))
def test_velocity_barrier_value_and_lie_derivatives(setup, delta_v):
    z, mass, inertia, a1, a2, others, u = setup
    args = (mass, inertia, a1, a2, others, u)
    bar = velocity_barrier(dynamics(z, mass, inertia, a1, a2, others), delta_v)
    assert bar.degree == 1
    assert bar.kind == "v"
    assert math.isclose(bar.h, h_v_of(z, delta_v), rel_tol=1e-12, abs_tol=1e-12)
    h_dot, _ = derivatives(lambda zz: h_v_of(zz, delta_v), z, args)
    v = np.hypot(z[1], z[3])
    acc = np.abs(field(z, *args)[[1, 3]]).sum()
    assert close(bar.top_derivative(u), h_dot, 2 * v * acc)


# -- h_omega: relative degree 1 ---------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(setup=setups(), delta_omega=fl(0.1, 3.0))
def test_omega_barrier_value_and_lie_derivatives(setup, delta_omega):
    z, mass, inertia, a1, a2, others, u = setup
    args = (mass, inertia, a1, a2, others, u)
    bar = omega_barrier(dynamics(z, mass, inertia, a1, a2, others), delta_omega)
    assert bar.degree == 1
    assert bar.kind == "omega"
    assert math.isclose(bar.h, h_omega_of(z, delta_omega), rel_tol=1e-12, abs_tol=1e-12)
    h_dot, _ = derivatives(lambda zz: h_omega_of(zz, delta_omega), z, args)
    scale = 2 * abs(z[5]) * abs(field(z, *args)[5])
    assert close(bar.top_derivative(u), h_dot, scale)


# -- h_d: relative degree 2 -------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    setup=setups(),
    point=st.tuples(fl(-1.5, 1.5), fl(-1.5, 1.5)),
    obstacle=st.tuples(fl(-8, 8), fl(-8, 8)),
    delta_p=fl(0.05, 1.0),
    u2=st.tuples(fl(-30, 30), fl(-30, 30), fl(-30, 30), fl(-30, 30)),
)
def test_distance_barrier_value_and_lie_derivatives(setup, point, obstacle, delta_p, u2):
    z, mass, inertia, a1, a2, others, u = setup
    point, obstacle = np.array(point), np.array(obstacle)
    h0 = h_d_of(z, point, obstacle, delta_p)
    assume(h0 + delta_p**2 > 0.01)  # |d| >= 0.1: keep the geometry well conditioned
    pd = dynamics(z, mass, inertia, a1, a2, others)
    bar = distance_barrier(pd, point, obstacle, delta_p, key="d/3/1")
    assert (bar.key, bar.kind, bar.degree) == ("d/3/1", "d", 2)
    assert math.isclose(bar.h, h0, rel_tol=1e-12, abs_tol=1e-12)

    def h(zz):
        return h_d_of(zz, point, obstacle, delta_p)

    # Scale of the terms of h_dot and h_ddot (for the absolute part of the tolerance).
    dist = math.sqrt(h0 + delta_p**2)
    speed = np.hypot(z[1], z[3]) + abs(z[5]) * np.hypot(*point)
    acc = np.abs(field(z, mass, inertia, a1, a2, others, u)[[1, 3, 5]]).sum()
    scale1 = 2 * dist * speed
    scale2 = 2 * speed**2 + 2 * dist * (acc * (1 + np.hypot(*point)) + z[5] ** 2 * 1.5)

    h_dot, h_ddot = derivatives(h, z, (mass, inertia, a1, a2, others, u))
    assert close(bar.lf, h_dot, scale1)
    assert close(bar.top_derivative(u), h_ddot, scale2, rel=1e-5)

    # L_g h_d = 0: h_dot along the flow is the same for another input, and equals lf.
    u2 = np.array(u2)
    h_dot2, h_ddot2 = derivatives(h, z, (mass, inertia, a1, a2, others, u2))
    assert close(h_dot2, h_dot, scale1)
    assert close(bar.lf, h_dot2, scale1)
    # ... while h_ddot does depend on u (through L_g L_f h): the affine model gets it right.
    acc2 = np.abs(field(z, mass, inertia, a1, a2, others, u2)[[1, 3, 5]]).sum()
    scale2b = 2 * speed**2 + 2 * dist * (acc2 * (1 + np.hypot(*point)) + z[5] ** 2 * 1.5)
    assert close(bar.top_derivative(u2), h_ddot2, scale2b, rel=1e-5)


@settings(max_examples=30, deadline=None)
@given(
    setup=setups(),
    pairs=st.lists(
        st.tuples(fl(-1.5, 1.5), fl(-1.5, 1.5), fl(-8, 8), fl(-8, 8)), min_size=1, max_size=6
    ),
    delta_p=fl(0.05, 1.0),
)
def test_vectorised_distance_barriers_match_the_single_ones(setup, pairs, delta_p):
    """distance_barriers (many pairs at once) is distance_barrier pair by pair, and its values
    follow the true flow like the single one (checked on the first pair)."""
    z, mass, inertia, a1, a2, others, u = setup
    pd = dynamics(z, mass, inertia, a1, a2, others)
    pts = np.array([p[:2] for p in pairs])
    obs = np.array([p[2:] for p in pairs])
    keys = [f"d/{i}/{i % 3}" for i in range(len(pairs))]
    many = distance_barriers(pd, pts, obs, delta_p, keys)
    assert [b.key for b in many] == keys
    for bar, p, o in zip(many, pts, obs, strict=True):
        one = distance_barrier(pd, p, o, delta_p, bar.key)
        assert (bar.kind, bar.degree) == ("d", 2)
        assert math.isclose(bar.h, h_d_of(z, p, o, delta_p), rel_tol=1e-12, abs_tol=1e-12)
        for name in ("h", "lf", "lf2"):
            assert math.isclose(getattr(bar, name), getattr(one, name), rel_tol=1e-12, abs_tol=1e-9)
        np.testing.assert_allclose(bar.lg, one.lg, rtol=1e-12, atol=1e-12)
        assert math.isclose(
            bar.top_derivative(u), one.top_derivative(u), rel_tol=1e-12, abs_tol=1e-9
        )
    assume(h_d_of(z, pts[0], obs[0], delta_p) + delta_p**2 > 0.01)
    h_dot, h_ddot = derivatives(
        lambda zz: h_d_of(zz, pts[0], obs[0], delta_p), z, (mass, inertia, a1, a2, others, u)
    )
    assert math.isclose(many[0].lf, h_dot, rel_tol=1e-6, abs_tol=1e-5)
    assert math.isclose(many[0].top_derivative(u), h_ddot, rel_tol=1e-5, abs_tol=1e-3)


def test_vectorised_distance_barriers_empty():
    pd = dynamics(np.zeros(6), 1.0, 1.0, np.array([0.0, 1.0]), np.array([0.0, -1.0]), np.zeros(3))
    assert distance_barriers(pd, np.zeros((0, 2)), np.zeros((0, 2)), 0.5, []) == []


def test_distance_barrier_hand_worked():
    """Load at rest at the origin, theta = 0, point (1, 0), obstacle (3, 0), pushed by F_x = m."""
    mass, inertia = 2.0, 0.5
    a1, a2 = np.array([0.0, 0.5]), np.array([0.0, -0.5])
    z = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 2.0])  # moving +x at 1 m/s, spinning at 2 rad/s
    pd = dynamics(z, mass, inertia, a1, a2, np.zeros(3))
    bar = distance_barrier(pd, np.array([1.0, 0.0]), np.array([3.0, 0.0]), 0.5)
    # d = (1, 0) - (3, 0) = (-2, 0); d_dot = v + omega J r = (1, 0) + 2 (0, 1) = (1, 2)
    assert math.isclose(bar.h, 4.0 - 0.25)
    assert math.isclose(bar.lf, 2 * (-2.0 * 1.0))
    # h_ddot = 2 |d_dot|^2 + 2 d.(a + alpha J r - omega^2 r); u pushes F_x = 2 N at both points
    u = np.array([1.0, 1.0, 0.0, 0.0])  # a = (1, 0), moment = -0.5*1 + 0.5*1 = 0
    expected = 2 * 5.0 + 2 * (-2.0) * (1.0 - 4.0 * 1.0)
    assert math.isclose(bar.top_derivative(u), expected)


def test_velocity_and_omega_barrier_hand_worked():
    mass, inertia = 4.0, 2.0
    a1, a2 = np.array([0.5, 0.0]), np.array([-0.5, 0.0])
    z = np.array([0.0, 0.6, 0.0, -0.8, 0.0, 0.3])
    others = np.array([2.0, 4.0, 1.0])
    pd = dynamics(z, mass, inertia, a1, a2, others)
    u = np.array([1.0, 0.0, 0.0, 2.0])  # F1 = (1, 0) at r1, F2 = (0, 2) at r2
    hv = velocity_barrier(pd, 1.5)
    assert math.isclose(hv.h, 2.25 - 1.0)
    a = (others[:2] + np.array([1.0, 2.0])) / mass  # (0.75, 1.5)
    assert math.isclose(hv.top_derivative(u), -2 * (0.6 * a[0] - 0.8 * a[1]))
    hw = omega_barrier(pd, 0.5)
    assert math.isclose(hw.h, 0.25 - 0.09)
    moment = 0.5 * 0.0 + (-0.5) * 2.0  # r1 x F1 + r2 x F2 with F1 = (1, 0), F2 = (0, 2)
    alpha = (others[2] + moment) / inertia
    assert math.isclose(hw.top_derivative(u), -2 * 0.3 * alpha)


# -- predictive barrier value, eqs. (46)-(47) -------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(setup=setups(), dt=fl(1e-3, 0.1))
def test_predicted_next_is_eq_46_and_47(setup, dt):
    z, mass, inertia, a1, a2, others, u = setup
    pd = dynamics(z, mass, inertia, a1, a2, others)
    acc = field(z, mass, inertia, a1, a2, others, u)
    # (46) for degree 1, with h_dot hand-computed from the true accelerations.
    hv = velocity_barrier(pd, 1.0)
    hv_dot = -2 * (z[1] * acc[1] + z[3] * acc[3])
    assert math.isclose(
        hv.predicted_next(u, dt), h_v_of(z, 1.0) + dt * hv_dot, rel_tol=1e-9, abs_tol=1e-9
    )
    hw = omega_barrier(pd, 0.7)
    hw_dot = -2 * z[5] * acc[5]
    assert math.isclose(
        hw.predicted_next(u, dt), h_omega_of(z, 0.7) + dt * hw_dot, rel_tol=1e-9, abs_tol=1e-9
    )
    # (47) for degree 2: h + dt h_dot + dt^2/2 h_ddot(u), h_dot and h_ddot by hand.
    point, obstacle = np.array([0.4, -0.3]), np.array([1.0, 2.0])
    hd = distance_barrier(pd, point, obstacle, 0.3)
    c, s = math.cos(z[4]), math.sin(z[4])
    r = np.array([c * point[0] - s * point[1], s * point[0] + c * point[1]])
    jr = np.array([-r[1], r[0]])
    d = np.array([z[0], z[2]]) + r - obstacle
    d_dot = np.array([z[1], z[3]]) + z[5] * jr
    d_ddot = acc[[1, 3]] + acc[5] * jr - z[5] ** 2 * r
    h = float(d @ d) - 0.09
    h_dot = 2 * float(d @ d_dot)
    h_ddot = 2 * float(d_dot @ d_dot) + 2 * float(d @ d_ddot)
    expected = h + dt * h_dot + 0.5 * dt * dt * h_ddot
    assert math.isclose(hd.predicted_next(u, dt), expected, rel_tol=1e-9, abs_tol=1e-9)


@settings(max_examples=40, deadline=None)
@given(setup=setups(), seed=st.integers(0, 2**32 - 1), pairs=st.integers(0, 6))
def test_step_barriers_equal_the_per_barrier_functions(setup, seed, pairs):
    """The controller's compiled pass (``step_barriers``) gives h, L_f h, L_f^2 h and L_g of
    ``velocity_barrier``, ``omega_barrier`` and ``distance_barriers``, row for row."""
    z, mass, inertia, a1, a2, others, _ = setup
    pd = dynamics(z, mass, inertia, a1, a2, others)
    rng = np.random.default_rng(seed)
    points, obstacles = rng.normal(0, 1, (pairs, 2)), rng.normal(0, 3, (pairs, 2))
    keys = [f"d/0/{i}" for i in range(pairs)]
    bs = step_barriers(pd, 1.0, 0.6, points, obstacles, 0.3, keys)
    ref = [velocity_barrier(pd, 1.0), omega_barrier(pd, 0.6)]
    ref += distance_barriers(pd, points, obstacles, 0.3, keys)
    assert bs.keys == tuple(b.key for b in ref)
    assert bs.kinds == tuple(b.kind for b in ref)
    for got, b in zip(bs, ref, strict=True):
        assert got.degree == b.degree
        for name in ("h", "lf", "lf2"):
            assert getattr(got, name) == pytest.approx(getattr(b, name), rel=1e-12, abs=1e-9)
        np.testing.assert_allclose(got.lg, b.lg, rtol=1e-12, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(setup=setups(), seed=st.integers(0, 2**32 - 1), pairs=st.integers(1, 6))
def test_constraint_rows_with_the_layout_memo_equal_a_fresh_computation(setup, seed, pairs):
    """Three steps: the same layout twice (the memo's gains matrix is reused, only h, L_f h
    and L_f^2 h move), then a new obstacle point: every row equals ``constraint_rows``
    computed without the memo, and the gains cache ends up the same."""
    from cotransport_agent.config import FollowerGains
    from cotransport_agent.ecbf import constraint_rows

    z, mass, inertia, a1, a2, others, _ = setup
    rng = np.random.default_rng(seed)
    g = FollowerGains()
    keys = tuple(f"d/0/{i}" for i in range(pairs))
    gains_memo, gains_plain, memo = {}, {}, {}
    u_nom = rng.normal(0, 5, 4)
    for step in range(3):
        zk = np.asarray(z) + rng.normal(0, 0.01, 6) * step
        pd = dynamics(zk, mass, inertia, a1, a2, others)
        if step == 2:
            keys = (*keys, "d/9/0")
        n = len(keys)
        points, obstacles = rng.normal(0, 1, (n, 2)), rng.normal(0, 3, (n, 2))
        bs = step_barriers(pd, 1.0, 0.6, points, obstacles, 0.3, keys)
        got = constraint_rows(bs, gains_memo, g, u_nom, memo)
        want = constraint_rows(bs, gains_plain, g, u_nom)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        assert gains_memo == gains_plain
