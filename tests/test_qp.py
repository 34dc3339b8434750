"""The minimally invasive safety QP (43): exactness against an independent solver, the nominal
shortcut, the prioritised relaxation, point-force bounds, persistence and silence."""

from __future__ import annotations

import ctypes
import itertools
import math
import warnings

import numpy as np
import osqp
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_agent.config import QPConfig
from cotransport_agent.qp import CHECK_TOL, SafetyQP

N = 4


def exact_projection(u_nom: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min |u - u_nom|^2 s.t. a u >= b by enumerating active sets (|S| <= 4): for each S the
    equality-constrained problem is solved through its KKT system; a candidate is kept if it is
    feasible and its multipliers are non-negative. The optimum is unique (strictly convex)."""
    tol = 1e-9
    candidates = []
    for size in range(0, min(N, a.shape[0]) + 1):
        for s in itertools.combinations(range(a.shape[0]), size):
            s = list(s)
            if size == 0:
                u, lam = u_nom.copy(), np.zeros(0)
            else:
                a_s = a[s]
                kkt = np.block([[np.eye(N), -a_s.T], [a_s, np.zeros((size, size))]])
                if abs(np.linalg.det(kkt)) < 1e-12:
                    continue  # dependent rows: a smaller S covers that face
                sol = np.linalg.solve(kkt, np.concatenate([u_nom, b[s]]))
                u, lam = sol[:N], sol[N:]
            scale = 1.0 + np.abs(b).max() + np.abs(u).max()
            if np.all(a @ u - b >= -tol * scale) and np.all(lam >= -tol * scale):
                candidates.append(u)
    assert candidates, "the instance was built feasible"
    best = min(candidates, key=lambda u: float(np.sum((u - u_nom) ** 2)))
    for u in candidates:  # every KKT point is the optimum (convex problem)
        np.testing.assert_allclose(u, best, atol=1e-7 * (1 + np.abs(best).max()))
    return best


def random_instance(rng: np.random.Generator, k: int):
    """k random constraints a u >= b, all satisfied by a known point u_f, and a random u_nom."""
    u_f = rng.normal(0.0, 5.0, N)
    a = rng.normal(0.0, 1.0, (k, N)) * rng.uniform(0.1, 10.0, (k, 1))
    b = a @ u_f - rng.uniform(0.0, 3.0, k) * np.linalg.norm(a, axis=1)
    u_nom = rng.normal(0.0, 10.0, N)
    kinds = list(rng.choice(["d", "v", "omega"], size=k))
    return u_nom, a, b, kinds


def unit_rows(a, b):
    n = np.linalg.norm(a, axis=1)
    return a / n[:, None], b / n


SOLVERS = ["daqp", "osqp"]


@pytest.fixture(scope="module", params=SOLVERS)
def qp(request) -> SafetyQP:
    return SafetyQP(QPConfig(max_constraints=16, solver=request.param))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 8))
def test_matches_independent_exact_solver(qp, seed, k):
    """The module-scoped solver is reused across examples: the persistent problem is updated
    with a different number of rows and new data each time."""
    u_nom, a, b, kinds = random_instance(np.random.default_rng(seed), k)
    res = qp.solve(u_nom, a, b, kinds)
    assert res.status in ("nominal", "optimal")
    assert res.safe
    an, bn = unit_rows(a, b)
    assert np.all(an @ res.u - bn >= -1e-6)
    np.testing.assert_allclose(res.u, exact_projection(u_nom, a, b), atol=1e-5)
    if res.status == "nominal":
        np.testing.assert_array_equal(res.u, u_nom)


@pytest.mark.parametrize("solver", SOLVERS)
def test_repeated_solves_with_changing_data_stay_correct(solver):
    qp = SafetyQP(QPConfig(max_constraints=8, solver=solver))
    rng = np.random.default_rng(2024)
    statuses = set()
    for _ in range(120):
        u_nom, a, b, kinds = random_instance(rng, int(rng.integers(1, 9)))
        res = qp.solve(u_nom, a, b, kinds)
        statuses.add(res.status)
        assert res.safe
        np.testing.assert_allclose(res.u, exact_projection(u_nom, a, b), atol=1e-5)
    assert statuses == {"nominal", "optimal"}


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 8))
def test_feasible_nominal_is_returned_unchanged(qp, seed, k):
    rng = np.random.default_rng(seed)
    u_nom = rng.normal(0.0, 10.0, N)
    a = rng.normal(0.0, 1.0, (k, N))
    b = a @ u_nom - rng.uniform(0.0, 2.0, k)
    res = qp.solve(u_nom, a, b, ["v"] * k)
    assert res.status == "nominal"
    assert res.safe
    np.testing.assert_array_equal(res.u, u_nom)


def test_no_constraints_is_nominal(qp):
    u_nom = np.array([1.0, -2.0, 3.0, -4.0])
    res = qp.solve(u_nom, np.zeros((0, N)), np.zeros(0), [])
    assert res.status == "nominal"
    np.testing.assert_array_equal(res.u, u_nom)


def test_hand_worked_projection(qp):
    """One half-space u0 + u1 >= 2 from u_nom = 0: the projection is (1, 1, 0, 0)."""
    res = qp.solve(np.zeros(N), np.array([[1.0, 1.0, 0.0, 0.0]]), np.array([2.0]), ["d"])
    assert res.status == "optimal"
    np.testing.assert_allclose(res.u, [1.0, 1.0, 0.0, 0.0], atol=1e-8)


def test_too_many_constraints_rejected():
    qp = SafetyQP(QPConfig(max_constraints=2))
    with pytest.raises(ValueError, match="max_constraints"):
        qp.solve(np.zeros(N), np.ones((3, N)), np.ones(3), ["v"] * 3)


# -- infeasible: prioritised relaxation ----------------------------------------------------------
@pytest.mark.parametrize("order", [("d", "v"), ("v", "d")])
def test_contradicting_constraints_relax_velocity_before_collision(qp, order):
    """F1x >= 1 (kind d) and F1x <= 0 (kind v) cannot both hold: the priority solve gives up
    the velocity row and keeps the collision row exactly, so the step is ``safe`` (h_d held)."""
    rows = {"d": (np.array([1.0, 0.0, 0.0, 0.0]), 1.0), "v": (np.array([-1.0, 0.0, 0.0, 0.0]), 0.0)}
    a = np.array([rows[k][0] for k in order])
    b = np.array([rows[k][1] for k in order])
    res = qp.solve(np.array([0.5, 0.3, -0.2, 0.1]), a, b, list(order))
    assert res.status == "relaxed"
    assert res.safe
    violation = dict(zip(order, np.maximum(b - a @ res.u, 0.0), strict=True))
    assert violation["d"] <= CHECK_TOL
    assert violation["v"] == pytest.approx(1.0, abs=1e-6)
    assert violation["d"] < 1e-2 * violation["v"]
    # the rows that do not matter are left at their nominal values
    np.testing.assert_allclose(res.u[1:], [0.3, -0.2, 0.1], atol=1e-6)


def test_infeasible_qp_survives_the_coming_osqp_default(monkeypatch):
    """osqp 1.x warns on every solve() without raise_error that its default becomes True; with
    that default an infeasible QP would raise instead of falling back to the relaxed QP."""
    original = osqp.OSQP.solve

    def future_solve(self, raise_error=None):
        return original(self, raise_error=True if raise_error is None else raise_error)

    a = np.array([[1.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0]])
    b = np.array([1.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        qp = SafetyQP(QPConfig(max_constraints=4, solver="osqp"))
        res = qp.solve(np.zeros(N), a, b, ["d", "v"])
        assert res.status == "relaxed"
    monkeypatch.setattr(osqp.OSQP, "solve", future_solve)
    res = SafetyQP(QPConfig(max_constraints=4, solver="osqp")).solve(np.zeros(N), a, b, ["d", "v"])
    assert res.status == "relaxed"


# -- optional point-force bound (beyond the paper) -----------------------------------------------
LIMIT = 10.0


def point_forces(u: np.ndarray) -> tuple[float, float]:
    return float(np.hypot(u[0], u[2])), float(np.hypot(u[1], u[3]))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(0, 6), solver=st.sampled_from(SOLVERS))
def test_point_force_bound_holds(seed, k, solver):
    qp = SafetyQP(QPConfig(max_constraints=8, solver=solver), max_point_force=LIMIT)
    rng = np.random.default_rng(seed)
    u_f = rng.uniform(-3.0, 3.0, N)  # well inside the bound
    a = rng.normal(0.0, 1.0, (k, N))
    b = a @ u_f - rng.uniform(0.0, 1.0, k)
    u_nom = rng.normal(0.0, 20.0, N)
    res = qp.solve(u_nom, a, b, ["d"] * k)
    assert res.safe
    assert res.status in ("nominal", "optimal")
    assert np.all(a @ res.u - b >= -1e-6 * (1 + np.abs(a).sum(axis=1)))
    f1, f2 = point_forces(res.u)
    assert f1 <= LIMIT + 1e-9
    assert f2 <= LIMIT + 1e-9


def test_point_force_bound_demanding_more_force_is_relaxed():
    qp = SafetyQP(QPConfig(max_constraints=4), max_point_force=LIMIT)
    # F_x total >= 3 LIMIT cannot be reached with two points of at most LIMIT each
    a = np.array([[1.0, 1.0, 0.0, 0.0]])
    res = qp.solve(np.zeros(N), a, np.array([3 * LIMIT]), ["d"])
    assert res.status == "relaxed"
    assert not res.safe
    f1, f2 = point_forces(res.u)
    assert f1 <= LIMIT * (1 + 1e-7) and f2 <= LIMIT * (1 + 1e-7)
    # it still pushes as hard as the bound allows in the demanded direction
    assert res.u[0] + res.u[1] > 1.8 * LIMIT


def test_nominal_outside_the_point_force_bound_is_not_nominal():
    qp = SafetyQP(QPConfig(max_constraints=4), max_point_force=LIMIT)
    u_nom = np.array([30.0, 0.0, 0.0, 0.0])
    res = qp.solve(u_nom, np.zeros((0, N)), np.zeros(0), [])
    assert res.status != "nominal"
    f1, f2 = point_forces(res.u)
    assert f1 <= LIMIT + 1e-9 and f2 <= LIMIT + 1e-9
    assert res.u[0] > 0.9 * LIMIT


# -- silence ---------------------------------------------------------------------------------
def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - non-glibc platforms
        pass


@pytest.mark.parametrize("solver", SOLVERS)
def test_no_solver_console_output(capfd, solver):
    rng = np.random.default_rng(7)
    qp = SafetyQP(QPConfig(max_constraints=16, solver=solver))
    bounded = SafetyQP(QPConfig(max_constraints=16, solver=solver), max_point_force=LIMIT)
    capfd.readouterr()
    statuses = set()
    for i in range(200):
        u_nom, a, b, kinds = random_instance(rng, int(rng.integers(1, 9)))
        if i % 20 == 0:  # some infeasible ones, solved by the relaxation
            a = np.vstack([a, -a[:1]])
            b = np.concatenate([b, -b[:1] + 5.0])
            kinds = [*kinds, "v"]
        solver = bounded if i % 2 else qp
        statuses.add(solver.solve(u_nom, a, b, kinds).status)
    _flush_c_stdio()
    out, err = capfd.readouterr()
    assert out == ""
    assert err == ""
    assert {"nominal", "optimal", "relaxed"} <= statuses


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 6), solver=st.sampled_from(SOLVERS))
def test_bounded_qp_is_optimal_against_quadprog(seed, k, solver):
    """With the octagon bound active, the solution equals an independent exact solver's
    (quadprog on the same rows and bounds), not only feasible."""
    quadprog = pytest.importorskip("quadprog")
    qp = SafetyQP(QPConfig(max_constraints=8, solver=solver), max_point_force=LIMIT)
    rng = np.random.default_rng(seed)
    u_f = rng.uniform(-3.0, 3.0, N)
    a = rng.normal(0.0, 1.0, (k, N))
    b = a @ u_f - rng.uniform(0.0, 1.0, k)
    u_nom = rng.normal(0.0, 20.0, N)  # often beyond the bound: the octagon is active
    res = qp.solve(u_nom, a, b, ["d"] * k)
    an, bn = unit_rows(a, b)
    c = np.vstack([an, qp.bound_a, -qp.bound_a]).T
    d = np.concatenate([bn, -qp.bound_c, -qp.bound_c])
    ref = quadprog.solve_qp(np.eye(N), u_nom, c, d)[0]
    np.testing.assert_allclose(res.u, ref, atol=1e-6)


def lexicographic_reference(quadprog, qp, u_nom, a, b, kinds, contact, backup):
    """The infeasible QP's priority solve, written out with quadprog: on unit rows (b, and
    the contact bounds of the d rows, divided by the row's norm), level by level in the order
    contact, d, v, omega, the least sum of squared violations s_i of that level's rows, with
    every level above held to its own least violation and u inside the octagon; then the u
    nearest the target (``backup`` if the contact or d level is left violated and a backup is
    given, u_nom otherwise) meeting every row to its level's least violation. (A level's least
    violation is unique, its u need not be: |u - u_nom|^2 weighs eps = 1e-10 beside it.)
    Returns u, the status it implies and the unit rows' residuals max(b - a u, 0)."""
    eps = 1e-10
    norms = np.linalg.norm(a, axis=1)
    an, bn = unit_rows(a, b)
    level = [("contact", "d", "v", "omega").index(k) for k in kinds]
    rows_a, rows_b = [an], [bn]
    if contact is not None:
        d_rows = [i for i, k in enumerate(kinds) if k == "d"]
        rows_a.append(an[d_rows])
        rows_b.append(contact[d_rows] / norms[d_rows])
        level += [0] * len(d_rows)
    big_a, big_b, level = np.vstack(rows_a), np.concatenate(rows_b), np.array(level)
    octagon = np.vstack([qp.bound_a, -qp.bound_a]), np.concatenate([-qp.bound_c, -qp.bound_c])
    least = np.zeros(big_b.size)
    for lv in range(4):
        mine, above = np.flatnonzero(level == lv), np.flatnonzero(level < lv)
        m = mine.size
        if m == 0:
            continue
        # over x = [u, s]: min eps |u - u_nom|^2 + |s|^2, a u + s >= b (mine), s >= 0,
        # a u >= b - least (above), the octagon
        c = [np.hstack([big_a[mine], np.eye(m)]), np.hstack([np.zeros((m, N)), np.eye(m)])]
        c += [np.hstack([big_a[above], np.zeros((above.size, m))])]
        c += [np.hstack([octagon[0], np.zeros((octagon[0].shape[0], m))])]
        d = [big_b[mine], np.zeros(m), big_b[above] - least[above], octagon[1]]
        h = np.diag(np.concatenate([np.full(N, eps), np.ones(m)]))
        g = np.concatenate([eps * u_nom, np.zeros(m)])
        x = quadprog.solve_qp(h, g, np.vstack(c).T, np.concatenate(d))[0]
        least[mine] = np.maximum(big_b[mine] - big_a[mine] @ x[:N], 0.0)
    keeps_d = bool(np.all(least[level <= 1] <= 1e-6))
    target = u_nom if keeps_d or backup is None else backup
    c = np.vstack([big_a, octagon[0]]).T
    u = quadprog.solve_qp(np.eye(N), target, c, np.concatenate([big_b - least, octagon[1]]))[0]
    status = "relaxed" if keeps_d or backup is None else "backup"
    return u, status, np.maximum(bn - an @ u, 0.0)


