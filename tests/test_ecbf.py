"""ECBF pole placement at instantiation, section III-C (eqs. 14-19) and eq. (44).

For relative degree 2, h_ddot >= -K eta with eta = [h, h_dot] and K = [l1 l2, -(l1 + l2)]
places the poles of the closed loop eta_dot = (F - G K) eta at l1, l2. With y_1 = h_dot - l1 h
(the recursion (17) written with the poles' sign), h(t) >= 0 along the closed loop whenever
h(0) >= 0 and y_1(0) >= 0, which l1 = min(h_dot/h, -c1) provides.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.ecbf import EcbfGains, place_poles

C1, C2, LIMIT = 2.0, 4.0, 50.0


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def closed_loop(gains: EcbfGains) -> np.ndarray:
    """F - G K of (14)-(15) for r = 2: the companion matrix."""
    k0, k1 = gains.k
    return np.array([[0.0, 1.0], [-k0, -k1]])


def trajectory_h(gains: EcbfGains, h0: float, hd0: float) -> np.ndarray:
    """h(t) = C exp((F - G K) t) eta_0 on a grid of 0 <= t <= 40 / min|lambda|: 400 fine
    steps over the transient, then 200 coarse ones (exact transition matrices per step)."""
    a = closed_loop(gains)
    slow = min(abs(gains.lambda1), abs(gains.lambda2))
    eta = np.array([h0, hd0], dtype=float)
    out = [eta[0]]
    for steps, dt in ((400, 2.0 / slow / 400), (200, 38.0 / slow / 200)):
        e = scipy.linalg.expm(a * dt)
        for _ in range(steps):
            eta = e @ eta
            out.append(eta[0])
    return np.array(out)


# -- hand-worked pole selection ----------------------------------------------------------------
@pytest.mark.parametrize(
    ("h", "hd", "hdd", "rule", "l1", "l2"),
    [
        # h_dot/h = -0.1 > -c1: l1 = -c1. recursive: y1 = -0.1 + 2 = 1.9,
        # (h_ddot - l1 h_dot)/y1 = (1 - 0.2)/1.9 > -c2: l2 = -c2
        (1.0, -0.1, 1.0, "recursive", -2.0, -4.0),
        (1.0, -0.1, 1.0, "paper", -2.0, -4.0),
        # approaching: h_dot/h = -1 > -2 -> l1 = -2; y1 = 1; (-10 - 2)/1 = -12 -> l2 = -12
        (1.0, -1.0, -10.0, "recursive", -2.0, -12.0),
        # paper: h_dot < 0 so h_ddot/h_dot carries no constraint -> l2 = -c2
        (1.0, -1.0, -10.0, "paper", -2.0, -4.0),
        # fast approach: h_dot/h = -3 < -2 -> l1 = -3; y1 = -3 + 3 = 0 (no constraint) -> -c2
        (1.0, -3.0, 5.0, "recursive", -3.0, -4.0),
        # receding, hard braking: paper l2 = min(-30/1, -4) = -30;
        # recursive: y1 = 1 + 2*2 = 5, (-30 - (-2)(1))/5 = -5.6
        (2.0, 1.0, -30.0, "paper", -2.0, -30.0),
        (2.0, 1.0, -30.0, "recursive", -2.0, -5.6),
        # clamping to -pole_limit: h_dot/h = -100 -> l1 = -50; y1 = -10 + 5 < 0 -> l2 = -c2
        (0.1, -10.0, 0.0, "recursive", -50.0, -4.0),
        # paper l2 = min(-1000/0.5, -4) = -2000 -> clamped to -50
        (1.0, 0.5, -1000.0, "paper", -2.0, -50.0),
        # already unsafe (h <= 0): the first ratio has no positive denominator -> -c1
        (-0.2, -1.0, 0.0, "recursive", -2.0, -4.0),
        (0.0, -1.0, 0.0, "paper", -2.0, -4.0),
    ],
)
def test_place_poles_hand_worked(h, hd, hdd, rule, l1, l2):
    g = place_poles(h, hd, hdd, C1, C2, LIMIT, rule)
    assert g.lambda1 == pytest.approx(l1, rel=1e-12)
    assert g.lambda2 == pytest.approx(l2, rel=1e-12)
    k0, k1 = g.k
    assert k0 == pytest.approx(l1 * l2, rel=1e-12)
    assert k1 == pytest.approx(-(l1 + l2), rel=1e-12)
    assert g.bound(h, hd) == pytest.approx(-l1 * l2 * h + (l1 + l2) * hd, rel=1e-12, abs=1e-12)


@settings(max_examples=80, deadline=None)
@given(
    h=fl(-5.0, 5.0),
    hd=fl(-50.0, 50.0),
    hdd=fl(-200.0, 200.0),
    c1=fl(0.1, 10.0),
    c2=fl(0.1, 10.0),
    limit=fl(10.0, 100.0),
    rule=st.sampled_from(["recursive", "paper"]),
)
def test_poles_clamped_and_placed(h, hd, hdd, c1, c2, limit, rule):
    g = place_poles(h, hd, hdd, c1, c2, limit, rule)
    assert -limit <= g.lambda1 <= -c1
    assert -limit <= g.lambda2 <= -c2
    # eigenvalues of F - G K are exactly the selected poles
    eig = np.sort(np.linalg.eigvals(closed_loop(g)))
    want = np.sort([g.lambda1, g.lambda2])
    np.testing.assert_allclose(eig.real, want, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(eig.imag, 0.0, atol=1e-6 * limit)
    # lambda_1 = min(h_dot/h, -c1) (within the clamp), for both rules
    if h > 1e-9:
        assert g.lambda1 == pytest.approx(max(min(hd / h, -c1), -limit), rel=1e-12)


# -- what the rules guarantee --------------------------------------------------------------------
@settings(max_examples=50, deadline=None)
@given(
    h0=fl(1e-3, 10.0),
    hd0=fl(-20.0, 20.0),
    hdd=fl(-100.0, 100.0),
    c1=fl(0.2, 8.0),
    c2=fl(0.2, 8.0),
    rule=st.sampled_from(["recursive", "paper"]),
)
def test_closed_loop_keeps_h_nonnegative(h0, hd0, hdd, c1, c2, rule):
    """h(t) of h_ddot = -K eta from (h0, h_dot0) with h0 > 0 never goes below 0, as long as the
    pole limit does not clamp l1 (h_dot/h >= -pole_limit)."""
    assume(hd0 / h0 >= -LIMIT)
    g = place_poles(h0, hd0, hdd, c1, c2, LIMIT, rule)
    assert hd0 - g.lambda1 * h0 >= -1e-12 * (abs(hd0) + h0)  # y_1(z_0) >= 0
    h = trajectory_h(g, h0, hd0)
    assert h[0] == pytest.approx(h0)
    assert h.min() >= -1e-9 * (h0 + abs(hd0))


@settings(max_examples=60, deadline=None)
@given(
    h0=fl(1e-2, 10.0),
    hd0=fl(-20.0, 20.0),
    hdd=fl(-100.0, 100.0),
    c1=fl(0.2, 8.0),
    c2=fl(0.2, 8.0),
)
def test_recursive_rule_makes_the_nominal_input_feasible_at_instantiation(h0, hd0, hdd, c1, c2):
    """(18) for i = 2: with the recursive rule the nominal input meets the ECBF constraint at
    z_0 (h_ddot(u_nom) >= -K eta(z_0)) whenever y_1(z_0) = h_dot - l1 h > 0, i.e. l1 = -c1
    (and no pole is clamped). See the next test for y_1(z_0) = 0."""
    assume(hd0 + c1 * h0 > 1e-6)
    g = place_poles(h0, hd0, hdd, c1, c2, 1e9, "recursive")
    assert g.bound(h0, hd0) <= hdd + 1e-9 * (1 + abs(hdd) + abs(g.k[0] * h0) + abs(g.k[1] * hd0))


def test_fast_approach_leaves_no_choice_for_lambda_2():
    """When h_dot/h < -c1, l1 = h_dot/h makes y_1(z_0) = 0: the bound at z_0 is l1 h_dot for
    any l2, so whether u_nom is feasible there (y_1_dot >= 0) does not depend on the rule."""
    h, hd = 1.0, -3.0
    for hdd in (5.0, 9.0, 12.0):
        bounds = {
            r: place_poles(h, hd, hdd, C1, C2, LIMIT, r).bound(h, hd)
            for r in ("recursive", "paper")
        }
        for b in bounds.values():
            assert b == pytest.approx(-3.0 * -3.0)  # l1 h_dot = 9
        assert (hdd >= 9.0) == (hdd >= bounds["recursive"] - 1e-12)


def test_paper_rule_counterexample_nominal_violates_at_instantiation():
    """The literal (44) ratio h_ddot/h_dot does not satisfy (18) for i = 2: approaching
    (h_dot < 0) and braking hard, l2 = -c2 puts the constraint above h_ddot(u_nom) at the very
    state where the barrier is instantiated. h >= 0 is not at stake (l1 is common to both
    rules); the QP just intervenes immediately."""
    h, hd, hdd = 1.0, -1.0, -10.0
    paper = place_poles(h, hd, hdd, C1, C2, LIMIT, "paper")
    recursive = place_poles(h, hd, hdd, C1, C2, LIMIT, "recursive")
    assert paper.bound(h, hd) == pytest.approx(-8.0 * 1.0 - 6.0 * (-1.0))  # = -2
    assert hdd < paper.bound(h, hd)  # u_nom infeasible at z_0 under the paper rule
    assert hdd >= recursive.bound(h, hd) - 1e-12  # tight, feasible, with the recursive rule
    # both keep h(t) >= 0 from this state
    for g in (paper, recursive):
        assert trajectory_h(g, h, hd).min() >= -1e-12


@pytest.mark.parametrize("rule", ["recursive", "paper"])
def test_pole_limit_clamp_loses_the_guarantee(rule):
    """Documented trade-off: when h_dot/h < -pole_limit (an obstacle that appears close while
    the load rushes at it) l1 is clamped above h_dot/h, y_1(z_0) < 0 and the closed loop
    crosses h = 0."""
    h0, hd0 = 0.1, -10.0
    g = place_poles(h0, hd0, 0.0, C1, C2, LIMIT, rule)
    assert g.lambda1 == -LIMIT
    assert hd0 - g.lambda1 * h0 < 0
    assert trajectory_h(g, h0, hd0).min() < -1e-3
