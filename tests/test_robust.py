"""Barrier margins from the estimator's uncertainty (cotransport_agent.robust).

The sensitivity S (per axis x, y, theta; columns [q, q_dot, w]) of a QP row's residual r is
checked entry by entry against central finite differences of r computed with the barrier
functions themselves (cotransport_agent.barrier) at a PredictiveDynamics rebuilt from the
perturbed state:

- h_v, h_omega: r = L_f h + L_g h u + alpha h;
- h_d: r = L_f^2 h + L_g L_f h u + k1 L_f h + k0 h with fixed gains, the obstacle point measured
  relative to the load (o = p + R(theta) o_b for a fixed body-frame offset o_b), so that it
  moves with a perturbed pose but not with a perturbed velocity or team wrench.

r is quadratic in the velocities and linear in the team wrench, so there central differences
are exact up to rounding; in theta it is trigonometric, and a step of 1e-5 rad leaves a
truncation error of ~1e-11 of its scale. A relative tolerance of 1e-7 of the size of the
terms of r therefore fits, and is far below any wrong term.

The closed forms hold the own input's wrench fixed: they do not differentiate the moment arms
r1 = R(theta) a1, r2 = R(theta) a2 of u, which also rotate with theta. The theta column is thus
checked with the input's wrench held fixed, and the difference to the full derivative is checked
to be exactly that omitted term (it is -2 (d . J r) / I (r1 . F1 + r2 . F2) for h_d and
+2 omega / I (r1 . F1 + r2 . F2) for h_omega).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.barrier import distance_barrier, omega_barrier, velocity_barrier
from cotransport_agent.prediction import PredictiveDynamics, f_vector, g_matrix
from cotransport_agent.robust import (
    distance_sensitivity,
    margins,
    omega_sensitivity,
    row_margins,
    velocity_sensitivity,
)

# (index in z, index in others) of each axis' [q, q_dot] and w
Z_INDEX = [(0, 1), (2, 3), (4, 5)]
STEP = 1e-5
RTOL = 1e-7


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


vec2 = st.tuples(fl(-1.0, 1.0), fl(-1.0, 1.0))


def rot(theta: float, p) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


@st.composite
def setups(draw):
    """A random state z, team wrench, load model, attachments (body frame) and input u."""
    z = np.array(
        [
            draw(fl(-5, 5)),
            draw(fl(-3, 3)),
            draw(fl(-5, 5)),
            draw(fl(-3, 3)),
            draw(fl(-math.pi, math.pi)),
            draw(fl(-3, 3)),
        ]
    )
    others = np.array([draw(fl(-50, 50)), draw(fl(-50, 50)), draw(fl(-20, 20))])
    mass, inertia = draw(fl(0.5, 50)), draw(fl(0.1, 20))
    a1, a2 = np.array(draw(vec2)), np.array(draw(vec2))
    assume(np.hypot(*(a1 - a2)) > 0.05)
    u = np.array([draw(fl(-30, 30)) for _ in range(4)])
    return z, others, mass, inertia, a1, a2, u


def dynamics(z, others, mass, inertia, a1, a2, arms_theta=None) -> PredictiveDynamics:
    """What ZerothOrderPredictor.update builds; the input's moment arms at ``arms_theta``
    (default: the state's theta)."""
    theta = z[4] if arms_theta is None else arms_theta
    g, r1, r2 = g_matrix(theta, a1, a2, mass, inertia)
    f = f_vector(z, others, mass, inertia)
    return PredictiveDynamics(z.copy(), f, g, others.copy(), r1, r2, mass, inertia)


def fd_sensitivity(residual, z, others, hold_arms: bool) -> np.ndarray:
    """Central differences of residual(z, others, arms_theta) per axis and [q, q_dot, w]."""
    s = np.zeros((3, 3))
    arms = z[4] if hold_arms else None
    for axis, (iq, iv) in enumerate(Z_INDEX):
        for col, idx in enumerate((iq, iv)):
            zp, zm = z.copy(), z.copy()
            zp[idx] += STEP
            zm[idx] -= STEP
            s[axis, col] = (residual(zp, others, arms) - residual(zm, others, arms)) / (2 * STEP)
        op, om = others.copy(), others.copy()
        op[axis] += STEP
        om[axis] -= STEP
        s[axis, 2] = (residual(z, op, arms) - residual(z, om, arms)) / (2 * STEP)
    return s


def assert_sensitivity(closed, numeric, scale):
    np.testing.assert_allclose(closed, numeric, rtol=RTOL, atol=RTOL * (1.0 + scale))


def arm_work(pd: PredictiveDynamics, u: np.ndarray) -> float:
    """r1 . F1 + r2 . F2 for u = [F1x F2x F1y F2y]: minus the derivative of the input's moment
    r1 x F1 + r2 x F2 with respect to theta (d r / d theta = J r)."""
    return float(pd.r1 @ u[[0, 2]] + pd.r2 @ u[[1, 3]])


# -- h_v ---------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(setup=setups(), alpha=fl(0.1, 10.0), delta_v=fl(0.1, 3.0))
def test_velocity_sensitivity_is_the_derivative_of_the_row(setup, alpha, delta_v):
    z, others, mass, inertia, a1, a2, u = setup

    def residual(zz, oo, arms):
        bar = velocity_barrier(dynamics(zz, oo, mass, inertia, a1, a2, arms), delta_v)
        return bar.top_derivative(u) + alpha * bar.h

    pd = dynamics(z, others, mass, inertia, a1, a2)
    closed = velocity_sensitivity(pd, u, alpha)
    v = np.hypot(z[1], z[3])
    scale = 2 * v * (np.abs(others[:2]).sum() + 2 * np.abs(u).sum()) / mass + alpha * (v * v + 9)
    # h_v does not depend on theta at all: holding the arms changes nothing
    assert_sensitivity(closed, fd_sensitivity(residual, z, others, hold_arms=False), scale)
    assert_sensitivity(closed, fd_sensitivity(residual, z, others, hold_arms=True), scale)


# -- h_omega -----------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(setup=setups(), alpha=fl(0.1, 10.0), delta_omega=fl(0.1, 3.0))
def test_omega_sensitivity_is_the_derivative_of_the_row(setup, alpha, delta_omega):
    z, others, mass, inertia, a1, a2, u = setup

    def residual(zz, oo, arms):
        bar = omega_barrier(dynamics(zz, oo, mass, inertia, a1, a2, arms), delta_omega)
        return bar.top_derivative(u) + alpha * bar.h

    pd = dynamics(z, others, mass, inertia, a1, a2)
    closed = omega_sensitivity(pd, u, alpha)
    w = abs(z[5])
    scale = 2 * w * (abs(others[2]) + 2 * np.abs(u).sum()) / inertia + alpha * (w * w + 9)
    held = fd_sensitivity(residual, z, others, hold_arms=True)
    assert_sensitivity(closed, held, scale)
    # with the arms rotating too, the only difference is the omitted theta term
    full = fd_sensitivity(residual, z, others, hold_arms=False)
    omitted = np.zeros((3, 3))
    omitted[2, 0] = 2.0 * z[5] / inertia * arm_work(pd, u)
    assert_sensitivity(closed + omitted, full, scale)


# -- h_d ---------------------------------------------------------------------------------------
@st.composite
def geometries(draw):
    """Protected point (body frame), obstacle offset from the load (body frame), delta_p and
    ECBF gains from two negative poles (k0 = l1 l2, k1 = -(l1 + l2))."""
    point = np.array([draw(fl(-1.5, 1.5)), draw(fl(-1.5, 1.5))])
    offset = np.array([draw(fl(-6, 6)), draw(fl(-6, 6))])
    assume(np.hypot(*(point - offset)) > 0.1)
    l1, l2 = draw(fl(-20, -0.1)), draw(fl(-20, -0.1))
    return point, offset, draw(fl(0.05, 1.0)), l1 * l2, -(l1 + l2)


def distance_residual(point, offset, delta_p, k0, k1, u, mass, inertia, a1, a2):
    def residual(zz, oo, arms):
        pd = dynamics(zz, oo, mass, inertia, a1, a2, arms)
        obstacle = zz[[0, 2]] + rot(zz[4], offset)  # measured relative to the load
        bar = distance_barrier(pd, point, obstacle, delta_p)
        return bar.top_derivative(u) + k1 * bar.lf + k0 * bar.h

    return residual


def distance_scale(z, others, mass, inertia, u, point, offset, k0, k1):
    dist = np.hypot(*(point - offset))
    arm = np.hypot(*point)
    speed = np.hypot(z[1], z[3]) + abs(z[5]) * arm
    acc = (np.abs(others[:2]).sum() + 2 * np.abs(u).sum()) / mass
    alpha = (abs(others[2]) + 2 * np.abs(u).sum()) / inertia
    h_ddot = 2 * speed**2 + 2 * dist * (acc + alpha * arm + z[5] ** 2 * arm)
    return h_ddot + k1 * 2 * dist * speed + k0 * dist * dist


@settings(max_examples=80, deadline=None)
@given(setup=setups(), geometry=geometries())
def test_distance_sensitivity_is_the_derivative_of_the_row(setup, geometry):
    z, others, mass, inertia, a1, a2, u = setup
    point, offset, delta_p, k0, k1 = geometry
    residual = distance_residual(point, offset, delta_p, k0, k1, u, mass, inertia, a1, a2)
    pd = dynamics(z, others, mass, inertia, a1, a2)
    obstacle = z[[0, 2]] + rot(z[4], offset)
    closed = distance_sensitivity(
        pd, point[None], obstacle[None], u, np.array([k0]), np.array([k1])
    )[0]
    scale = distance_scale(z, others, mass, inertia, u, point, offset, k0, k1)
    held = fd_sensitivity(residual, z, others, hold_arms=True)
    assert_sensitivity(closed, held, scale)
    # the pose does not enter h_d through the position at all (the obstacle moves along)
    assert np.all(closed[:2, 0] == 0.0)
    # with the input's arms rotating too, the only difference is the omitted theta term
    d = rot(z[4], point - offset)
    jr = rot(z[4] + math.pi / 2, point)
    omitted = np.zeros((3, 3))
    omitted[2, 0] = -2.0 * float(d @ jr) / inertia * arm_work(pd, u)
    full = fd_sensitivity(residual, z, others, hold_arms=False)
    assert_sensitivity(closed + omitted, full, scale)


@settings(max_examples=20, deadline=None)
@given(setup=setups(), geometry=st.lists(geometries(), min_size=1, max_size=5))
def test_distance_sensitivity_rows_are_the_pairs(setup, geometry):
    """Many (point, obstacle) pairs at once give each pair's own derivative."""
    z, others, mass, inertia, a1, a2, u = setup
    pd = dynamics(z, others, mass, inertia, a1, a2)
    points = np.array([g[0] for g in geometry])
    obstacles = np.array([z[[0, 2]] + rot(z[4], g[1]) for g in geometry])
    k0, k1 = np.array([g[3] for g in geometry]), np.array([g[4] for g in geometry])
    closed = distance_sensitivity(pd, points, obstacles, u, k0, k1)
    assert closed.shape == (len(geometry), 3, 3)
    for row, (point, offset, delta_p, g0, g1) in zip(closed, geometry, strict=True):
        residual = distance_residual(point, offset, delta_p, g0, g1, u, mass, inertia, a1, a2)
        scale = distance_scale(z, others, mass, inertia, u, point, offset, g0, g1)
        assert_sensitivity(row, fd_sensitivity(residual, z, others, hold_arms=True), scale)


def test_distance_sensitivity_hand_worked():
    """Load at the origin, theta = 0, moving +x at 1 m/s and spinning at 2 rad/s; point (1, 0),
    obstacle 2 m ahead of it at (3, 0); no team wrench, no input (as in test_barrier)."""
    mass, inertia = 2.0, 0.5
    z = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 2.0])
    pd = dynamics(z, np.zeros(3), mass, inertia, np.array([0.0, 0.5]), np.array([0.0, -0.5]))
    k0, k1 = 6.0, 5.0
    s = distance_sensitivity(
        pd,
        np.array([[1.0, 0.0]]),
        np.array([[3.0, 0.0]]),
        np.zeros(4),
        np.array([k0]),
        np.array([k1]),
    )[0]
    # r = (1, 0), J r = (0, 1), d = (-2, 0), J d = (0, -2), d_dot = v + omega J r = (1, 2),
    # acc = -omega^2 r = (-4, 0); d . r = -2, d . J r = 0
    expected = np.zeros((3, 3))
    expected[0, 1], expected[1, 1] = 4 * 1 + 2 * k1 * -2, 4 * 2 + 0  # 4 d_dot + 2 k1 d
    expected[0, 2], expected[1, 2] = 2 * -2 / mass, 0.0  # 2 d / m
    # theta: -4 w d_dot.r + 2 Jd.acc - 2 alpha d.r - 2 w^2 d.Jr + 2 k1 Jd.v
    expected[2, 0] = -4 * 2 * 1 + 2 * 0 - 0 - 0 + 2 * k1 * 0
    # omega: 4 d_dot.Jr - 4 w d.r + 2 k1 d.Jr
    expected[2, 1] = 4 * 2 - 4 * 2 * -2 + 0
    expected[2, 2] = 0.0  # 2 d.Jr / I
    np.testing.assert_allclose(s, expected, rtol=1e-12, atol=1e-12)


