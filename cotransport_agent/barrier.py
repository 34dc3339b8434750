"""Barrier functions of section IV-B with their Lie derivatives along f_hat_i, g_hat_i.

z = [x, x_dot, y, y_dot, theta, omega] (eq. 4), z_dot = f_hat + g_hat u (eqs. 31, 40, 41).
With a = (F_others + B_F u)/m, alpha = (M_others + b_M u)/I the load accelerations:

- h_v = delta_v^2 - |v|^2 (28), relative degree 1: h_dot = -2 v.a.
- h_omega = delta_omega^2 - omega^2 (29), relative degree 1: h_dot = -2 omega alpha.
- h_d = |d|^2 - delta_p^2 (27), d = p_k - o_j, p_k = c + R(theta) s_k the load's point and
  o_j the obstacle's point; relative degree 2. With the obstacle moving at v_o (a track's
  estimated velocity; 0 is the paper's static point) h_d is time-varying:
  h_dot = 2 d.d_dot, d_dot = v + omega J r - v_o  (r = R s_k, J = 90 deg rotation),
  h_ddot = 2 |d_dot|^2 + 2 d.(a + alpha J r - omega^2 r)  (the obstacle's acceleration is 0).

  Where the pair is the nearest one between the load's outline and the obstacle's surface,
  the nearest points slide as the bodies move, and h_d is the *distance* between the two
  (a minimum over the sliding point; beyond the paper). Its first derivative is the fixed
  pair's (the envelope theorem), but its second loses the sliding term: for an obstacle point
  on a face with unit tangent t_o, h_ddot -= 2 (d_dot . t_o)^2; for a load point on an edge
  with unit tangent T = R t_b (body t_b), h_ddot -= 2 (d_dot . T + omega d . J T)^2. Without
  it a load gliding along a wall at h = 0 believes the wall curves away at 2 v_t^2 and rides
  at h = -2 v_t^2 / k0 inside the margin. The input enters only through a and alpha, so
  L_g L_f h is the fixed pair's.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numba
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
    velocity: np.ndarray | None = None,
    obstacle_tangent: np.ndarray | None = None,
    body_tangent: np.ndarray | None = None,
) -> list[Barrier]:
    """h_d of eq. (27) with its Lie derivatives for many (load point, obstacle point) pairs at
    once: ``points_body`` (P, 2) in the load frame, ``obstacles`` (P, 2) in the world frame;
    optionally each obstacle's ``velocity`` (P, 2, world), and the unit tangents of the
    obstacle face (``obstacle_tangent``, world) and load edge (``body_tangent``, load frame)
    the points slide on (zero rows: fixed points). The formulas are in the module
    docstring."""
    if not keys:
        return []
    n = len(keys)
    zeros = np.zeros((n, 2))
    vo = zeros if velocity is None else np.asarray(velocity, dtype=float).reshape(n, 2)
    to = zeros if obstacle_tangent is None else np.asarray(obstacle_tangent, float).reshape(n, 2)
    tb = zeros if body_tangent is None else np.asarray(body_tangent, float).reshape(n, 2)
    z = pd.z
    c, s = np.cos(z[4]), np.sin(z[4])
    rot = np.array([[c, s], [-s, c]])
    r = points_body @ rot
    jr = np.stack([-r[:, 1], r[:, 0]], axis=1)
    w = z[5]
    d = np.array([z[0], z[2]]) + r - obstacles
    vo = np.array([_approaching(d[i, 0], d[i, 1], vo[i, 0], vo[i, 1]) for i in range(n)])
    d_dot = np.array([z[1], z[3]]) + w * jr - vo
    a_f = pd.others[:2] / pd.mass
    alpha_f = pd.others[2] / pd.inertia
    h = np.einsum("ij,ij->i", d, d) - delta_p**2
    lf = 2.0 * np.einsum("ij,ij->i", d, d_dot)
    acc = a_f + alpha_f * jr - w * w * r
    lf2 = 2.0 * np.einsum("ij,ij->i", d_dot, d_dot) + 2.0 * np.einsum("ij,ij->i", d, acc)
    big_t = tb @ rot
    jt = np.stack([-big_t[:, 1], big_t[:, 0]], axis=1)
    lf2 -= 2.0 * np.einsum("ij,ij->i", d_dot, to) ** 2
    lf2 -= 2.0 * (np.einsum("ij,ij->i", d_dot, big_t) + w * np.einsum("ij,ij->i", d, jt)) ** 2
    lg = 2.0 * (
        d @ pd.b_force / pd.mass + np.einsum("ij,ij->i", d, jr)[:, None] / pd.inertia * pd.b_moment
    )
    return [
        Barrier(k, "d", 2, float(h[i]), float(lf[i]), lg[i], float(lf2[i]))
        for i, k in enumerate(keys)
    ]


@dataclass(frozen=True, slots=True)
class BarrierSet:
    """The barriers of one step as arrays (row i is barrier ``keys[i]``), so that the QP rows,
    the margins and trust are computed for all of them at once. Iterating it gives
    :class:`Barrier` views of the rows."""

    keys: tuple[str, ...]
    kinds: tuple[str, ...]
    degree: np.ndarray
    h: np.ndarray
    lf: np.ndarray
    lg: np.ndarray
    lf2: np.ndarray

    @classmethod
    def from_barriers(cls, barriers: Sequence[Barrier]) -> BarrierSet:
        return cls(
            tuple(b.key for b in barriers),
            tuple(b.kind for b in barriers),
            _read_only(np.array([b.degree for b in barriers], dtype=int)),
            np.array([b.h for b in barriers], dtype=float),
            np.array([b.lf for b in barriers], dtype=float),
            np.array([b.lg for b in barriers], dtype=float).reshape(
                len(barriers), len(barriers[0].lg) if barriers else 4
            ),
            np.array([b.lf2 for b in barriers], dtype=float),
        )

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> Barrier:
        return Barrier(
            self.keys[i],
            self.kinds[i],
            int(self.degree[i]),
            float(self.h[i]),
            float(self.lf[i]),
            self.lg[i],
            float(self.lf2[i]),
        )

    def __iter__(self) -> Iterator[Barrier]:
        return (self[i] for i in range(len(self)))

    def subset(self, rows: np.ndarray) -> BarrierSet:
        """The barriers of ``rows``, in that order."""
        return BarrierSet(
            tuple(self.keys[i] for i in rows),
            tuple(self.kinds[i] for i in rows),
            _read_only(self.degree[rows]),
            self.h[rows],
            self.lf[rows],
            self.lg[rows],
            self.lf2[rows],
        )

    def top_derivative(self, u: np.ndarray) -> np.ndarray:
        """h_dot (degree 1) or h_ddot (degree 2) of every row for input u."""
        return np.where(self.degree == 1, self.lf, self.lf2) + self.lg @ u

    def predicted_next(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Eq. (46) or (47) for every row, by its relative degree."""
        return _predicted_next(
            self.degree, self.h, self.lf, self.lf2, self.lg, np.asarray(u, dtype=float), dt
        )


