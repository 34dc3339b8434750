"""Barrier margins from the estimator's uncertainty (beyond the paper).

A constraint row of (43) reads r(x_hat) = L_f^r h + L_g L_f^{r-1} h u + K eta >= 0 (K eta =
alpha h for h_v, h_omega; K_ijk eta_ijk of (44) for h_d), evaluated at the *estimated* state
and team wrench. With an estimation error e of covariance P, r(x) ~ r(x_hat) + S e, so asking
r(x_hat) >= kappa sqrt(S P S^T) keeps the true row satisfied with about kappa standard
deviations to spare: a measurement-robust CBF (Cosner et al. 2021) with a margin that follows the
estimator instead of a fixed worst case. S is the row's sensitivity to [q, q_dot, w] on each
axis (x, y, theta), in closed form below (tests check it against finite differences).

For h_d the obstacle point is measured relative to the load (it is placed with the same
estimated pose), so h_d does not depend on the pose estimate: only the velocity, the heading
of the measured offset and the team wrench enter. So does the tangent of the obstacle face a
point slides on (measured in the same scan); the obstacle's velocity is held (its own
estimate, not the load's), and the sliding terms of barrier.py are differentiated as well.
"""

from __future__ import annotations

import numba
import numpy as np

from cotransport_agent.prediction import PredictiveDynamics


def _own(pd: PredictiveDynamics, u: np.ndarray) -> tuple[np.ndarray, float]:
    return pd.b_force @ u, float(pd.b_moment @ u)


def velocity_sensitivity(pd: PredictiveDynamics, u: np.ndarray, alpha: float) -> np.ndarray:
    """S (3 axes, [q, q_dot, w]) of r = h_v_dot + alpha h_v, eq. (28)."""
    f_u, _ = _own(pd, u)
    v = pd.z[[1, 3]]
    a = (pd.others[:2] + f_u) / pd.mass
    s = np.zeros((3, 3))
    s[:2, 1] = -2.0 * a - 2.0 * alpha * v
    s[:2, 2] = -2.0 * v / pd.mass
    return s


def omega_sensitivity(pd: PredictiveDynamics, u: np.ndarray, alpha: float) -> np.ndarray:
    """S of r = h_omega_dot + alpha h_omega, eq. (29)."""
    _, m_u = _own(pd, u)
    w = float(pd.z[5])
    acc = (pd.others[2] + m_u) / pd.inertia
    s = np.zeros((3, 3))
    s[2, 1] = -2.0 * acc - 2.0 * alpha * w
    s[2, 2] = -2.0 * w / pd.inertia
    return s


