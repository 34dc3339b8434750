"""Zeroth-order prediction of the rest of the team, section IV-C, eqs. (34)-(41)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from cotransport_agent.allocation import moment_row
from cotransport_agent.estimation import FiniteDifferenceEstimator, LoadEstimate
from cotransport_msgs_py.types import LoadState, Wrench


def rotate(theta: float, p: np.ndarray) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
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
    moment: np.ndarray | None = None
    """The net moment row of u, if the caller has it (else made from r1, r2)."""

    @property
    def b_force(self) -> np.ndarray:
        """2x4: net force of u."""
        return _B_FORCE

    @property
    def b_moment(self) -> np.ndarray:
        """4: net moment row of u (bottom row of eq. 41)."""
        return self.moment if self.moment is not None else moment_row(self.r1, self.r2)


_B_FORCE = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
_B_FORCE.flags.writeable = False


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
        z, f, g, r1, r2, moment = _model(
            s.x,
            s.y,
            s.theta,
            s.vx,
            s.vy,
            s.omega,
            est.others,
            self.a1,
            self.a2,
            self.mass,
            self.inertia,
        )
        return PredictiveDynamics(
            z, f, g, est.others.copy(), r1, r2, self.mass, self.inertia, moment
        )


@numba.njit(cache=True)
def _model(x, y, theta, vx, vy, omega, others, a1, a2, mass, inertia):
    """z (4), f_hat (40), g_hat (41) and the world-frame attachment points, in one pass (the
    numbers of :func:`state_vector`, :func:`f_vector` and :func:`g_matrix`)."""
    c, s = np.cos(theta), np.sin(theta)
    r1 = np.array([c * a1[0] - s * a1[1], s * a1[0] + c * a1[1]])
    r2 = np.array([c * a2[0] - s * a2[1], s * a2[0] + c * a2[1]])
    moment = np.array([-r1[1], -r2[1], r1[0], r2[0]])
    z = np.array([x, vx, y, vy, theta, omega])
    f = np.array([vx, others[0] / mass, vy, others[1] / mass, omega, others[2] / inertia])
    g = np.zeros((6, 4))
    g[1, 0] = g[1, 1] = 1.0 / mass
    g[3, 2] = g[3, 3] = 1.0 / mass
    for j in range(4):
        g[5, j] = moment[j] / inertia
    return z, f, g, r1, r2, moment