E0, E1, E2, E3 = np.eye(N)
BACKUP = np.array([-1.0, -5.0, 6.0, 0.5])
PRIORITY_CASES = {
    # h_d: F1x >= 2 against h_v: F1x <= 0 (v gives way); h_v: F2y <= 0 against h_omega:
    # F2y >= 1 (omega gives way); h_omega: F2x + F1y >= 3 LIMIT, beyond the octagon (its
    # least violation puts both at the octagon's edge)
    "d-kept": (
        [E0, -E0, -E3, E1 + E2, E3],
        [2.0, 0.0, 0.0, 3 * LIMIT, 1.0],
        ["d", "v", "v", "omega", "omega"],
        None,
        None,
    ),
    # two h_d margins that contradict (2 F1x >= 4 and F1x <= 0: on unit rows they would
    # split at F1x = 1), their contact bounds (2 F1x >= 3.6, i.e. F1x >= 1.8, and F1x <= 3)
    # kept first: F1x = 1.8; h_v: F2y >= 1, which the backup (0.5) and u_nom (0.3) break;
    # F2x and F1y are left to the target
    "contact-kept": ([2 * E0, -E0, E3], [4.0, 0.0, 1.0], ["d", "d", "v"], [3.6, -3.0, 0.0], BACKUP),
    "contact-kept-no-backup": (
        [2 * E0, -E0, E3],
        [4.0, 0.0, 1.0],
        ["d", "d", "v"],
        [3.6, -3.0, 0.0],
        None,
    ),
    # contact itself cannot be kept (2 F1x >= 3, i.e. F1x >= 1.5, and F1x <= 0.5): it splits
    # at F1x = 1 on the unit rows (at 1.3 on the raw ones), the d margins then have no room
    # left, and the backup is the target; h_v: F2y <= 0.25, which the backup breaks
    "contact-lost": (
        [2 * E0, -E0, -E3],
        [4.0, 0.0, -0.25],
        ["d", "d", "v"],
        [3.0, -0.5, 0.0],
        BACKUP,
    ),
}
PRIORITY_STATUS = {
    "d-kept": "relaxed",  # h_d kept: the target stays u_nom
    "contact-kept": "backup",  # h_d's margin lost: the backup is the target
    "contact-kept-no-backup": "relaxed",  # ... but there is none
    "contact-lost": "backup",
}