def distance_sensitivity(
    pd: PredictiveDynamics,
    points_body: np.ndarray,
    obstacles: np.ndarray,
    u: np.ndarray,
    k0: np.ndarray,
    k1: np.ndarray,
    velocity: np.ndarray | None = None,
    obstacle_tangent: np.ndarray | None = None,
    body_tangent: np.ndarray | None = None,
) -> np.ndarray:
    """S (P, 3, 3) of r = h_ddot + k1 h_dot + k0 h for each (load point, obstacle point),
    eq. (27) with the ECBF gains (44); see barrier.py for h, h_dot, h_ddot, the obstacle's
    ``velocity`` (used as it is: the barrier's receding part is already removed) and the
    sliding terms of the ``obstacle_tangent`` (world) and ``body_tangent`` (load frame)."""
    z = pd.z
    n = len(points_body)
    zeros = np.zeros((n, 2))
    vo = zeros if velocity is None else np.asarray(velocity, dtype=float).reshape(n, 2)
    to = zeros if obstacle_tangent is None else np.asarray(obstacle_tangent, float).reshape(n, 2)
    tb = zeros if body_tangent is None else np.asarray(body_tangent, float).reshape(n, 2)
    c, sn = np.cos(z[4]), np.sin(z[4])
    rot = np.array([[c, sn], [-sn, c]])
    r = points_body @ rot
    jr = np.stack([-r[:, 1], r[:, 0]], axis=1)
    w = z[5]
    v = np.array([z[1], z[3]])
    d = np.array([z[0], z[2]]) + r - obstacles
    jd = np.stack([-d[:, 1], d[:, 0]], axis=1)
    d_dot = v + w * jr - vo
    f_u, m_u = _own(pd, u)
    a = (pd.others[:2] + f_u) / pd.mass
    alpha = (pd.others[2] + m_u) / pd.inertia
    acc = a + alpha * jr - w * w * r
    dr = np.einsum("ij,ij->i", d, r)
    d_jr = np.einsum("ij,ij->i", d, jr)
    big_t = tb @ rot
    jt = np.stack([-big_t[:, 1], big_t[:, 0]], axis=1)
    jto = np.stack([-to[:, 1], to[:, 0]], axis=1)
    g_o = np.einsum("ij,ij->i", d_dot, to)
    g_b = np.einsum("ij,ij->i", d_dot, big_t) + w * np.einsum("ij,ij->i", d, jt)
    s = np.zeros((n, 3, 3))
    s[:, :2, 1] = (
        4.0 * d_dot + 2.0 * k1[:, None] * d - 4.0 * g_o[:, None] * to - 4.0 * g_b[:, None] * big_t
    )
    s[:, :2, 2] = 2.0 * d / pd.mass
    dgo_th = -w * np.einsum("ij,ij->i", r, to) + np.einsum("ij,ij->i", d_dot, jto)
    dgb_th = -w * np.einsum("ij,ij->i", r, big_t) + np.einsum("ij,ij->i", d_dot, jt)
    s[:, 2, 0] = (
        -4.0 * w * np.einsum("ij,ij->i", d_dot, r)
        + 2.0 * np.einsum("ij,ij->i", jd, acc)
        - 2.0 * alpha * dr
        - 2.0 * w * w * d_jr
        + 2.0 * k1 * np.einsum("ij,ij->i", jd, v - vo)
        - 4.0 * g_o * dgo_th
        - 4.0 * g_b * dgb_th
    )
    s[:, 2, 1] = (
        4.0 * np.einsum("ij,ij->i", d_dot, jr)
        - 4.0 * w * dr
        + 2.0 * k1 * d_jr
        - 4.0 * g_o * np.einsum("ij,ij->i", jr, to)
        - 4.0 * g_b * (np.einsum("ij,ij->i", jr, big_t) + np.einsum("ij,ij->i", d, jt))
    )
    s[:, 2, 2] = 2.0 * d_jr / pd.inertia
    return s


def margins(sensitivity: np.ndarray, cov: np.ndarray, kappa: float) -> np.ndarray:
    """kappa sqrt(sum_axes S_a P_a S_a^T) per row; ``sensitivity`` (R, 3, 3), ``cov`` (3, 3, 3)."""
    var = np.einsum("rai,aij,raj->r", sensitivity, cov, sensitivity)
    return kappa * np.sqrt(np.maximum(var, 0.0))


def row_margins(
    pd: PredictiveDynamics,
    u: np.ndarray,
    alpha_v: float,
    alpha_omega: float,
    points_body: np.ndarray,
    obstacles: np.ndarray,
    k: np.ndarray,
    cov: np.ndarray,
    kappa: float,
    velocity: np.ndarray | None = None,
    obstacle_tangent: np.ndarray | None = None,
    body_tangent: np.ndarray | None = None,
) -> np.ndarray:
    """The margins of every row of a step, h_v, h_omega, then the h_d pairs with their ECBF
    gains ``k`` (P, 2) (and the obstacles' velocities and sliding tangents, as
    :func:`distance_sensitivity`): the same numbers as :func:`margins` of the sensitivities
    above, in one compiled pass (the controller's hot path)."""
    n = np.asarray(points_body).reshape(-1, 2).shape[0]
    return _row_margins(
        pd.z,
        pd.others,
        np.asarray(u, dtype=float),
        pd.b_moment,
        pd.mass,
        pd.inertia,
        alpha_v,
        alpha_omega,
        np.ascontiguousarray(points_body, dtype=float).reshape(-1, 2),
        np.ascontiguousarray(obstacles, dtype=float).reshape(-1, 2),
        np.ascontiguousarray(k, dtype=float).reshape(-1, 2),
        np.ascontiguousarray(cov, dtype=float),
        kappa,
        _rows(velocity, n),
        _rows(obstacle_tangent, n),
        _rows(body_tangent, n),
    )


def _rows(a: np.ndarray | None, n: int) -> np.ndarray:
    if a is None:
        return np.zeros((n, 2))
    return np.ascontiguousarray(a, dtype=float).reshape(n, 2)


