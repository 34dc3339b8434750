"""The safety QP's priority when it cannot keep every row (cotransport_agent.qp, docs/method.md
"QP"): no contact, then h_d's margin, then h_v, then h_omega, level by level, within the
actuator's octagon; the braking backup as the target when h_d itself cannot be kept.

Rows are written in u = [F1x F2x F1y F2y]; most cases constrain u0 = F1x only, so that the
other components show which target the solution was drawn to.

A level that cannot be kept has its least violation found with a small pull towards u_nom
(``LEVEL_REG``), which biases the relaxed rows by about 1e-6 N per N of the nominal's distance:
the priorities below are checked to ATOL = 1e-5 N. A level that can be kept is held exactly, so
the status and the ``safe`` flag do not depend on that bias (the two tests at the end).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from cotransport_agent.config import QPConfig
from cotransport_agent.qp import CHECK_TOL, SafetyQP, octagon_rows

ATOL = 1e-5
E0 = np.array([1.0, 0.0, 0.0, 0.0])
U_NOM = np.array([0.0, 2.0, -3.0, 4.0])
BACKUP = np.array([-1.0, -5.0, 6.0, 0.5])


@pytest.fixture(params=["daqp", "osqp"])
def qp(request) -> SafetyQP:
    return SafetyQP(QPConfig(max_constraints=16, solver=request.param))


def rows(*pairs):
    a = np.array([p[0] for p in pairs], dtype=float)
    b = np.array([p[1] for p in pairs], dtype=float)
    return a, b


def test_d_is_kept_and_v_relaxed(qp):
    """h_d asks u0 >= 1, h_v asks u0 <= 0: u0 = 1, the rest of u_nom untouched, ``relaxed``,
    the v row's residual 1; in either order."""
    for order in ((0, 1), (1, 0)):
        a, b = rows((E0, 1.0), (-E0, 0.0))
        kinds = ["d", "v"]
        a, b, kinds = a[list(order)], b[list(order)], [kinds[i] for i in order]
        res = qp.solve(U_NOM, a, b, kinds)
        assert res.status == "relaxed"
        np.testing.assert_allclose(res.u, [1.0, 2.0, -3.0, 4.0], atol=ATOL)
        want = np.where(np.array(kinds) == "v", 1.0, 0.0)
        np.testing.assert_allclose(res.slack, want, atol=ATOL)


def test_v_is_kept_and_omega_relaxed(qp):
    a, b = rows((-E0, -0.5), (E0, 2.0))  # h_v: u0 <= 0.5, h_omega: u0 >= 2
    res = qp.solve(U_NOM, a, b, ["v", "omega"], None, BACKUP)
    assert res.status == "relaxed" and res.safe  # no h_d row: nothing to brake for
    np.testing.assert_allclose(res.u, [0.5, 2.0, -3.0, 4.0], atol=ATOL)


def test_d_beats_v_beats_omega_all_at_once(qp):
    """h_d: u0 >= 1; h_v: u0 <= 0 and u1 >= 3; h_omega: u1 <= 1 and u2 >= 0. Each level takes
    what the levels above leave: u0 = 1 (d), u1 = 3 (v's second row, omega gives way),
    u2 = 0 (omega's second row, nobody above minds), u3 = u_nom's."""
    e1, e2 = np.eye(4)[1], np.eye(4)[2]
    a, b = rows((E0, 1.0), (-E0, 0.0), (e1, 3.0), (-e1, -1.0), (e2, 0.0))
    res = qp.solve(U_NOM, a, b, ["d", "v", "v", "omega", "omega"])
    assert res.status == "relaxed"
    np.testing.assert_allclose(res.u, [1.0, 3.0, 0.0, 4.0], atol=ATOL)