@pytest.mark.parametrize("case", sorted(PRIORITY_CASES))
@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_qp_is_the_lexicographic_optimum_against_quadprog(case, solver):
    """Infeasible rows within the octagon bound: the prioritised fallback's u, status and
    residuals equal quadprog's level-by-level solve of the same lexicographic problem
    (:func:`lexicographic_reference`), to the pull towards u_nom with which qp.py finds each
    level's least violation (LEVEL_REG: about 1e-6 N per N of distance)."""
    quadprog = pytest.importorskip("quadprog")
    rows, b, kinds, contact, backup = PRIORITY_CASES[case]
    a, b = np.array(rows, dtype=float), np.array(b)
    contact = None if contact is None else np.array(contact)
    qp = SafetyQP(QPConfig(max_constraints=8, solver=solver), max_point_force=LIMIT)
    u_nom = np.array([0.5, -1.0, 2.0, 0.3])
    res = qp.solve(u_nom, a, b, kinds, contact, backup)
    ref, status, residual = lexicographic_reference(
        quadprog, qp, u_nom, a, b, kinds, contact, backup
    )
    assert res.status == status == PRIORITY_STATUS[case]
    np.testing.assert_allclose(res.u, ref, atol=1e-5)
    np.testing.assert_allclose(res.slack, residual, atol=1e-5)
    assert np.all(np.abs(qp.bound_a @ res.u) <= qp.bound_c * (1 + 1e-9))
    if case == "d-kept":
        # u = (2, c, c, 0), c = LIMIT cos(pi/8): F1x for h_d, F2y = 0 for h_v, F2x and
        # F1y at the octagon's edge, the h_omega rows' least violation
        c = LIMIT * math.cos(math.pi / 8)
        np.testing.assert_allclose(res.u, [2.0, c, c, 0.0], atol=1e-5)
        omega_gap = (3 * LIMIT - 2 * c) / math.sqrt(2)  # along the unit row
        np.testing.assert_allclose(res.slack, [0.0, 2.0, 0.0, omega_gap, 1.0], atol=1e-5)
        # (whether it is reported ``safe``: see test_priority_qp's xfail on LEVEL_REG)
    else:
        # every case with two contradicting d margins leaves one violated: not safe
        assert not res.safe
        assert max(residual[: kinds.count("d")]) > 0.1
    if case.startswith("contact-kept"):
        # contact holds F1x at 1.8 (the d margins alone would split at 1): margins 0.2, 1.8
        assert res.u[0] == pytest.approx(1.8, abs=1e-5)
        assert np.all(a[:2] @ res.u >= contact[:2] - 1e-5)
        np.testing.assert_allclose(res.slack, [0.2, 1.8, 0.0], atol=1e-5)
    if case == "contact-kept":  # the backup's, but for h_v (F2y >= 1), kept
        np.testing.assert_allclose(res.u[1:], [BACKUP[1], BACKUP[2], 1.0], atol=1e-5)
    if case == "contact-kept-no-backup":  # u_nom's, but for h_v
        np.testing.assert_allclose(res.u[1:], [u_nom[1], u_nom[2], 1.0], atol=1e-5)
    if case == "contact-lost":  # F1x = 1, h_v (F2y <= 0.25) kept, the rest the backup's
        np.testing.assert_allclose(res.u, [1.0, BACKUP[1], BACKUP[2], 0.25], atol=1e-5)
        np.testing.assert_allclose(res.slack, [1.0, 1.0, 0.0], atol=1e-5)