# -- margins -----------------------------------------------------------------------------------
def random_covariances(rng, n=3):
    out = np.zeros((n, 3, 3))
    for a in range(n):
        m = rng.normal(size=(3, 3))
        out[a] = m @ m.T
    return out


def test_margins_zero_covariance_gives_zero():
    rng = np.random.default_rng(0)
    sens = rng.normal(size=(5, 3, 3))
    np.testing.assert_array_equal(margins(sens, np.zeros((3, 3, 3)), 2.0), np.zeros(5))


@pytest.mark.parametrize("kappa", [0.0, 0.5, 1.0, 3.0])
def test_margins_scale_linearly_with_kappa(kappa):
    rng = np.random.default_rng(1)
    sens, cov = rng.normal(size=(4, 3, 3)), random_covariances(rng)
    base = margins(sens, cov, 1.0)
    assert np.all(base > 0.0)
    np.testing.assert_allclose(margins(sens, cov, kappa), kappa * base, rtol=1e-14, atol=0)


def test_margins_hand_worked():
    """Two rows. Row 0: x axis [1, 2, 0] on diag(4, 1, 9) -> 4 + 4 = 8; theta axis [0, 0, 3] on
    w variance 1/9 -> 1; y axis [1, -1, 0] on [[1, .5], [.5, 1]] -> 1 + 1 - 1 = 1: total 10.
    Row 1: only y [0, 0, 2] on w variance 4 -> 16."""
    sens = np.zeros((2, 3, 3))
    sens[0, 0] = [1.0, 2.0, 0.0]
    sens[0, 1] = [1.0, -1.0, 0.0]
    sens[0, 2] = [0.0, 0.0, 3.0]
    sens[1, 1] = [0.0, 0.0, 2.0]
    cov = np.zeros((3, 3, 3))
    cov[0] = np.diag([4.0, 1.0, 9.0])
    cov[1] = [[1.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 4.0]]
    cov[2] = np.diag([0.0, 0.0, 1.0 / 9.0])
    np.testing.assert_allclose(margins(sens, cov, 2.0), [2.0 * math.sqrt(10.0), 8.0], rtol=1e-14)


