"""Zeroth-order prediction of the rest of the team, section IV-C, eqs. (34)-(41)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cotransport_agent.allocation import moment_row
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
    """Keeps the agent's own previous measurement and infers the others' last wrench.

    sum_{j != i} F_j[k-1] = m a[k-1] - F_i[k-1] and likewise for the moment (eqs. 35-38), with
    the load acceleration over the last period a[k-1] = (v[k] - v[k-1]) / dt (first-order
    Euler estimate from measured velocities); eq. (34) then predicts F_j[k] = F_j[k-1].
    Under a zero-order hold with noise-free measurements this is exact.
    """

    def __init__(self, a1, a2, mass: float, inertia: float) -> None:
        self.a1 = np.asarray(a1, dtype=float)
        self.a2 = np.asarray(a2, dtype=float)
        self.mass = float(mass)
        self.inertia = float(inertia)
        self.reset()

    def reset(self) -> None:
        self._prev_v: np.ndarray | None = None
        self._prev_ns: int | None = None
        self.others = np.zeros(3)

    def update(self, stamp_ns: int, state: LoadState, own_previous: Wrench | None):
        """Advance to step k and return the :class:`PredictiveDynamics` there."""
        z = state_vector(state)
        v = np.array([state.vx, state.vy, state.omega])
        if self._prev_v is not None and self._prev_ns is not None and stamp_ns > self._prev_ns:
            dt = (stamp_ns - self._prev_ns) * 1e-9
            acc = (v - self._prev_v) / dt
            own = own_previous.as_array() if own_previous is not None else np.zeros(3)
            self.others = np.array([self.mass * acc[0], self.mass * acc[1], self.inertia * acc[2]])
            self.others -= own
        self._prev_v, self._prev_ns = v, stamp_ns
        g, r1, r2 = g_matrix(state.theta, self.a1, self.a2, self.mass, self.inertia)
        f = f_vector(z, self.others, self.mass, self.inertia)
        return PredictiveDynamics(z, f, g, self.others.copy(), r1, r2, self.mass, self.inertia)