def test_contact_beats_d_and_the_backup_is_the_target(qp):
    """Two h_d rows: A asks u0 >= 2 (contact: u0 >= 1), B asks u0 <= 0 (contact: u0 <= 3).
    Contact is kept (u0 >= 1), so B's margin cannot be: its least violation, with A's, leaves
    u0 = 1 (min (2 - u0)^2 + u0^2 over u0 >= 1). With a backup the rest of u is the backup's
    (the point nearest it among those keeping contact and the levels' least violations) and
    the status says ``backup``; without, the rest is u_nom's (``relaxed``). Neither is safe."""
    a, b = rows((E0, 2.0), (-E0, 0.0))
    contact = np.array([1.0, -3.0])
    res = qp.solve(U_NOM, a, b, ["d", "d"], contact, BACKUP)
    assert res.status == "backup" and not res.safe
    np.testing.assert_allclose(res.u, [1.0, *BACKUP[1:]], atol=ATOL)
    assert a[0] @ res.u >= contact[0] - ATOL and a[1] @ res.u >= contact[1] - ATOL
    res = qp.solve(U_NOM, a, b, ["d", "d"], contact, None)
    assert res.status == "relaxed" and not res.safe
    np.testing.assert_allclose(res.u, [1.0, *U_NOM[1:]], atol=ATOL)
    # without the contact level the two margins just split the difference
    res = qp.solve(U_NOM, a, b, ["d", "d"])
    np.testing.assert_allclose(res.u, [1.0, *U_NOM[1:]], atol=ATOL)  # (2 - u0)^2 + u0^2 -> 1


def test_contact_beats_d_where_they_split_differently(qp):
    """A: u0 >= 2 with contact u0 >= 1.8; B: u0 <= 0. Without contact the margins would split
    at u0 = 1; contact holds u0 at 1.8, and the backup then fixes the rest."""
    a, b = rows((E0, 2.0), (-E0, 0.0))
    contact = np.array([1.8, -3.0])
    res = qp.solve(U_NOM, a, b, ["d", "d"], contact, BACKUP)
    assert res.status == "backup"
    np.testing.assert_allclose(res.u, [1.8, *BACKUP[1:]], atol=ATOL)
    assert qp.solve(U_NOM, a, b, ["d", "d"]).u[0] == pytest.approx(1.0, abs=1e-6)


def test_backup_keeps_the_lower_levels_least_violation(qp):
    """Under the backup the rows below h_d still hold to their least violation: h_d A
    (u0 >= 2, contact u0 >= 1) against h_d B (u0 <= 0) as above, and h_v asks u1 >= -1. The
    backup's u1 = -5 breaks it, though the levels above leave room to keep it: u1 = -1."""
    e1 = np.eye(4)[1]
    a, b = rows((E0, 2.0), (-E0, 0.0), (e1, -1.0))  # h_v: u1 >= -1
    contact = np.array([1.0, -3.0, 0.0])
    res = qp.solve(U_NOM, a, b, ["d", "d", "v"], contact, BACKUP)
    assert res.status == "backup"
    # the backup's u1 = -5 breaks h_v, which is feasible with the levels above: u1 = -1
    np.testing.assert_allclose(res.u, [1.0, -1.0, BACKUP[2], BACKUP[3]], atol=ATOL)


def test_the_octagon_is_always_kept(qp):
    """With a 10 N bound per point, h_d asks u0 >= 20: the least violation within the octagon
    is u0 = 10 cos(pi/8), the octagon's edge; u0 never leaves it, whatever the row asks."""
    bounded = SafetyQP(QPConfig(max_constraints=16, solver=qp.config.solver), 10.0)
    c_mat, c = octagon_rows(10.0)
    for kinds in (["d"], ["v"], ["omega"]):
        res = bounded.solve(U_NOM * 0.1, np.array([E0]), np.array([20.0]), kinds)
        assert res.status == "relaxed"
        assert res.u[0] == pytest.approx(10.0 * math.cos(math.pi / 8), abs=1e-6)
        assert np.all(np.abs(c_mat @ res.u) <= c * (1 + 1e-9))
    # with contact and a backup far outside the octagon too
    a, b = rows((E0, 20.0), (-E0, 0.0))
    res = bounded.solve(U_NOM, a, b, ["d", "d"], np.array([15.0, -30.0]), 100.0 * BACKUP)
    assert np.all(np.abs(c_mat @ res.u) <= c * (1 + 1e-9))
    assert res.u[0] == pytest.approx(10.0 * math.cos(math.pi / 8), abs=1e-6)