def test_scale_into_octagon_hand_worked():
    """Each attachment force is scaled into its octagon (inscribed in the circle of the
    bound), direction kept; a force inside is left alone; saturation is reported."""
    from cotransport_agent.qp import scale_into_octagon

    inner = LIMIT * math.cos(math.pi / 8)  # the octagon's inner radius (its flat sides)
    u = np.array([3.0 * LIMIT, 0.1, 0.0, 0.2])  # point 1 along +x, far out; point 2 inside
    out, saturated = scale_into_octagon(u, LIMIT)
    assert saturated
    np.testing.assert_allclose(out[[0, 2]], [inner, 0.0], atol=1e-12)
    np.testing.assert_array_equal(out[[1, 3]], u[[1, 3]])
    # along a vertex direction (22.5 deg) the octagon reaches the full bound
    a = math.pi / 8
    v = np.array([2 * LIMIT * math.cos(a), 0.0, 2 * LIMIT * math.sin(a), 0.0])
    out, _ = scale_into_octagon(v, LIMIT)
    assert math.hypot(out[0], out[2]) == pytest.approx(LIMIT, rel=1e-12)
    assert math.atan2(out[2], out[0]) == pytest.approx(a)
    inside, sat = scale_into_octagon(np.array([1.0, -1.0, 2.0, 0.5]), LIMIT)
    assert not sat and inside.tolist() == [1.0, -1.0, 2.0, 0.5]
    assert scale_into_octagon(u, None) == (u, False)


