"""Force allocation between an agent's two attachment points, eq. (24), and eqs. (6)-(8)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.allocation import allocate, moment_row, wrench_matrix, wrench_of


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


point = st.tuples(fl(-2.0, 2.0), fl(-2.0, 2.0)).map(np.array)
force = st.tuples(fl(-100.0, 100.0), fl(-100.0, 100.0)).map(np.array)
u_vec = st.tuples(*[fl(-50.0, 50.0)] * 4).map(np.array)


def cross(r: np.ndarray, f: np.ndarray) -> float:
    return float(r[0] * f[1] - r[1] * f[0])


def net(u: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Eqs. (6)-(8) by hand: F1 = (u0, u2) at r1, F2 = (u1, u3) at r2."""
    f1, f2 = np.array([u[0], u[2]]), np.array([u[1], u[3]])
    f = f1 + f2
    return np.array([f[0], f[1], cross(r1, f1) + cross(r2, f2)])


@settings(max_examples=60, deadline=None)
@given(r1=point, r2=point, u=u_vec)
def test_moment_row_and_wrench_of_match_cross_products(r1, r2, u):
    expected = net(u, r1, r2)
    assert moment_row(r1, r2) @ u == pytest.approx(expected[2], rel=1e-12, abs=1e-9)
    assert wrench_of(u, r1, r2) == pytest.approx(expected, rel=1e-12, abs=1e-9)
    assert wrench_matrix(r1, r2).shape == (3, 4)


@settings(max_examples=80, deadline=None)
@given(r1=point, r2=point, f=force, m=fl(-50.0, 50.0))
def test_allocate_reproduces_the_wrench(r1, r2, f, m):
    assume(np.hypot(*(r1 - r2)) > 0.05)
    u = allocate(f, m, r1, r2)
    assert u.shape == (4,)
    np.testing.assert_allclose(net(u, r1, r2), [f[0], f[1], m], rtol=0, atol=1e-9)
    np.testing.assert_allclose(wrench_of(u, r1, r2), [f[0], f[1], m], rtol=0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(r1=point, r2=point, f=force, m=fl(-50.0, 50.0), coeff=fl(-10.0, 10.0))
def test_allocate_is_the_minimum_norm_solution(r1, r2, f, m, coeff):
    assume(np.hypot(*(r1 - r2)) > 0.05)
    assume(abs(coeff) > 1e-3)
    u = allocate(f, m, r1, r2)
    w = wrench_matrix(r1, r2)
    rhs = np.array([f[0], f[1], m])
    # Same as the pseudo-inverse / least-squares minimum-norm solution.
    np.testing.assert_allclose(u, np.linalg.pinv(w) @ rhs, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(u, np.linalg.lstsq(w, rhs, rcond=None)[0], rtol=1e-9, atol=1e-9)
    # u is orthogonal to the null space of W, so every other solution u + n is longer.
    null = np.linalg.svd(w)[2][-1]
    assert np.allclose(w @ null, 0.0, atol=1e-12)
    assert abs(u @ null) <= 1e-9 * (1 + np.linalg.norm(u))
    other = u + coeff * null
    np.testing.assert_allclose(net(other, r1, r2), rhs, atol=1e-8)
    assert np.linalg.norm(other) > np.linalg.norm(u)


def test_allocate_hand_worked():
    """Two points at (0, +-1): a pure moment M is a force couple +-M/2 along x."""
    r1, r2 = np.array([0.0, 1.0]), np.array([0.0, -1.0])
    u = allocate(np.zeros(2), 4.0, r1, r2)
    # r x F = -r_y F_x: F1x = -2 at r1 (moment +2), F2x = +2 at r2 (moment +2).
    np.testing.assert_allclose(u, [-2.0, 2.0, 0.0, 0.0], atol=1e-12)
    # A pure force is split evenly (the least-norm split) when it makes no moment.
    u = allocate(np.array([6.0, -4.0]), 0.0, r1, r2)
    np.testing.assert_allclose(u, [3.0, 3.0, -2.0, -2.0], atol=1e-12)
    assert math.isclose(float(np.linalg.norm(u)), math.sqrt(9 + 9 + 4 + 4))
