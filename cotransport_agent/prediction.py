"""Zeroth-order prediction of the rest of the team, section IV-C, eqs. (34)-(41)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cotransport_agent.allocation import moment_row
from cotransport_agent.estimation import FiniteDifferenceEstimator, LoadEstimate
from cotransport_msgs_py.types import LoadState, Wrench


def rotate(theta: float, p: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


@dataclass(frozen=True, slots=True)
class PredictiveDynamics:
    """Robot i's control-affine model z_dot = f_hat + g_hat u at step k, eqs. (31)-(33).

    z = [x, x_dot, y, y_dot, theta, omega] (eq. 4). ``others`` = predicted [sum F^x_j, sum F^y_j,
    sum M_j] over j != i (eq. 38); ``r1, r2`` the agent's attachment points in the world frame.
    """

    z: np.ndarray
    f_hat: np.ndarray
    g_hat: np.ndarray
    others: np.ndarray
    r1: np.ndarray
    r2: np.ndarray
    mass: float
    inertia: float

    @property
    def b_force(self) -> np.ndarray:
        """2x4: net force of u."""
        return np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])

    @property
    def b_moment(self) -> np.ndarray:
        """4: net moment row of u (bottom row of eq. 41)."""
        return moment_row(self.r1, self.r2)


def state_vector(s: LoadState) -> np.ndarray:
    """LoadState -> z of eq. (4)."""
    return np.array([s.x, s.vx, s.y, s.vy, s.theta, s.omega])


def g_matrix(theta: float, a1: np.ndarray, a2: np.ndarray, mass: float, inertia: float):
    """g_hat_i of eq. (41) (scaled by 1/m and 1/I as in (5)), for body-frame points a1, a2."""
    r1, r2 = rotate(theta, a1), rotate(theta, a2)
    g = np.zeros((6, 4))
    g[1, 0:2] = 1.0 / mass
    g[3, 2:4] = 1.0 / mass
    g[5] = moment_row(r1, r2) / inertia
    return g, r1, r2


def f_vector(z: np.ndarray, others: np.ndarray, mass: float, inertia: float) -> np.ndarray:
    """f_hat_i of eq. (40)."""
    return np.array([z[1], others[0] / mass, z[3], others[1] / mass, z[5], others[2] / inertia])


class ZerothOrderPredictor:
    """Robot i's predictive dynamics at each step from its estimator.

    Eq. (34) predicts that the others apply in this period what they applied in the last one;
    the estimator (``cotransport_agent.estimation``) supplies that wrench and the load state:
    by default the paper's finite difference (35)-(38), exact under a zero-order hold with
    noise-free measurements.
    """

    def __init__(self, a1, a2, mass: float, inertia: float, estimator=None) -> None:
        self.a1 = np.asarray(a1, dtype=float)
        self.a2 = np.asarray(a2, dtype=float)
        self.mass = float(mass)
        self.inertia = float(inertia)
        self.estimator = estimator or FiniteDifferenceEstimator(mass, inertia)
        self.reset()

    def reset(self) -> None:
        self.estimator.reset()
        self.estimate: LoadEstimate | None = None

    def update(self, stamp_ns: int, state: LoadState, own_previous: Wrench | None):
        """Advance to step k and return the :class:`PredictiveDynamics` there."""
        self.estimate = est = self.estimator.update(stamp_ns, state, own_previous)
        s = est.state
        g, r1, r2 = g_matrix(s.theta, self.a1, self.a2, self.mass, self.inertia)
        z = state_vector(s)
        f = f_vector(z, est.others, self.mass, self.inertia)
        return PredictiveDynamics(z, f, g, est.others.copy(), r1, r2, self.mass, self.inertia)
