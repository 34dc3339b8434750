"""The minimally invasive safety QP (43).

    minimize ||u - u_nom||^2  subject to  A u >= b  (one row per active barrier)
                                          [optional] |F_i,c| <= F_max   (beyond the paper)

``qp.solver: daqp`` (the default) solves it exactly with DAQP's dual active-set method on the
dense rows. ``qp.solver: osqp`` keeps a persistent OSQP problem: it is set up once with a
fixed, padded sparsity pattern (unused rows are zero with bounds (-inf, inf)); each step only
updates q, l and the values of A, and OSQP warm starts from the previous solution. Rows are
normalised to unit length, so every tolerance and slack is in newtons. Every solution is
checked against the constraints before it is used. If the exact QP is infeasible or not
solved, the slack-relaxed QP
    minimize ||u - u_nom||^2 + sum_r w_kind(r) s_r^2  s.t.  A u + s >= b, s >= 0, bounds
is solved instead, exactly, by a dense active-set method (collision rows have the largest
weight, so they are given up last) and the result says so. If that fails as well the agent
applies no force (``failed``).

A nominal input that already satisfies every constraint is the optimum; it is returned without
calling the solver (which also avoids OSQP 1.x's unconditional "Polishing not needed" print).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import daqp
import numba
import numpy as np
import osqp
import scipy.sparse as sp

from cotransport_agent.config import QPConfig

N_U = 4
_INF = np.inf
_DAQP_INF = 1e30
"""DAQP's "no upper bound" (it takes finite bounds only)."""
CHECK_TOL = 1e-7
"""Constraint violation accepted from the solver (N along a unit-normalised row)."""


@dataclass(frozen=True, slots=True)
class QPResult:
    u: np.ndarray
    status: str
    """``nominal`` (u_nom feasible), ``optimal``, ``relaxed`` (slack QP) or ``failed``."""
    safe: bool
    """All barrier constraints hold at ``u`` (always true for nominal/optimal)."""
    slack: np.ndarray = field(default_factory=lambda: np.zeros(0))
    solve_time_s: float = 0.0
    iterations: int = 0