@numba.njit(cache=True)
def _predicted_next(degree, h, lf, lf2, lg, u, dt):
    out = np.empty(h.size)
    for i in range(h.size):
        lgu = 0.0
        for j in range(u.size):
            lgu += lg[i, j] * u[j]
        if degree[i] == 1:
            out[i] = h[i] + dt * (lf[i] + lgu)
        else:
            out[i] = h[i] + dt * lf[i] + 0.5 * dt * dt * (lf2[i] + lgu)
    return out


def as_barrier_set(barriers: BarrierSet | Sequence[Barrier]) -> BarrierSet:
    return barriers if isinstance(barriers, BarrierSet) else BarrierSet.from_barriers(barriers)


def step_barriers(
    pd: PredictiveDynamics,
    delta_v: float,
    delta_omega: float,
    points_body: np.ndarray,
    obstacles: np.ndarray,
    delta_p: float,
    keys: Sequence[str],
    velocity: np.ndarray | None = None,
    obstacle_tangent: np.ndarray | None = None,
    body_tangent: np.ndarray | None = None,
) -> BarrierSet:
    """h_v (28), h_omega (29), then h_d (27) for each (load point, obstacle point) pair, as
    one :class:`BarrierSet`: the numbers of the per-barrier functions above (the same
    optional obstacle velocities and sliding tangents as :func:`distance_barriers`), in one
    compiled pass (the controller's hot path). Given the same ``keys`` tuple, consecutive sets
    share one ``keys`` object, which lets trust and the ECBF cache recognise an unchanged
    layout."""
    n = len(keys)
    h, lf, lg, lf2 = _step_arrays(
        pd.z,
        pd.others,
        pd.b_moment,
        pd.mass,
        pd.inertia,
        delta_v,
        delta_omega,
        np.ascontiguousarray(points_body, dtype=float).reshape(n, 2),
        np.ascontiguousarray(obstacles, dtype=float).reshape(n, 2),
        delta_p,
        _rows_or_zeros(velocity, n),
        _rows_or_zeros(obstacle_tangent, n),
        _rows_or_zeros(body_tangent, n),
    )
    full = _all_keys(keys) if isinstance(keys, tuple) else ("v", "omega", *keys)
    return BarrierSet(full, _kinds(n), _degrees(n), h, lf, lg, lf2)


@functools.lru_cache(maxsize=64)
def _all_keys(keys: tuple[str, ...]) -> tuple[str, ...]:
    return ("v", "omega", *keys)


@functools.lru_cache(maxsize=256)
def _kinds(n: int) -> tuple[str, ...]:
    return ("v", "omega", *(("d",) * n))


def _read_only(a: np.ndarray) -> np.ndarray:
    """``a``, marked read-only as :func:`_degrees`' cached rows are: numba compiles a kernel
    once per signature, and read-only is part of an array's type."""
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=256)
def _degrees(n: int) -> np.ndarray:
    degree = np.full(2 + n, 2)
    degree[:2] = 1
    degree.flags.writeable = False  # cached: shared by every set of this size
    return degree


