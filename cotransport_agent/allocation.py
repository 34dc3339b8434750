"""Force allocation between an agent's two attachment points, eq. (24), and its inverse map."""

from __future__ import annotations

import numpy as np


def moment_row(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Row b with b @ u = r1 x F1 + r2 x F2 for u = [F1x F2x F1y F2y] (eq. 8, world frame)."""
    return np.array([-r1[1], -r2[1], r1[0], r2[0]])


def wrench_matrix(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """The 3x4 matrix of eq. (24): [Fx, Fy, M] = W u."""
    return np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], moment_row(r1, r2)])


def wrench_of(u: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Net force and moment ``[Fx, Fy, M]`` of input ``u`` (eqs. 6-8)."""
    return wrench_matrix(r1, r2) @ u


def allocate(force: np.ndarray, moment: float, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Least-norm u with W u = [Fx, Fy, M], eq. (24): u = W^T (W W^T)^-1 w.

    W W^T is invertible exactly when r1 != r2 (the paper's condition on the two points).
    """
    w = wrench_matrix(r1, r2)
    rhs = np.array([force[0], force[1], moment])
    return w.T @ np.linalg.solve(w @ w.T, rhs)
