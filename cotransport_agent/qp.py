"""The minimally invasive safety QP (43).

    minimize ||u - u_nom||^2  subject to  A u >= b  (one row per active barrier)
                                          [optional] |F_i,c| <= F_max   (beyond the paper)

``qp.solver: daqp`` (the default) solves it exactly with DAQP's dual active-set method on the
dense rows. ``qp.solver: osqp`` keeps a persistent OSQP problem: it is set up once with a
fixed, padded sparsity pattern (unused rows are zero with bounds (-inf, inf)); each step only
updates q, l and the values of A, and OSQP warm starts from the previous solution. Rows are
normalised to unit length, so every tolerance and slack is in newtons. Every solution is
checked against the constraints before it is used. If the exact QP is infeasible or not
solved, the rows are kept by a documented priority instead of an arbitrary slack weighting
(:data:`PRIORITY`: no contact, then h_d, then the speed limit, then the spin limit), each
level's least violation found with the levels above held (a lexicographic QP, solved level by
level by DAQP), and the result says so (``relaxed``); where h_d itself cannot be kept the
input is chosen nearest a braking ``backup`` (``backup``). If DAQP fails as well the agent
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

from cotransport_agent.allocation import allocate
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
    """``nominal`` (u_nom feasible), ``optimal``, ``relaxed`` (infeasible: the rows kept by
    priority, contact, d, v, omega, some of the lower ones given up), ``backup`` (even h_d given
    up: the braking target) or ``failed``."""
    safe: bool
    """All barrier constraints hold at ``u`` (always true for nominal/optimal)."""
    slack: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Each row's residual ``b - a u`` where positive (how far it is given up), when relaxed."""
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