@numba.njit(cache=True)
def _quad(s: np.ndarray, cov: np.ndarray) -> float:
    """sum_a S_a P_a S_a^T for one row's S (3, 3)."""
    var = 0.0
    for ax in range(3):
        for i in range(3):
            if s[ax, i] == 0.0:
                continue
            for j in range(3):
                var += s[ax, i] * cov[ax, i, j] * s[ax, j]
    return var


@numba.njit(cache=True)
def _row_margins(
    z,
    others,
    u,
    moment,
    mass,
    inertia,
    alpha_v,
    alpha_omega,
    points,
    obstacles,
    k,
    cov,
    kappa,
    vo,
    to,
    tb,
):
    f_u = (u[0] + u[1], u[2] + u[3])
    m_u = moment[0] * u[0] + moment[1] * u[1] + moment[2] * u[2] + moment[3] * u[3]
    n = points.shape[0]
    out = np.empty(2 + n)
    s = np.zeros((3, 3))
    vx, vy, w = z[1], z[3], z[5]
    ax_, ay_ = (others[0] + f_u[0]) / mass, (others[1] + f_u[1]) / mass
    alpha = (others[2] + m_u) / inertia
    # h_v
    s[0, 1] = -2.0 * ax_ - 2.0 * alpha_v * vx
    s[1, 1] = -2.0 * ay_ - 2.0 * alpha_v * vy
    s[0, 2] = -2.0 * vx / mass
    s[1, 2] = -2.0 * vy / mass
    out[0] = kappa * np.sqrt(max(_quad(s, cov), 0.0))
    s[:, :] = 0.0
    # h_omega
    s[2, 1] = -2.0 * alpha - 2.0 * alpha_omega * w
    s[2, 2] = -2.0 * w / inertia
    out[1] = kappa * np.sqrt(max(_quad(s, cov), 0.0))
    c, sn = np.cos(z[4]), np.sin(z[4])
    for p in range(n):
        px, py = points[p, 0], points[p, 1]
        rx, ry = px * c - py * sn, px * sn + py * c
        jrx, jry = -ry, rx
        dx, dy = z[0] + rx - obstacles[p, 0], z[2] + ry - obstacles[p, 1]
        jdx, jdy = -dy, dx
        vox, voy = vo[p, 0], vo[p, 1]
        ddx, ddy = vx + w * jrx - vox, vy + w * jry - voy
        accx = ax_ + alpha * jrx - w * w * rx
        accy = ay_ + alpha * jry - w * w * ry
        k0, k1 = k[p, 0], k[p, 1]
        dr = dx * rx + dy * ry
        d_jr = dx * jrx + dy * jry
        tox, toy = to[p, 0], to[p, 1]
        tx, ty = c * tb[p, 0] - sn * tb[p, 1], sn * tb[p, 0] + c * tb[p, 1]
        jtx, jty = -ty, tx
        g_o = ddx * tox + ddy * toy
        g_b = ddx * tx + ddy * ty + w * (dx * jtx + dy * jty)
        dgo = -w * (rx * tox + ry * toy) + (ddx * -toy + ddy * tox)
        dgb = -w * (rx * tx + ry * ty) + (ddx * jtx + ddy * jty)
        s[:, :] = 0.0
        s[0, 1] = 4.0 * ddx + 2.0 * k1 * dx - 4.0 * g_o * tox - 4.0 * g_b * tx
        s[1, 1] = 4.0 * ddy + 2.0 * k1 * dy - 4.0 * g_o * toy - 4.0 * g_b * ty
        s[0, 2] = 2.0 * dx / mass
        s[1, 2] = 2.0 * dy / mass
        s[2, 0] = (
            -4.0 * w * (ddx * rx + ddy * ry)
            + 2.0 * (jdx * accx + jdy * accy)
            - 2.0 * alpha * dr
            - 2.0 * w * w * d_jr
            + 2.0 * k1 * (jdx * (vx - vox) + jdy * (vy - voy))
            - 4.0 * g_o * dgo
            - 4.0 * g_b * dgb
        )
        s[2, 1] = (
            4.0 * (ddx * jrx + ddy * jry)
            - 4.0 * w * dr
            + 2.0 * k1 * d_jr
            - 4.0 * g_o * (jrx * tox + jry * toy)
            - 4.0 * g_b * (jrx * tx + jry * ty + dx * jtx + dy * jty)
        )
        s[2, 2] = 2.0 * d_jr / inertia
        out[2 + p] = kappa * np.sqrt(max(_quad(s, cov), 0.0))
        _ = k0
    return out
