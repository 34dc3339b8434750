"""Force allocation between an agent's two attachment points, eq. (24), and its inverse map."""

from __future__ import annotations

import math

import numba
import numpy as np


def moment_row(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Row b with b @ u = r1 x F1 + r2 x F2 for u = [F1x F2x F1y F2y] (eq. 8, world frame)."""
    return np.array([-r1[1], -r2[1], r1[0], r2[0]])


def wrench_matrix(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """The 3x4 matrix of eq. (24): [Fx, Fy, M] = W u."""
    return np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], moment_row(r1, r2)])


def wrench_of(u: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Net force and moment ``[Fx, Fy, M]`` of input ``u`` (eqs. 6-8)."""
    return np.array(
        [u[0] + u[1], u[2] + u[3], -r1[1] * u[0] - r2[1] * u[1] + r1[0] * u[2] + r2[0] * u[3]]
    )


def wrench_limits(attachments, max_point_force: float | None) -> tuple[float, float] | None:
    """The largest net force and moment (N, N m) an agent can make with each of its two
    attachment forces within ``max_point_force`` (``None``: unbounded)."""
    if max_point_force is None:
        return None
    arms = sum(math.hypot(float(a[0]), float(a[1])) for a in attachments)
    return 2.0 * max_point_force, arms * max_point_force


def within_limits(w, limits: tuple[float, float] | None, rtol: float = 1e-6) -> bool:
    """Whether wrench ``w`` is finite and within ``limits`` (:func:`wrench_limits`), allowing
    ``rtol`` of rounding."""
    if not w.is_finite():
        return False
    if limits is None:
        return True
    f_max, m_max = limits
    return math.hypot(w.fx, w.fy) <= f_max * (1.0 + rtol) and abs(w.mz) <= m_max * (1.0 + rtol)


def allocate(force: np.ndarray, moment: float, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Least-norm u with W u = [Fx, Fy, M], eq. (24): u = W^T (W W^T)^-1 w.

    W W^T is invertible exactly when r1 != r2 (the paper's condition on the two points); it is
    solved in closed form (Gaussian elimination of its 3x3 arrow structure).
    """
    return _allocate(float(force[0]), float(force[1]), float(moment), r1[0], r1[1], r2[0], r2[1])


@numba.njit(cache=True)
def _allocate(fx, fy, m, r1x, r1y, r2x, r2y):
    b0, b1, b2, b3 = -r1y, -r2y, r1x, r2x
    sx, sy = b0 + b1, b2 + b3
    bb = b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3
    # W W^T = [[2, 0, sx], [0, 2, sy], [sx, sy, bb]]; eliminate the first two rows
    schur = bb - 0.5 * (sx * sx + sy * sy)
    lam = (m - 0.5 * (sx * fx + sy * fy)) / schur
    l0 = 0.5 * (fx - sx * lam)
    l1 = 0.5 * (fy - sy * lam)
    out = np.empty(4)
    out[0] = l0 + b0 * lam
    out[1] = l0 + b1 * lam
    out[2] = l1 + b2 * lam
    out[3] = l1 + b3 * lam
    return out