def test_duplicated_rows_do_not_cycle(qp):
    """Three identical h_d rows u0 >= 1 and a contradicting h_d row u0 <= 0 (the old
    active-set fallback cycled on exactly duplicated rows): the least violation of the level
    is min 3 (1 - u0)^2 + u0^2, u0 = 3/4; and with the contradiction in h_v instead, u0 = 1."""
    a, b = rows((E0, 1.0), (E0, 1.0), (E0, 1.0), (-E0, 0.0))
    res = qp.solve(U_NOM, a, b, ["d"] * 4)
    assert res.status == "relaxed" and not res.safe
    np.testing.assert_allclose(res.u, [0.75, *U_NOM[1:]], atol=ATOL)
    res = qp.solve(U_NOM, a, b, ["d"] * 4, np.full(4, -10.0), BACKUP)
    assert res.status == "backup"
    np.testing.assert_allclose(res.u, [0.75, *BACKUP[1:]], atol=ATOL)
    res = qp.solve(U_NOM, a, b, ["d", "d", "d", "v"])
    assert res.status == "relaxed" and res.safe
    np.testing.assert_allclose(res.u, [1.0, *U_NOM[1:]], atol=ATOL)
    # scaled copies of one row are duplicates too (rows are normalised)
    a2, b2 = rows((E0, 1.0), (3 * E0, 3.0), (0.5 * E0, 0.5), (-E0, 0.0))
    res = qp.solve(U_NOM, a2, b2, ["d", "d", "d", "v"])
    assert res.status == "relaxed"
    np.testing.assert_allclose(res.u, [1.0, *U_NOM[1:]], atol=ATOL)


