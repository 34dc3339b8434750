"""Estimation of the load state and of the rest of the team's wrench from one agent's own data.

The paper's prediction (34)-(41) needs the load's acceleration, which it suggests taking as a
first-order Euler difference of measured velocity (``finite_difference``, kept for the Fig. 4
reproductions). Under odometry noise that difference is the dominant error: with sigma_v =
0.02 m/s at 100 Hz it is sigma_a = sqrt(2) sigma_v / dt = 2.8 m/s^2, about 57 N of phantom team
force on 20 kg at every step. And N followers that each cancel the others' last reaction form
a loop of gain -(N-1)/psi through that difference (docs/method.md), which is unstable at psi = 1.

``kalman`` (the default) is a disturbance observer: per axis (x, y, theta) a Kalman filter
on [q, q_dot, w] with w the others' generalised force (sum F_j^x, sum F_j^y, sum M_j of eq. 38)
as a random walk, driven by the agent's own applied wrench and corrected by its own odometry
(pose and velocity). The zero-order-hold model is discretised exactly, so on noise-free data
with a constant team wrench the estimate converges to the exact (38). The random-walk
intensity sets the observer's bandwidth; with ``stabilize_team`` it is lowered at construction
until the worst-case team loop (every other follower reacting to the same barrier, trust at
psi_min) decays at least at ``loop_decay_per_s`` (:func:`team_loop_radius`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np
import scipy.linalg

from cotransport_agent.config import EstimatorConfig
from cotransport_msgs_py.types import LoadState, Wrench

_H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
STEADY_RTOL = 1e-10
"""Once a covariance update changes no entry by more than this fraction, the gain is frozen at
its steady state (the recursion's fixed point, up to rounding) for as long as dt stays."""


@dataclass(frozen=True, slots=True)
class LoadEstimate:
    """What an agent believes at step k.

    ``state``: the load state; ``others``: [sum F^x_j, sum F^y_j, sum M_j] over j != i, the
    zeroth-order prediction for this period (eq. 34); ``cov``: (3, 3, 3) covariance per axis
    (x, y, theta) of [q, q_dot, w] (zeros when the estimator keeps none).
    """

    state: LoadState
    others: np.ndarray
    cov: np.ndarray
    has_covariance: bool = True
    """Whether ``cov`` is the estimator's (False: zeros, the estimator keeps none)."""


class FiniteDifferenceEstimator:
    """The paper's reading: the measured state as is, and sum_{j != i} F_j[k-1] =
    m a[k-1] - F_i[k-1] (eqs. 35-38) with a[k-1] = (v[k] - v[k-1]) / dt. Exact under a
    zero-order hold with noise-free measurements. At the first step the others are taken to
    apply nothing."""

    def __init__(self, mass: float, inertia: float) -> None:
        self.scale = np.array([mass, mass, inertia])
        self.reset()

    def reset(self) -> None:
        self._prev_v: np.ndarray | None = None
        self._prev_ns: int | None = None
        self.others = np.zeros(3)

    def update(self, stamp_ns: int, state: LoadState, own_previous: Wrench | None) -> LoadEstimate:
        v = np.array([state.vx, state.vy, state.omega])
        if self._prev_v is not None and self._prev_ns is not None and stamp_ns > self._prev_ns:
            acc = (v - self._prev_v) / ((stamp_ns - self._prev_ns) * 1e-9)
            own = own_previous.as_array() if own_previous is not None else np.zeros(3)
            self.others = self.scale * acc - own
        self._prev_v, self._prev_ns = v, stamp_ns
        return LoadEstimate(state, self.others.copy(), np.zeros((3, 3, 3)), False)


def transition(dt: float, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold model per axis: x+ = A x + B u for x = [q, q_dot, w], u the
    agent's own generalised force; ``scale`` = (m, m, I). Returns A (3, 3, 3) and B (3, 3)."""
    a = np.zeros((3, 3, 3))
    a[:, 0, 0] = a[:, 1, 1] = a[:, 2, 2] = 1.0
    a[:, 0, 1] = dt
    a[:, 0, 2] = 0.5 * dt * dt / scale
    a[:, 1, 2] = dt / scale
    b = a[:, :, 2].copy()
    b[:, 2] = 0.0
    return a, b


def process_noise(dt: float, scale: np.ndarray, config: EstimatorConfig, rw_scale: float = 1.0):
    """Q (3, 3, 3): the random walk of w (intensity in acceleration units times scale^2) and
    a small random walk of q_dot (unmodelled effects: contact, friction)."""
    acc = np.array([config.others_accel_rw, config.others_accel_rw, config.others_alpha_rw])
    vel = np.array([config.velocity_rw, config.velocity_rw, config.omega_rw])
    q = np.zeros((3, 3, 3))
    q[:, 1, 1] = vel * dt
    q[:, 2, 2] = rw_scale * acc * scale * scale * dt
    return q


def measurement_noise(config: EstimatorConfig) -> np.ndarray:
    """R (3, 2, 2): the assumed odometry noise of [q, q_dot] per axis."""
    r = np.zeros((3, 2, 2))
    r[:, 0, 0] = np.array([config.position_std, config.position_std, config.yaw_std]) ** 2
    r[:, 1, 1] = np.array([config.velocity_std, config.velocity_std, config.omega_std]) ** 2
    return r


def ramp_lag(config: EstimatorConfig, scale: np.ndarray, dt: float, rw_scale: float) -> np.ndarray:
    """Per axis, the steady error of the observer's w (steady-state gain K) while the true w
    ramps at unit rate, in seconds: the fixed point of e+ = (I - K H)(A e + [0, 0, dt])."""
    a, _ = transition(dt, scale)
    q = process_noise(dt, scale, config, rw_scale)
    r = measurement_noise(config)
    out = np.zeros(3)
    for ax in range(3):
        k = steady_gain(a[ax], q[ax], r[ax])
        ikh = np.eye(3) - k @ _H
        e = np.linalg.solve(np.eye(3) - ikh @ a[ax], ikh @ np.array([0.0, 0.0, dt]))
        out[ax] = abs(float(e[2]))
    return out


def steady_gain(a: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Steady-state Kalman gain (2-D measurement of [q, q_dot]) for one axis, from the
    discrete algebraic Riccati equation of the prior covariance."""
    p = scipy.linalg.solve_discrete_are(a.T, _H.T, q, r)
    return p @ _H.T @ np.linalg.inv(_H @ p @ _H.T + r)


def team_loop_radius(a: np.ndarray, k: np.ndarray, gain: float) -> float:
    """Spectral radius of the worst-case prediction loop for one axis.

    Every follower runs this observer and cancels the others' estimated force, u = -w_hat/psi
    (an active barrier along this axis); the others' true force is then ``gain`` = (n_react -
    1)/psi times each one's own. In the coordinates e = [q - q_hat, q_dot - q_hat_dot] and
    w_hat (no plant integrators), with c = -(1 + gain):
    prediction error p = A2 e + b2 c w_hat, then e+ = (I - K_qv) p, w_hat+ = w_hat + K_w p.
    """
    a2, b2 = a[:2, :2], a[:2, 2]
    c = -(1.0 + gain)
    m = np.zeros((3, 3))
    kqv, kw = k[:2], k[2]
    m[:2, :2] = (np.eye(2) - kqv) @ a2
    m[:2, 2] = (np.eye(2) - kqv) @ b2 * c
    m[2, :2] = kw @ a2
    m[2, 2] = 1.0 + kw @ b2 * c
    return float(np.max(np.abs(np.linalg.eigvals(m))))


class KalmanEstimator:
    """Disturbance observer over [q, q_dot, w] per axis (module docstring)."""

    def __init__(
        self,
        config: EstimatorConfig,
        mass: float,
        inertia: float,
        control_hz: float,
        reacting_others: int = 0,
        psi_min: float = 1.0,
    ) -> None:
        self.config = config
        self.scale = np.array([mass, mass, inertia], dtype=float)
        self.r = measurement_noise(config)
        self.rw_scale = 1.0
        if config.stabilize_team and reacting_others > 0:
            try:
                self.rw_scale = _stable_rw_scale(
                    config, tuple(self.scale), 1.0 / control_hz, reacting_others / psi_min
                )
            except UnstableTeamLoop as e:
                raise UnstableTeamLoop(
                    f"a team of {reacting_others + 2} agents ({reacting_others} others "
                    f"reacting): {e}"
                ) from None
        self._model_dt: float | None = None
        dt = 1.0 / control_hz
        self.lag_s = ramp_lag(config, self.scale, dt, self.rw_scale)
        """Per axis, how far the observer's w lags a ramp of the team's wrench, per unit rate
        (s): its steady error for w = R t is R lag_s."""
        self._rate_gain = 1.0 - math.exp(-dt / max(0.25 * float(self.lag_s.max()), dt))
        tau = config.covariance_matching_s
        self._match_gain = 0.0 if tau <= 0.0 else 1.0 - math.exp(-dt / max(tau, dt))
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.p = np.zeros((3, 3, 3))
        self._prev_ns: int | None = None
        self._steady: tuple[float, np.ndarray] | None = None
        self._rate = np.zeros(3)
        self._prev_w: np.ndarray | None = None
        self.nis_mean = np.ones(3)
        """Per axis, the running mean of the normalised innovation squared per degree of
        freedom (``covariance_matching_s``; 1 while the model and the sensor model hold)."""

    def _model(self, dt: float):
        if self._model_dt != dt:
            self._a, self._b = transition(dt, self.scale)
            self._q = process_noise(dt, self.scale, self.config, self.rw_scale)
            self._model_dt = dt
        return self._a, self._b, self._q

    def update(self, stamp_ns: int, state: LoadState, own_previous: Wrench | None) -> LoadEstimate:
        y = np.array([[state.x, state.vx], [state.y, state.vy], [state.theta, state.omega]])
        if self.x is None or self._prev_ns is None or stamp_ns <= self._prev_ns:
            self.x = np.column_stack([y, np.zeros(3)])
            self.p = np.zeros((3, 3, 3))
            self.p[:, :2, :2] = self.r
            self.p[:, 2, 2] = (self.config.initial_others_accel_std * self.scale) ** 2
            self.p.flags.writeable = False  # as every P after it: one signature of the kernels
        else:
            dt = (stamp_ns - self._prev_ns) * 1e-9
            a, b, q = self._model(dt)
            own = own_previous.as_array() if own_previous is not None else np.zeros(3)
            inflate = _ONES
            gate = self.config.innovation_gate
            if gate > 0.0 or self._match_gain > 0.0:
                nis = _innovation_nis(self.x, self.p, y, a, b, own, q, self.r)
                self.nis_mean += self._match_gain * (0.5 * nis - self.nis_mean)
                if gate > 0.0 and np.any(nis > gate):
                    inflate = np.maximum(nis / gate, 1.0)
                    self._steady = None
            if self._steady is not None and self._steady[0] == dt:
                k = self._steady[1]
            else:
                p, k = _kalman_gain(self.p, a, q, self.r, inflate)
                if inflate is _ONES and np.all(np.abs(p - self.p) <= STEADY_RTOL * np.abs(p)):
                    self._steady = (dt, k)  # the Riccati recursion has reached its fixed point
                p.flags.writeable = False
                self.p = p
            self.x = _predict_correct(self.x, y, a, b, own, k)
            if self._prev_w is not None:
                self._rate += self._rate_gain * ((self.x[:, 2] - self._prev_w) / dt - self._rate)
        self._prev_ns = stamp_ns
        x = self.x
        self._prev_w = x[:, 2].copy()
        est = LoadState(x[0, 0], x[1, 0], x[2, 0], x[0, 1], x[1, 1], x[2, 1])
        return LoadEstimate(est, x[:, 2].copy(), self.reported_covariance())

    def reported_covariance(self) -> np.ndarray:
        """P with each axis' w variance raised by the square of the lag error the team's
        present rate of change costs the observer, (lag_s |w_dot|)^2 (w_dot its own smoothed
        estimate of the rate). The random walk's P describes a team whose wrench wanders; a
        team ramping its wrench up (at an obstacle) leaves the estimate behind by rate times
        lag, which P alone does not show (measured against the simulator's truth: without the
        term the normalised error is 2 to 4.5 on default.yaml; tests/test_estimation.py)."""
        cov = self.p.copy()
        cov[:, 2, 2] += (self.lag_s * self._rate) ** 2
        if self._match_gain > 0.0:
            cov *= np.maximum(self.nis_mean, 1.0)[:, None, None]
        cov.flags.writeable = False
        return cov


@numba.njit(cache=True)
def _predict_correct(x, y, a, b, own, k):
    """x+ = A x + B u, then x+ += K (y - H x+) per axis (yaw innovation wrapped)."""
    out = np.empty((3, 3))
    for ax in range(3):
        for i in range(3):
            out[ax, i] = (
                a[ax, i, 0] * x[ax, 0] + a[ax, i, 1] * x[ax, 1] + a[ax, i, 2] * x[ax, 2]
            ) + b[ax, i] * own[ax]
        e0 = y[ax, 0] - out[ax, 0]
        if ax == 2:
            e0 = (e0 + np.pi) % (2.0 * np.pi) - np.pi
        e1 = y[ax, 1] - out[ax, 1]
        for i in range(3):
            out[ax, i] += k[ax, i, 0] * e0 + k[ax, i, 1] * e1
    return out


_ONES = np.ones(3)
_ONES.flags.writeable = False


@numba.njit(cache=True)
def _innovation_nis(x, p, y, a, b, own, q, r):
    """Per axis, the normalised innovation squared nu' S^-1 nu of this step's odometry [q,
    q_dot] against the prediction (nu = y - H (A x + B u), S = H (A P A' + Q) H' + R; 2
    degrees of freedom, yaw wrapped): chi-square with 2 degrees of freedom while the model
    holds."""
    nis = np.empty(3)
    for ax in range(3):
        pp = a[ax] @ p[ax] @ a[ax].T + q[ax]
        m0 = a[ax, 0, 0] * x[ax, 0] + a[ax, 0, 1] * x[ax, 1] + a[ax, 0, 2] * x[ax, 2]
        m1 = a[ax, 1, 0] * x[ax, 0] + a[ax, 1, 1] * x[ax, 1] + a[ax, 1, 2] * x[ax, 2]
        e0 = y[ax, 0] - (m0 + b[ax, 0] * own[ax])
        if ax == 2:
            e0 = (e0 + np.pi) % (2.0 * np.pi) - np.pi
        e1 = y[ax, 1] - (m1 + b[ax, 1] * own[ax])
        s00, s01 = pp[0, 0] + r[ax, 0, 0], pp[0, 1] + r[ax, 0, 1]
        s10, s11 = pp[1, 0] + r[ax, 1, 0], pp[1, 1] + r[ax, 1, 1]
        det = s00 * s11 - s01 * s10
        nis[ax] = (e0 * (s11 * e0 - s01 * e1) + e1 * (s00 * e1 - s10 * e0)) / det
    return nis


@numba.njit(cache=True)
def _kalman_gain(p, a, q, r, inflate):
    """The covariance half of one Kalman step per axis: predict P (times ``inflate[axis]``,
    a fading-memory factor >= 1; ones: the plain filter), gain K = P_xy S^-1, and P updated
    in Joseph form (stays symmetric positive semi-definite). Returns P, K; the state half is
    :func:`_predict_correct` with that K."""
    k = np.zeros((3, 3, 2))
    p_new = np.empty((3, 3, 3))
    for ax in range(3):
        pp = inflate[ax] * (a[ax] @ p[ax] @ a[ax].T + q[ax])
        s00, s01 = pp[0, 0] + r[ax, 0, 0], pp[0, 1] + r[ax, 0, 1]
        s10, s11 = pp[1, 0] + r[ax, 1, 0], pp[1, 1] + r[ax, 1, 1]
        det = s00 * s11 - s01 * s10
        i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
        for i in range(3):
            k[ax, i, 0] = pp[i, 0] * i00 + pp[i, 1] * i10
            k[ax, i, 1] = pp[i, 0] * i01 + pp[i, 1] * i11
        ikh = np.eye(3)
        for i in range(3):
            ikh[i, 0] -= k[ax, i, 0]
            ikh[i, 1] -= k[ax, i, 1]
        kk = np.ascontiguousarray(k[ax])
        p_new[ax] = ikh @ pp @ ikh.T + kk @ r[ax] @ kk.T
    return p_new, k


@functools.lru_cache(maxsize=256)
def _stable_rw_scale(config: EstimatorConfig, scale: tuple[float, ...], dt: float, gain: float):
    return stable_rw_scale(config, np.asarray(scale), dt, gain)


class UnstableTeamLoop(ValueError):
    """No random-walk scale keeps the worst-case team prediction loop decaying fast enough."""


def stable_rw_scale(
    config: EstimatorConfig, scale: np.ndarray, dt: float, loop_gain: float
) -> float:
    """Largest factor (1, 1/2, 1/4, ... 2^-39) on the random-walk intensity for which the
    worst-case team loop of :func:`team_loop_radius` is below exp(-``config.loop_decay_per_s``
    dt) on every axis. The radius is not monotone in the factor (too little intensity freezes
    the observer, whose force mode then tends to 1), so there may be none (very low control
    rates with large teams): then :class:`UnstableTeamLoop` is raised, naming the loop gain,
    the rate and the best radius found, rather than a nearly frozen observer whose covariance,
    and so every margin, would vanish."""
    r = measurement_noise(config)
    a, _ = transition(dt, scale)
    limit = math.exp(-config.loop_decay_per_s * dt)
    best, best_radius = 1.0, math.inf
    for k in range(40):
        factor = 0.5**k
        q = process_noise(dt, scale, config, factor)
        worst = max(
            team_loop_radius(a[i], steady_gain(a[i], q[i], r[i]), loop_gain) for i in range(3)
        )
        if worst < limit:
            return factor
        if worst < best_radius:
            best, best_radius = factor, worst
    raise UnstableTeamLoop(
        f"no random-walk scale keeps the worst-case team loop (gain {loop_gain:g}: the other "
        f"reacting followers over psi_min) stable at {1.0 / dt:g} Hz: the best spectral radius "
        f"{best_radius:.6f} per step (scale {best:g}) is not below exp(-loop_decay_per_s dt) = "
        f"{limit:.6f}; raise the control rate or trust.psi_min, lower loop_decay_per_s, or "
        "set stabilize_team: false"
    )


def make_estimator(
    config: EstimatorConfig,
    mass: float,
    inertia: float,
    control_hz: float,
    reacting_others: int = 0,
    psi_min: float = 1.0,
) -> KalmanEstimator | FiniteDifferenceEstimator:
    """The estimator ``config.kind`` names."""
    if config.kind == "finite_difference":
        return FiniteDifferenceEstimator(mass, inertia)
    return KalmanEstimator(config, mass, inertia, control_hz, reacting_others, psi_min)