@functools.lru_cache(maxsize=64)
def octagon_rows(limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows C, c with -c <= C u <= c keeping each attachment force inside the regular octagon
    inscribed in the circle of radius ``limit`` (so |F_i,c| <= limit)."""
    rows = []
    for point in (0, 1):
        for m in range(4):
            a = m * math.pi / 4
            r = np.zeros(N_U)
            r[point], r[2 + point] = math.cos(a), math.sin(a)
            rows.append(r)
    c = np.full(len(rows), limit * math.cos(math.pi / 8))
    c_mat = np.array(rows)
    c_mat.flags.writeable = c.flags.writeable = False  # cached: shared by every caller
    return c_mat, c


def scale_into_octagon(u: np.ndarray, limit: float | None) -> tuple[np.ndarray, bool]:
    """Scale each attachment force of ``u = [F1x F2x F1y F2y]`` into the octagon of
    :func:`octagon_rows` (direction kept); also say whether any point is at the bound."""
    if limit is None:
        return u, False
    out, saturated = _scale_into_octagon(
        np.ascontiguousarray(u, dtype=float), limit * math.cos(math.pi / 8), SATURATION_TOL
    )
    return out, bool(saturated)


@numba.njit(cache=True)
def _scale_into_octagon(u, c, tol):
    out = u.copy()
    saturated = False
    for p in range(2):
        worst = 0.0
        for m in range(4):
            a = m * np.pi / 4
            worst = max(worst, abs(np.cos(a) * u[p] + np.sin(a) * u[2 + p]) / c)
        if worst > 1.0:
            out[p] /= worst
            out[2 + p] /= worst
        saturated = saturated or worst >= 1.0 - tol
    return out, saturated


SATURATION_TOL = 1e-6
"""An attachment force within this fraction of its bound counts as saturated."""


@numba.njit(cache=True)
def _feasible(a, b, u, bound_a, bound_c, tol):
    for i in range(a.shape[0]):
        if a[i] @ u - b[i] < -tol:
            return False
    for i in range(bound_a.shape[0]):
        if abs(bound_a[i] @ u) > bound_c[i] * (1 + tol):
            return False
    return True


def _dense_csc(rows: int, cols: int) -> sp.csc_matrix:
    """A CSC matrix whose every entry is stored (zeros included): a pattern that never changes."""
    indptr = np.arange(0, rows * cols + 1, rows)
    indices = np.tile(np.arange(rows), cols)
    return sp.csc_matrix((np.ones(rows * cols), indices, indptr), shape=(rows, cols))


class SafetyQP:
    """Persistent OSQP solver for (43) with at most ``config.max_constraints`` barrier rows.

    ``max_point_force`` is one agent's octagon bound (``None``: unbounded), or a sequence of
    them, one per agent, for a joint QP over several agents' inputs stacked as
    u = [u_1, ..., u_N] (each of eq. 39; the harness's centralized oracle uses this)."""

    def __init__(
        self,
        config: QPConfig,
        max_point_force: float | Sequence[float | None] | None = None,
    ) -> None:
        self.config = config
        limits = (
            list(max_point_force)
            if isinstance(max_point_force, list | tuple)
            else [max_point_force]
        )
        self.n = N_U * len(limits)
        self.m = config.max_constraints
        rows, bounds = [], []
        for i, limit in enumerate(limits):
            if limit is None:
                continue
            c_mat, c = octagon_rows(limit)
            block = np.zeros((c_mat.shape[0], self.n))
            block[:, N_U * i : N_U * (i + 1)] = c_mat
            rows.append(block)
            bounds.append(c)
        self.bound_a = np.vstack(rows) if rows else np.zeros((0, self.n))
        self.bound_c = np.concatenate(bounds) if bounds else np.zeros(0)
        self.nb = self.bound_a.shape[0]
        self.use_daqp = config.solver == "daqp"
        self._eye = np.eye(self.n)
        self._sense = np.zeros(self.m + self.nb, dtype=np.int32)
        if not self.use_daqp:
            self._setup_osqp(config)

    def _setup_osqp(self, config: QPConfig) -> None:
        """The persistent OSQP problem: rows = barriers (m) + bounds (nb), padded."""
        self._a = np.zeros((self.m + self.nb, self.n))
        self._a[self.m :] = self.bound_a
        self._l = np.full(self.m + self.nb, -_INF)
        self._u = np.full(self.m + self.nb, _INF)
        self._l[self.m :], self._u[self.m :] = -self.bound_c, self.bound_c
        pattern = _dense_csc(self.m + self.nb, self.n)
        pattern.data = self._a.T.ravel().copy()
        self.exact = osqp.OSQP()
        self.exact.setup(
            sp.identity(self.n, format="csc"),
            np.zeros(self.n),
            pattern,
            self._l,
            self._u,
            verbose=False,
            eps_abs=config.eps_abs,
            eps_rel=config.eps_rel,
            max_iter=config.max_iter,
            polishing=config.polish,
            warm_starting=True,
        )

    def feasible(self, a: np.ndarray, b: np.ndarray, u: np.ndarray, tol: float) -> bool:
        """``a u >= b - tol`` and every octagon bound within a relative ``tol``."""
        return bool(_feasible(a, b, u, self.bound_a, self.bound_c, tol))

    def solve(self, u_nom: np.ndarray, a: np.ndarray, b: np.ndarray, kinds: list[str]) -> QPResult:
        """Minimise |u - u_nom|^2 s.t. ``a @ u >= b`` (rows of kinds ``d``/``v``/``omega``)."""
        k = a.shape[0]
        if k > self.m:
            raise ValueError(f"{k} constraints exceed qp.max_constraints = {self.m}")
        if self.feasible(a, b, u_nom, 0.0):
            return QPResult(u_nom.copy(), "nominal", True)
        # unit-norm rows: every slack and tolerance is then in newtons along the row's normal
        norms = np.linalg.norm(a, axis=1)
        scale = np.where(norms > 1e-12, 1.0 / np.maximum(norms, 1e-300), 1.0)
        a, b = a * scale[:, None], b * scale
        t0 = time.perf_counter()
        if self.use_daqp:
            ok, u, iters = self._solve_daqp(u_nom, a, b)
        else:
            ok, u, iters = self._solve_osqp(u_nom, a, b)
        if ok:
            if np.all(np.isfinite(u)) and self.feasible(a, b, u, CHECK_TOL):
                return QPResult(u, "optimal", True, np.zeros(k), time.perf_counter() - t0, iters)
        return self._solve_relaxed(u_nom, a, b, kinds, t0, iters)

    def _solve_daqp(self, u_nom, a, b) -> tuple[bool, np.ndarray, int]:
        k = a.shape[0]
        amat = np.concatenate([a, self.bound_a]) if self.nb else a
        upper = np.concatenate([np.full(k, _DAQP_INF), self.bound_c])
        lower = np.concatenate([b, -self.bound_c])
        x, _, flag, info = daqp.solve(
            self._eye, -u_nom, amat, upper, lower, self._sense[: k + self.nb]
        )
        return flag == 1, np.asarray(x, dtype=float), int(info["iterations"])

    def _solve_osqp(self, u_nom, a, b) -> tuple[bool, np.ndarray, int]:
        k = a.shape[0]
        self._a[:k] = a
        self._a[k : self.m] = 0.0
        self._l[:k] = b
        self._l[k : self.m] = -_INF
        self.exact.update(q=-u_nom, l=self._l, u=self._u, Ax=self._a.T.ravel())
        res = self.exact.solve(raise_error=False)
        ok = res.info.status_val == 1 and res.x is not None
        return ok, (np.asarray(res.x, dtype=float) if ok else np.zeros(self.n)), res.info.iter

    def _solve_relaxed(self, u_nom, a, b, kinds, t0, iters) -> QPResult:
        """Slack-relaxed QP, solved exactly by a dense primal active-set method (a small,
        badly scaled problem that ADMM converges on slowly): x = [u, s],
        min 1/2 |u - u_nom|^2 + 1/2 sum w_r s_r^2, A u + s >= b, s >= 0, bounds."""
        k, n = a.shape[0], self.n
        w = np.array([self.config.slack_weights[kind] for kind in kinds])
        hdiag = np.concatenate([np.ones(n), w])
        g = np.concatenate([-u_nom, np.zeros(k)])
        rows = [np.hstack([a, np.eye(k)]), np.hstack([np.zeros((k, n)), np.eye(k)])]
        rhs = [b, np.zeros(k)]
        if self.nb:
            bound = np.hstack([self.bound_a, np.zeros((self.nb, k))])
            rows += [bound, -bound]
            rhs += [-self.bound_c, -self.bound_c]
        x0 = np.concatenate([np.zeros(n), np.maximum(b, 0.0)])
        x, ok, it = active_set_qp(hdiag, g, np.vstack(rows), np.concatenate(rhs), x0)
        dt = time.perf_counter() - t0
        u = x[:n]
        no_rows = np.zeros((0, n))
        if ok and np.all(np.isfinite(u)) and self.feasible(no_rows, np.zeros(0), u, CHECK_TOL):
            residual = np.maximum(b - a @ u, 0.0)
            safe = bool(np.all(residual <= CHECK_TOL))
            return QPResult(u, "relaxed", safe, residual, dt, iters + it)
        return QPResult(np.zeros(n), "failed", False, np.maximum(b, 0.0), dt, iters + it)


def active_set_qp(
    hdiag: np.ndarray,
    g: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    x: np.ndarray,
    max_iter: int = 500,
    tol: float = 1e-10,
) -> tuple[np.ndarray, bool, int]:
    """Primal active-set method (Nocedal & Wright, Alg. 16.3) for
    min 1/2 x^T diag(hdiag) x + g^T x  s.t.  c x >= d, from a feasible ``x``.

    Returns (x, converged, iterations)."""
    x = x.astype(float).copy()
    n = x.size
    work: list[int] = []
    for it in range(1, max_iter + 1):
        grad = hdiag * x + g
        cw = c[work]
        m = len(work)
        kkt = np.zeros((n + m, n + m))
        kkt[np.arange(n), np.arange(n)] = hdiag
        kkt[:n, n:] = -cw.T
        kkt[n:, :n] = cw
        rhs = np.concatenate([-grad, np.zeros(m)])
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
        p, lam = sol[:n], sol[n:]
        if np.max(np.abs(p)) <= tol * max(1.0, np.max(np.abs(x))):
            if m == 0 or np.min(lam) >= -tol:
                return x, True, it
            work.pop(int(np.argmin(lam)))
            continue
        cp = c @ p
        slack = c @ x - d
        alpha, block = 1.0, -1
        inactive = np.ones(c.shape[0], dtype=bool)
        inactive[work] = False
        cand = np.flatnonzero(inactive & (cp < -1e-14))
        if cand.size:
            steps = np.maximum(slack[cand], 0.0) / -cp[cand]
            j = int(np.argmin(steps))
            if steps[j] < alpha:
                alpha, block = float(steps[j]), int(cand[j])
        x += alpha * p
        if block >= 0:
            work.append(block)
    return x, False, max_iter