# -- properties --------------------------------------------------------------------------------
@st.composite
def infeasible_instances(draw):
    """d rows with contact bounds all met by a point u_c (so contact can be kept), their
    margins (b) above the contact bounds, and v / omega rows with random bounds (likely
    contradicting); a random u_nom and backup."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    nd, nv = draw(st.integers(1, 5)), draw(st.integers(0, 5))
    u_c = rng.normal(0.0, 3.0, 4)
    a_d = rng.normal(0.0, 1.0, (nd, 4))
    contact = a_d @ u_c - rng.uniform(0.0, 2.0, nd)
    b_d = contact + rng.uniform(0.0, 8.0, nd)
    a_v = rng.normal(0.0, 1.0, (nv, 4))
    b_v = rng.normal(0.0, 5.0, nv)
    kinds = ["d"] * nd + list(rng.choice(["v", "omega"], size=nv))
    a = np.concatenate([a_d, a_v])
    b = np.concatenate([b_d, b_v])
    order = rng.permutation(nd + nv)
    full_contact = np.concatenate([contact, np.zeros(nv)])
    return (
        rng.normal(0.0, 5.0, 4),
        a[order],
        b[order],
        [kinds[i] for i in order],
        full_contact[order],
        rng.normal(0.0, 5.0, 4),
    )


@settings(max_examples=80, deadline=None)
@given(inst=infeasible_instances(), solver=st.sampled_from(["daqp", "osqp"]))
def test_contact_is_kept_whenever_it_can_be(inst, solver):
    u_nom, a, b, kinds, contact, backup = inst
    qp = SafetyQP(QPConfig(max_constraints=16, solver=solver))
    res = qp.solve(u_nom, a, b, kinds, contact, backup)
    assert res.status != "failed"
    d = np.array([k == "d" for k in kinds])
    norms = np.linalg.norm(a, axis=1)
    scale = 1.0 + float(np.abs(u_nom).max() + np.abs(backup).max() + np.abs(b).max())
    assert np.all((a[d] @ res.u - contact[d]) / norms[d] >= -ATOL * scale)
    if res.status in ("nominal", "optimal"):
        assert np.all((a @ res.u - b) / norms >= -CHECK_TOL * 10)
    # safe means every h_d row holds
    if res.safe:
        assert np.all((a[d] @ res.u - b[d]) / norms[d] >= -CHECK_TOL * 10)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), solver=st.sampled_from(["daqp", "osqp"]))
@example(seed=13242, solver="daqp")  # DAQP found no least violation of the omega level
def test_feasible_d_rows_are_kept_whatever_v_and_omega_ask(seed, solver):
    """d rows all met by one point (kept, whatever the speed and spin rows ask, which give
    way): the result is safe, and the status says ``relaxed`` exactly when some row of v or
    omega is left violated."""
    rng = np.random.default_rng(seed)
    u_f = rng.normal(0.0, 3.0, 4)
    nd, nv = rng.integers(1, 5), rng.integers(1, 5)
    a_d = rng.normal(0.0, 1.0, (nd, 4))
    b_d = a_d @ u_f - rng.uniform(0.0, 1.0, nd)
    a_v = rng.normal(0.0, 1.0, (nv, 4))
    b_v = rng.normal(0.0, 20.0, nv)
    a, b = np.concatenate([a_d, a_v]), np.concatenate([b_d, b_v])
    kinds = ["d"] * nd + list(rng.choice(["v", "omega"], size=nv))
    qp = SafetyQP(QPConfig(max_constraints=16, solver=solver))
    u_nom = rng.normal(0.0, 5.0, 4)
    res = qp.solve(u_nom, a, b, kinds)
    norms = np.linalg.norm(a, axis=1)
    scale = 1.0 + float(np.abs(u_nom).max() + np.abs(b).max())
    assert np.all((a_d @ res.u - b_d) / norms[:nd] >= -ATOL * scale)
    assert res.status in ("nominal", "optimal", "relaxed")
    if res.status == "relaxed":
        assert np.any((a_v @ res.u - b_v) / norms[nd:] < -1e-7)


# -- a keepable level is kept exactly, whatever the pull towards u_nom -------------------------
@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_a_keepable_d_level_does_not_trigger_the_backup(solver):
    """h_d asks u0 >= 1, only h_v contradicts it (u0 <= 0), u_nom is 1 N away: h_d can be kept
    exactly, so the backup (meant for when h_d cannot be kept) must not be the target (it was,
    with u = (0.9999989, backup's rest), while the slack solve decided it)."""
    qp = SafetyQP(QPConfig(max_constraints=16, solver=solver))
    a, b = rows((E0, 1.0), (-E0, 0.0))
    res = qp.solve(np.array([0.0, 2.0, -3.0, 4.0]), a, b, ["d", "v"], None, BACKUP)
    assert res.status == "relaxed"
    np.testing.assert_allclose(res.u, [1.0, 2.0, -3.0, 4.0], atol=ATOL)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_a_kept_d_row_is_reported_safe(solver):
    """u_nom 1 mN from the h_d row's boundary (so the pull costs only ~1e-9 N), the row
    contradicted only by h_v: the row is kept, so the result must say ``safe`` (it said not,
    with the row's residual 1.1e-7, while every kept row was relaxed by SLACK_TOL)."""
    qp = SafetyQP(QPConfig(max_constraints=16, solver=solver))
    a, b = rows((E0, 1.0), (-E0, 0.0))
    res = qp.solve(np.array([0.999, 0.0, 0.0, 0.0]), a, b, ["d", "v"])
    assert res.status == "relaxed"
    assert res.safe