@numba.njit(cache=True)
def _approaching(dx, dy, vx, vy):
    """The obstacle velocity a row uses: ``(vx, vy)`` without the part that recedes from the
    load's point (along -d, d = load point - obstacle point): an obstacle is never credited
    for moving away (an estimate can be wrong, and a wrong one must not make the load bolder
    than a static obstacle would). Continuous in d and v."""
    n = np.sqrt(dx * dx + dy * dy)
    if n < 1e-12:
        return vx, vy
    ux, uy = dx / n, dy / n
    along = vx * ux + vy * uy
    if along < 0.0:
        return vx - along * ux, vy - along * uy
    return vx, vy


def approaching_velocities(
    z: np.ndarray, points_body: np.ndarray, obstacles: np.ndarray, velocity: np.ndarray
) -> np.ndarray:
    """Each row's obstacle velocity as the barrier uses it (:func:`_approaching`), for load
    state ``z``: what the margins (cotransport_agent.robust) differentiate."""
    n = np.asarray(points_body).reshape(-1, 2).shape[0]
    return _approaching_rows(
        np.ascontiguousarray(z, dtype=float),
        np.ascontiguousarray(points_body, dtype=float).reshape(n, 2),
        np.ascontiguousarray(obstacles, dtype=float).reshape(n, 2),
        _rows_or_zeros(velocity, n),
    )


@numba.njit(cache=True)
def _approaching_rows(z, points, obstacles, vo):
    c, s = np.cos(z[4]), np.sin(z[4])
    out = np.empty_like(vo)
    for p in range(points.shape[0]):
        rx = points[p, 0] * c - points[p, 1] * s
        ry = points[p, 0] * s + points[p, 1] * c
        dx, dy = z[0] + rx - obstacles[p, 0], z[2] + ry - obstacles[p, 1]
        out[p, 0], out[p, 1] = _approaching(dx, dy, vo[p, 0], vo[p, 1])
    return out


def _rows_or_zeros(a: np.ndarray | None, n: int) -> np.ndarray:
    if a is None:
        return np.zeros((n, 2))
    return np.ascontiguousarray(a, dtype=float).reshape(n, 2)


@numba.njit(cache=True)
def _step_arrays(
    z, others, bm, mass, inertia, delta_v, delta_omega, points, obstacles, delta_p, vo, to, tb
):
    n = 2 + points.shape[0]
    h, lf, lf2 = np.empty(n), np.empty(n), np.zeros(n)
    lg = np.empty((n, 4))
    vx, vy, w = z[1], z[3], z[5]
    h[0] = delta_v**2 - (vx * vx + vy * vy)
    lf[0] = -2.0 * (vx * others[0] + vy * others[1]) / mass
    lg[0, 0] = lg[0, 1] = -2.0 / mass * vx
    lg[0, 2] = lg[0, 3] = -2.0 / mass * vy
    h[1] = delta_omega**2 - w * w
    lf[1] = -2.0 * w * others[2] / inertia
    for j in range(4):
        lg[1, j] = -2.0 * w / inertia * bm[j]
    c, s = np.cos(z[4]), np.sin(z[4])
    afx, afy, alpha_f = others[0] / mass, others[1] / mass, others[2] / inertia
    for p in range(points.shape[0]):
        i = 2 + p
        px, py = points[p, 0], points[p, 1]
        rx, ry = px * c - py * s, px * s + py * c
        jrx, jry = -ry, rx
        dx, dy = z[0] + rx - obstacles[p, 0], z[2] + ry - obstacles[p, 1]
        vox, voy = _approaching(dx, dy, vo[p, 0], vo[p, 1])
        ddx, ddy = vx + w * jrx - vox, vy + w * jry - voy
        accx = afx + alpha_f * jrx - w * w * rx
        accy = afy + alpha_f * jry - w * w * ry
        h[i] = dx * dx + dy * dy - delta_p**2
        lf[i] = 2.0 * (dx * ddx + dy * ddy)
        lf2[i] = 2.0 * (ddx * ddx + ddy * ddy) + 2.0 * (dx * accx + dy * accy)
        slide_o = ddx * to[p, 0] + ddy * to[p, 1]
        tx, ty = c * tb[p, 0] - s * tb[p, 1], s * tb[p, 0] + c * tb[p, 1]
        slide_b = ddx * tx + ddy * ty + w * (dx * -ty + dy * tx)
        lf2[i] -= 2.0 * (slide_o * slide_o + slide_b * slide_b)
        d_jr = (dx * jrx + dy * jry) / inertia
        lg[i, 0] = 2.0 * (dx / mass + d_jr * bm[0])
        lg[i, 1] = 2.0 * (dx / mass + d_jr * bm[1])
        lg[i, 2] = 2.0 * (dy / mass + d_jr * bm[2])
        lg[i, 3] = 2.0 * (dy / mass + d_jr * bm[3])
    return h, lf, lg, lf2
