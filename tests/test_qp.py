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
from cotransport_agent.qp import SafetyQP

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
    """F1x >= 1 (kind d) and F1x <= 0 (kind v) cannot both hold: the slack QP gives up the
    velocity row, keeping the collision row nearly satisfied."""
    rows = {"d": (np.array([1.0, 0.0, 0.0, 0.0]), 1.0), "v": (np.array([-1.0, 0.0, 0.0, 0.0]), 0.0)}
    a = np.array([rows[k][0] for k in order])
    b = np.array([rows[k][1] for k in order])
    res = qp.solve(np.array([0.5, 0.3, -0.2, 0.1]), a, b, list(order))
    assert res.status == "relaxed"
    assert not res.safe
    violation = dict(zip(order, np.maximum(b - a @ res.u, 0.0), strict=True))
    assert violation["d"] < 1e-2
    assert violation["v"] > 0.9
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


def test_relaxed_qp_is_optimal_against_quadprog_on_the_slack_problem():
    """Infeasible rows: the slack-relaxed fallback minimises |u - u_nom|^2 + sum w s^2 exactly
    (quadprog on the same slack problem)."""
    quadprog = pytest.importorskip("quadprog")
    cfg = QPConfig(max_constraints=4)
    qp = SafetyQP(cfg, max_point_force=LIMIT)
    a = np.array([[1.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 1.0, 0.0]])
    b = np.array([2.0, 0.0, 3.0 * LIMIT])  # x0 >= 2 and x0 <= 0 contradict; the last overshoots
    kinds = ["d", "v", "omega"]
    u_nom = np.array([0.5, -1.0, 2.0, 0.3])
    res = qp.solve(u_nom, a, b, kinds)
    assert res.status == "relaxed"
    an, bn = unit_rows(a, b)
    w = np.array([cfg.slack_weights[kk] for kk in kinds])
    n, m = N, len(kinds)
    h = np.diag(np.concatenate([np.ones(n), w]))
    g = np.concatenate([u_nom, np.zeros(m)])
    rows = [np.hstack([an, np.eye(m)]), np.hstack([np.zeros((m, n)), np.eye(m)])]
    bound = np.hstack([qp.bound_a, np.zeros((qp.nb, m))])
    c = np.vstack([*rows, bound, -bound]).T
    d = np.concatenate([bn, np.zeros(m), -qp.bound_c, -qp.bound_c])
    ref = quadprog.solve_qp(h, g, c, d)[0]
    np.testing.assert_allclose(res.u, ref[:n], atol=1e-6)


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