def allocate_force_first(
    force: np.ndarray, moment: float, r1: np.ndarray, r2: np.ndarray, limit: float | None
) -> tuple[np.ndarray, bool]:
    """The leader's (24) within its octagons, the force before the moment (beyond the paper,
    ``leader.saturation: force_first``). Where the least-norm u of (F, M) fits, it is used as
    it is (what :func:`scale_into_octagon` returns then, to the bit). Otherwise the force is
    split evenly between the two points, F/2 each (the most of F's direction that two
    octagons can give, with the moment M_F = r_mid x F that a pull at r_mid makes), scaled
    into the octagons whole; the capacity that remains goes to the least-norm couple towards
    the asked moment, the largest share lambda in [0, 1] of M - M_F it holds. Scaled point by
    point instead, a leader whose points are close together spends its bound on the couple
    that cancels its own pull's moment: a 0.13 m pair pulling 200 N sideways at 0.5 m from
    the centre keeps 24 N of it."""
    u = allocate(force, moment, r1, r2)
    scaled, saturated = scale_into_octagon(u, limit)
    if limit is None or np.array_equal(scaled, u):
        return scaled, saturated
    half = 0.5 * np.asarray(force, dtype=float)
    # the two points' forces are equal, so scaling each into its octagon scales the split whole
    u_f, _ = scale_into_octagon(np.array([half[0], half[0], half[1], half[1]]), limit)
    rows, bound = octagon_rows(limit)
    pulled = u_f[[0, 2]] + u_f[[1, 3]]
    mid = 0.5 * (np.asarray(r1) + np.asarray(r2))
    own = float(mid[0] * pulled[1] - mid[1] * pulled[0])
    u_m = allocate(np.zeros(2), moment - own, r1, r2)
    # the largest share of the couple that keeps -c <= C (u_f + share u_m) <= c
    base, rate = rows @ u_f, rows @ u_m
    limits = np.where(rate > 0.0, bound - base, -bound - base)
    moving = rate != 0.0
    with np.errstate(over="ignore"):  # a subnormal rate: that row's share is inf, as it is
        share = min(1.0, float(np.min(limits[moving] / rate[moving], initial=np.inf)))
    return u_f + max(0.0, share) * u_m, True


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

    def solve(
        self,
        u_nom: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        kinds: Sequence[str],
        contact: np.ndarray | None = None,
        backup: np.ndarray | None = None,
    ) -> QPResult:
        """Minimise |u - u_nom|^2 s.t. ``a @ u >= b`` (rows of kinds ``d``/``v``/``omega``).
        If that is infeasible, the rows are kept by priority (:meth:`_solve_prioritized`):
        ``contact`` (the bounds of the ``d`` rows with delta_p = 0, one per row, ignored for
        other kinds) first, and ``backup`` is the target when even h_d cannot be kept."""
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
        if contact is not None:
            contact = contact * scale
        return self._solve_prioritized(u_nom, a, b, tuple(kinds), contact, backup, t0, iters)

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

    def _solve_prioritized(self, u_nom, a, b, kinds, contact, backup, t0, iters) -> QPResult:
        """When the exact QP is infeasible: the rows kept lexicographically, in the order of
        :data:`PRIORITY` (no contact, then h_d's margin delta_p, then the speed limit, then the
        spin limit), within the actuator bound. Level by level, with the levels above held
        at theirs: if the level's rows can be met exactly they are (a feasibility solve),
        else their least squared violation (in newtons along the unit rows) is found by DAQP
        on [u, slacks]; then the input nearest the target meets every row to its level's
        least violation (kept rows exactly). The target is u_nom, or ``backup`` (braking the
        load to rest) when h_d itself cannot be kept: the load is then brought to rest by
        the best input that keeps contact, rather than steered on."""
        n = self.n
        levels = _levels(kinds, contact is not None)
        rows_a, rows_b, level_of = [a], [b], list(levels)
        if contact is not None:
            d_rows = np.flatnonzero(np.asarray([k == "d" for k in kinds]))
            rows_a.append(a[d_rows])
            rows_b.append(contact[d_rows])
            level_of += [0] * d_rows.size
        aa, bb = np.vstack(rows_a), np.concatenate(rows_b)
        level_of = np.asarray(level_of)
        achieved = np.zeros(bb.size)
        total = iters
        for level in range(len(PRIORITY)):
            mine = np.flatnonzero(level_of == level)
            if mine.size == 0:
                continue
            fixed = np.flatnonzero(level_of < level)
            both = np.concatenate([fixed, mine])
            # a level that can be met exactly is met exactly: the least-violation problem's
            # pull towards u_nom (LEVEL_REG) would leave it ~1e-6 N per N violated
            keep, _, it = self._nearest(u_nom, aa[both], bb[both] - achieved[both])
            total += it
            if keep:
                continue
            ok, slack, it = self._least_violation(u_nom, aa, bb, mine, fixed, achieved)
            total += it
            if not ok and PRIORITY[level] in GIVE_UP:
                # the solver found no least violation of a rate level (it cannot be met
                # exactly either): the level is given up whole, the levels above kept
                achieved[mine] = _DAQP_INF
                continue
            if not ok:
                return QPResult(np.zeros(n), "failed", False, np.maximum(b, 0.0),
                                time.perf_counter() - t0, total)  # fmt: skip
            achieved[mine] = slack + SLACK_TOL  # the levels below then keep it feasibly
        keeps_d = not np.any(achieved[level_of <= 1] > 0.0)
        target = u_nom if keeps_d or backup is None else backup
        ok, u, it = self._nearest(target, aa, bb - achieved)
        total += it
        dt = time.perf_counter() - t0
        if not (ok and np.all(np.isfinite(u))):
            return QPResult(np.zeros(n), "failed", False, np.maximum(b, 0.0), dt, total)
        residual = np.maximum(b - a @ u, 0.0)
        safe = bool(np.all(residual[np.asarray([k == "d" for k in kinds])] <= CHECK_TOL))
        if not np.any(achieved > 0.0):
            status = "optimal"  # every row kept: the exact QP's solution (its solver had failed)
        else:
            status = "relaxed" if keeps_d or backup is None else "backup"
        return QPResult(u, status, safe, residual, dt, total)

    def _least_violation(self, u_nom, a, b, mine, fixed, achieved):
        """min |s|^2 + EPS |u - u_nom|^2 over [u, s], s >= 0, a[mine] u + s >= b[mine],
        a[fixed] u >= b[fixed] - achieved[fixed], within the octagon: the least violation of
        one priority level's rows."""
        n, m = self.n, mine.size
        h = np.diag(np.concatenate([np.full(n, LEVEL_REG), np.ones(m)]))
        f = np.concatenate([-LEVEL_REG * u_nom, np.zeros(m)])
        rows = [np.hstack([a[mine], np.eye(m)])]
        low = [b[mine]]
        up = [np.full(m, _DAQP_INF)]
        if fixed.size:
            rows.append(np.hstack([a[fixed], np.zeros((fixed.size, m))]))
            low.append(b[fixed] - achieved[fixed])
            up.append(np.full(fixed.size, _DAQP_INF))
        if self.nb:
            rows.append(np.hstack([self.bound_a, np.zeros((self.nb, m))]))
            low.append(-self.bound_c)
            up.append(self.bound_c)
        amat = np.vstack(rows)
        # simple bounds first: u free, s >= 0
        lower = np.concatenate([np.full(n, -_DAQP_INF), np.zeros(m), *low])
        upper = np.concatenate([np.full(n + m, _DAQP_INF), *up])
        sense = np.zeros(n + m + amat.shape[0], dtype=np.int32)
        x, _, flag, info = daqp.solve(h, f, amat, upper, lower, sense)
        x = np.asarray(x, dtype=float)
        return flag == 1, np.maximum(x[n:], 0.0), int(info["iterations"])

    def _nearest(self, target, a, low):
        """min |u - target|^2 s.t. a u >= low, within the octagon (DAQP)."""
        amat = np.concatenate([a, self.bound_a]) if self.nb else a
        lower = np.concatenate([low, -self.bound_c])
        upper = np.concatenate([np.full(a.shape[0], _DAQP_INF), self.bound_c])
        sense = np.zeros(amat.shape[0], dtype=np.int32)
        x, _, flag, info = daqp.solve(self._eye, -target, amat, upper, lower, sense)
        return flag == 1, np.asarray(x, dtype=float), int(info["iterations"])


PRIORITY = ("contact", "d", "v", "omega")
"""What an infeasible QP keeps first: no contact (each h_d row with delta_p = 0), then h_d
(27), then the speed limit h_v (28), then the spin limit h_omega (29)."""
GIVE_UP = ("v", "omega")
"""Levels given up whole where the solver finds no least violation for them (DAQP can fail
on a nearly degenerate slack problem; the contact and h_d levels then fail the step)."""
LEVEL_REG = 1e-6
"""Weight of |u - u_nom|^2 beside the slacks while a level's least violation is found (it
makes the problem strictly convex; the slacks are in newtons)."""
SLACK_TOL = 1e-7
"""Room (N, along a unit row) added to a level's least violation when it cannot be kept, so
that the levels below, and the final solve, hold it feasibly despite rounding. A level that
can be kept exactly is held exactly (its rows at their bound, not relaxed)."""


@functools.lru_cache(maxsize=256)
def _levels(kinds: tuple[str, ...], with_contact: bool) -> tuple[int, ...]:
    """Each row's priority level (an index into :data:`PRIORITY`)."""
    return tuple(PRIORITY.index(k) for k in kinds)