def test_margin_is_the_std_of_the_linearised_residual():
    """kappa = 1: the margin of h_d is the std of r over estimation errors drawn from the
    covariance (small, so that r is linear in them), by sampling."""
    rng = np.random.default_rng(5)
    mass, inertia = 20.0, 2.7
    a1, a2 = np.array([0.15, 0.4]), np.array([-0.15, 0.4])
    z = np.array([1.0, 0.4, -0.5, -0.3, 0.7, 0.5])
    others = np.array([10.0, -6.0, 2.0])
    u = np.array([5.0, -3.0, 2.0, 4.0])
    point, offset, k0, k1 = np.array([0.5, 0.4]), np.array([1.5, 1.0]), 8.0, 6.0
    residual = distance_residual(point, offset, 0.3, k0, k1, u, mass, inertia, a1, a2)
    cov = random_covariances(rng) * 1e-6
    pd = dynamics(z, others, mass, inertia, a1, a2)
    obstacle = z[[0, 2]] + rot(z[4], offset)
    sens = distance_sensitivity(pd, point[None], obstacle[None], u, np.array([k0]), np.array([k1]))
    samples = []
    chol = [np.linalg.cholesky(c) for c in cov]
    for _ in range(4000):
        e = np.array([c @ rng.normal(size=3) for c in chol])  # per axis [q, q_dot, w]
        zz, oo = z.copy(), others.copy()
        for axis, (iq, iv) in enumerate(Z_INDEX):
            zz[iq] += e[axis, 0]
            zz[iv] += e[axis, 1]
            oo[axis] += e[axis, 2]
        samples.append(residual(zz, oo, z[4]))  # the input's arms held (module docstring)
    assert margins(sens, cov, 1.0)[0] == pytest.approx(np.std(samples), rel=0.05)


@settings(max_examples=40, deadline=None)
@given(setup=setups(), seed=st.integers(0, 2**32 - 1), pairs=st.integers(0, 6))
def test_row_margins_equal_the_margins_of_the_sensitivities(setup, seed, pairs):
    """The controller's compiled pass (``row_margins``) gives the margins of the closed-form
    sensitivities above, row for row: h_v, h_omega, then each h_d pair."""
    z, others, mass, inertia, a1, a2, u = setup
    pd = dynamics(z, others, mass, inertia, a1, a2)
    rng = np.random.default_rng(seed)
    points, obstacles = rng.normal(0, 1, (pairs, 2)), rng.normal(0, 3, (pairs, 2))
    k = rng.uniform(0.1, 50.0, (pairs, 2))
    cov = random_covariances(rng)
    rows = [velocity_sensitivity(pd, u, 2.0)[None], omega_sensitivity(pd, u, 3.0)[None]]
    rows.append(distance_sensitivity(pd, points, obstacles, u, k[:, 0], k[:, 1]))
    expected = margins(np.concatenate(rows), cov, 1.5)
    got = row_margins(pd, u, 2.0, 3.0, points, obstacles, k, cov, 1.5)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)
