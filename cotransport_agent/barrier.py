"""Barrier functions of section IV-B with their Lie derivatives along f_hat_i, g_hat_i.

z = [x, x_dot, y, y_dot, theta, omega] (eq. 4), z_dot = f_hat + g_hat u (eqs. 31, 40, 41).
With a = (F_others + B_F u)/m, alpha = (M_others + b_M u)/I the load accelerations:

- h_v = delta_v^2 - |v|^2 (28), relative degree 1: h_dot = -2 v.a.
- h_omega = delta_omega^2 - omega^2 (29), relative degree 1: h_dot = -2 omega alpha.
- h_d = |d|^2 - delta_p^2 (27), d = p_k - o_j, p_k = c + R(theta) s_k the protected point and
  o_j a (momentarily static) obstacle point; relative degree 2:
  h_dot = 2 d.d_dot, d_dot = v + omega J r  (r = R s_k, J = 90 deg rotation),
  h_ddot = 2 |d_dot|^2 + 2 d.(a + alpha J r - omega^2 r).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cotransport_agent.prediction import PredictiveDynamics


@dataclass(frozen=True, slots=True)
class Barrier:
    """One barrier at the current state.

    Relative degree 1: ``lf`` = L_f h, ``lg`` = L_g h (4,).
    Relative degree 2: ``lf`` = L_f h = h_dot, ``lf2`` = L_f^2 h, ``lg`` = L_g L_f h (4,);
    L_g h = 0.
    """

    key: str
    kind: str
    degree: int
    h: float
    lf: float
    lg: np.ndarray
    lf2: float = 0.0

    def top_derivative(self, u: np.ndarray) -> float:
        """h_dot (degree 1) or h_ddot (degree 2) for input u."""
        base = self.lf if self.degree == 1 else self.lf2
        return float(base + self.lg @ u)

    def predicted_next(self, u: np.ndarray, dt: float) -> float:
        """Predictive barrier value one period ahead: eq. (46) or (47) by relative degree."""
        if self.degree == 1:
            return self.h + dt * self.top_derivative(u)
        return self.h + dt * self.lf + 0.5 * dt * dt * self.top_derivative(u)


def velocity_barrier(pd: PredictiveDynamics, delta_v: float) -> Barrier:
    """h_v of eq. (28)."""
    v = pd.z[[1, 3]]
    lf = -2.0 * float(v @ pd.others[:2]) / pd.mass
    lg = -2.0 / pd.mass * np.array([v[0], v[0], v[1], v[1]])
    return Barrier("v", "v", 1, float(delta_v**2 - v @ v), lf, lg)


def omega_barrier(pd: PredictiveDynamics, delta_omega: float) -> Barrier:
    """h_omega of eq. (29)."""
    w = float(pd.z[5])
    lf = -2.0 * w * float(pd.others[2]) / pd.inertia
    lg = -2.0 * w / pd.inertia * pd.b_moment
    return Barrier("omega", "omega", 1, delta_omega**2 - w * w, lf, lg)


def distance_barrier(
    pd: PredictiveDynamics,
    point_body: np.ndarray,
    obstacle: np.ndarray,
    delta_p: float,
    key: str = "d",
) -> Barrier:
    """h_d of eq. (27) for protected point ``point_body`` (load frame) and ``obstacle`` (world)."""
    pts = np.asarray(point_body, dtype=float).reshape(1, 2)
    obs = np.asarray(obstacle, dtype=float).reshape(1, 2)
    return distance_barriers(pd, pts, obs, delta_p, [key])[0]


def distance_barriers(
    pd: PredictiveDynamics,
    points_body: np.ndarray,
    obstacles: np.ndarray,
    delta_p: float,
    keys: list[str],
) -> list[Barrier]:
    """h_d of eq. (27) with its Lie derivatives for many (protected point, obstacle point)
    pairs at once: ``points_body`` (P, 2) in the load frame, ``obstacles`` (P, 2) in the world
    frame (the formulas are in this module's docstring)."""
    if not keys:
        return []
    z = pd.z
    c, s = np.cos(z[4]), np.sin(z[4])
    r = points_body @ np.array([[c, s], [-s, c]])
    jr = np.stack([-r[:, 1], r[:, 0]], axis=1)
    w = z[5]
    d = np.array([z[0], z[2]]) + r - obstacles
    d_dot = np.array([z[1], z[3]]) + w * jr
    a_f = pd.others[:2] / pd.mass
    alpha_f = pd.others[2] / pd.inertia
    h = np.einsum("ij,ij->i", d, d) - delta_p**2
    lf = 2.0 * np.einsum("ij,ij->i", d, d_dot)
    acc = a_f + alpha_f * jr - w * w * r
    lf2 = 2.0 * np.einsum("ij,ij->i", d_dot, d_dot) + 2.0 * np.einsum("ij,ij->i", d, acc)
    lg = 2.0 * (
        d @ pd.b_force / pd.mass + np.einsum("ij,ij->i", d, jr)[:, None] / pd.inertia * pd.b_moment
    )
    return [
        Barrier(k, "d", 2, float(h[i]), float(lf[i]), lg[i], float(lf2[i]))
        for i, k in enumerate(keys)
    ]