# -- the leader's allocation within its bound, the force before the moment ------------------------
CLOSE_PAIR = (np.array([0.5, -0.065]), np.array([0.5, 0.065]))


def _octagon_worst(u: np.ndarray, limit: float) -> float:
    c = limit * math.cos(math.pi / 8)
    return max(
        abs(math.cos(m * math.pi / 4) * u[p] + math.sin(m * math.pi / 4) * u[2 + p]) / c
        for p in range(2)
        for m in range(4)
    )


def test_force_first_hand_worked():
    """Points 0.13 m apart at 0.5 m in front of the centre, 100 N each; a pull of 200 N
    along -y and 25 N m of heading moment. Least-norm, the couple that cancels the pull's own
    moment (-100 N m) and adds 25 N m is about 960 N per point along x, and point by point
    the pull falls to 24 N. Force first: each point's 100 N of pull is scaled to the octagon's
    flat side along y, 100 cos(pi/8) = 92.39 N (pull 184.8 N, its own moment -92.39 N m); the
    rows at 45 and 135 degrees then leave each point |x| <= 92.39 (sqrt 2 - 1) = 38.27 N for
    the couple, 2 * 38.27 * 0.065 = 4.975 N m towards the asked moment."""
    from cotransport_agent.allocation import allocate, wrench_of
    from cotransport_agent.qp import allocate_force_first, scale_into_octagon

    r1, r2 = CLOSE_PAIR
    force, moment = np.array([0.0, -200.0]), 25.0
    u, saturated = allocate_force_first(force, moment, r1, r2, 100.0)
    assert saturated
    inner = 100.0 * math.cos(math.pi / 8)
    couple = 2.0 * inner * (math.sqrt(2.0) - 1.0) * 0.065
    np.testing.assert_allclose(wrench_of(u, r1, r2), [0.0, -2 * inner, -inner + couple], atol=1e-9)
    per_point, _ = scale_into_octagon(allocate(force, moment, r1, r2), 100.0)
    assert math.hypot(*wrench_of(per_point, r1, r2)[:2]) < 30.0
    # a pull within the bound: the whole force, and a share lambda in (0, 1) of the rest of the
    # moment, a row at its bound
    u, saturated = allocate_force_first(force / 4, moment, r1, r2, 100.0)
    fx, fy, mz = wrench_of(u, r1, r2)
    np.testing.assert_allclose([fx, fy], [0.0, -50.0], atol=1e-9)
    assert saturated and -25.0 < mz < moment
    assert _octagon_worst(u, 100.0) == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-400, 400),
    st.floats(-400, 400),
    st.floats(-60, 60),
    st.floats(-0.8, 0.8),
    st.floats(-0.8, 0.8),
    st.floats(-0.8, 0.8),
    st.floats(-0.8, 0.8),
)
def test_force_first_properties(fx, fy, m, x1, y1, x2, y2):
    """Within the octagons always; the net force is the asked one's direction, at the most an
    even split can have; the net moment the pull's own plus a share lambda in [0, 1] of the
    rest of the asked one; and
    where the least-norm u fits, exactly what scale_into_octagon returns."""
    from cotransport_agent.allocation import allocate, wrench_of
    from cotransport_agent.qp import allocate_force_first, scale_into_octagon

    r1, r2 = np.array([x1, y1]), np.array([x2, y2])
    if math.hypot(x1 - x2, y1 - y2) < 0.05:
        return
    force = np.array([fx, fy])
    u, saturated = allocate_force_first(force, m, r1, r2, 100.0)
    assert _octagon_worst(u, 100.0) <= 1.0 + 1e-9
    full = allocate(force, m, r1, r2)
    if _octagon_worst(full, 100.0) <= 1.0:
        ref, ref_sat = scale_into_octagon(full, 100.0)
        assert u.tolist() == ref.tolist() and saturated == ref_sat
        return
    assert saturated
    gx, gy, gm = wrench_of(u, r1, r2)
    even = np.array([fx, fx, fy, fy]) / 2
    scale = min(1.0, 1.0 / _octagon_worst(even, 100.0)) if np.any(even) else 1.0
    np.testing.assert_allclose([gx, gy], force * scale, atol=1e-7 * (1 + abs(fx) + abs(fy)))
    mid = (r1 + r2) / 2
    own = mid[0] * gy - mid[1] * gx
    if abs(m - own) > 1e-6:
        share = (gm - own) / (m - own)
        assert -1e-9 <= share <= 1.0 + 1e-9
