"""Nominal (safety-unaware) control laws, section IV-A."""

from __future__ import annotations

import math

import numpy as np

from cotransport_agent.config import LeaderGains

_TINY = 1e-9


def leader_force(
    pos: np.ndarray, vel: np.ndarray, p_d: np.ndarray, v_d: np.ndarray, gains: LeaderGains
) -> np.ndarray:
    """PD force on the load position, eq. (20) (its x, y rows; the heading is (21))."""
    kp, kd = np.asarray(gains.kp), np.asarray(gains.kd)
    return -kp * (pos - p_d) - kd * (vel - v_d)


def tracking_force(
    pos: np.ndarray,
    vel: np.ndarray,
    p_d: np.ndarray,
    v_d: np.ndarray,
    a_d: np.ndarray,
    integral: np.ndarray,
    mass: float,
    gains: LeaderGains,
) -> np.ndarray:
    """The leader's position law with its gains as rates (``law: rates``, beyond the paper):
    F = m (a_d + 2 zeta omega_n (v_d - v) + omega_n^2 (p_d - p) + ki int (p_d - p) dt).

    (20) with kp = m omega_n^2 and kd = 2 m zeta omega_n, so that the loop's response is the
    same at any mass, with the desired acceleration fed forward (a circle's centripetal
    acceleration is not left to the error to supply) and an integral term, which cancels the
    followers' steady push along the motion (25) instead of leaving an error of k_a / kp."""
    wn, zeta = gains.omega_n, gains.zeta
    return mass * (
        a_d + 2.0 * zeta * wn * (v_d - vel) + wn * wn * (p_d - pos) + gains.ki * integral
    )


def desired_yaw_rate(v_d: np.ndarray, a_d: np.ndarray) -> float:
    """The rate at which the path tangent turns, (v_d x a_d) / |v_d|^2 (0 at rest)."""
    speed2 = float(v_d @ v_d)
    if speed2 < _TINY:
        return 0.0
    return float(v_d[0] * a_d[1] - v_d[1] * a_d[0]) / speed2


def tracking_moment(beta: float, omega: float, omega_d: float, inertia: float, gains) -> float:
    """The leader's heading law as rates (``law: rates``): M = I (heading_omega_n^2 beta +
    2 heading_zeta heading_omega_n (omega_d - omega)); (21) with k_theta = I omega_n^2 and
    k_omega = 2 I zeta omega_n, about the tangent's own turn rate omega_d."""
    wn, zeta = gains.heading_omega_n, gains.heading_zeta
    return inertia * (wn * wn * beta + 2.0 * zeta * wn * (omega_d - omega))


def heading_error(r_l: np.ndarray, p_d: np.ndarray, v_d: np.ndarray, sign_from: str) -> float:
    """Signed angle beta that rotates the leader direction r_l onto the path tangent.

    |beta| is eq. (23); its sign is that of -gamma, gamma = det[t, r_l/|r_l|] of eq. (22). The
    text intends t = p_d_dot/|p_d_dot| (the tangent, ``sign_from="velocity"``); the literal
    (22) uses p_d (``sign_from="position"``). With p_d_dot = 0 there is no tangent: 0.
    """
    speed = float(np.hypot(*v_d))
    rn = float(np.hypot(*r_l))
    if speed < _TINY or rn < _TINY:
        return 0.0
    tangent = v_d / speed
    r = r_l / rn
    ref = tangent if sign_from == "velocity" else p_d / max(float(np.hypot(*p_d)), _TINY)
    gamma = ref[0] * r[1] - ref[1] * r[0]
    magnitude = math.acos(float(np.clip(tangent @ r, -1.0, 1.0)))
    # sign(0) := +1: exactly opposite (|beta| = pi) turns clockwise rather than not at all
    return (-1.0 if gamma >= 0.0 else 1.0) * magnitude


def leader_moment(beta: float, omega: float, gains: LeaderGains) -> float:
    """M_d = -k_theta sign(gamma)|beta| - k_omega omega, eq. (21); beta = -sign(gamma)|beta|."""
    return gains.k_theta * beta - gains.k_omega * omega


def follower_force(vel: np.ndarray, k_a: float, v_smoothing: float) -> np.ndarray:
    """Assistive push along the load's motion, eq. (25): k_a v / |v|.

    Regularised as k_a v / sqrt(|v|^2 + eps^2) (eps = ``v_smoothing``): identical to (25) for
    |v| >> eps, and smooth through v = 0 where (25) is undefined (a load at rest gets no push).
    """
    return k_a * vel / math.sqrt(float(vel @ vel) + v_smoothing * v_smoothing)


def commanded_velocity(
    vx: float, vy: float, omega: float, theta: float, frame: str
) -> tuple[np.ndarray, float]:
    """An operator's planar Twist as the world-frame velocity and yaw rate it asks of the load.

    ``frame="load"``: (vx, vy) are along the load's axes (linear.x forward, the teleop
    convention) and are rotated by theta into ``world``; ``frame="world"``: taken as they are.
    The yaw rate is the same in both (planar rotation about z).
    """
    if frame == "load":
        c, s = math.cos(theta), math.sin(theta)
        return np.array([c * vx - s * vy, s * vx + c * vy]), omega
    if frame == "world":
        return np.array([vx, vy]), omega
    raise ValueError(f"unknown cmd_vel frame {frame!r}")


def velocity_force(
    vel: np.ndarray, v_des: np.ndarray, integral: np.ndarray, mass: float, kv: float, ki: float
) -> np.ndarray:
    """Velocity-tracking force on the load, F = m (kv (v_d - v) + ki int (v_d - v) dt).

    Replaces the leader's position law (20) when it follows an operator's velocity instead of
    p_d(t): the proportional term is the derivative term of (20) scaled by the mass (kd = m kv),
    and the integral term plays the part of (20)'s position term (kp = m ki) for a desired
    position p_d = int v_d dt, so the followers' steady push along the motion (25) does not
    leave a steady velocity error.
    """
    return mass * (kv * (v_des - vel) + ki * integral)


def yaw_rate_moment(
    omega: float, omega_des: float, integral: float, inertia: float, k_omega: float, ki: float
) -> float:
    """Yaw-rate-tracking moment, M = I (k_omega (w_d - w) + ki int (w_d - w) dt).

    Replaces the heading law (21)-(23) when an operator commands the yaw rate directly: its
    damping term -k_omega w is (21)'s (with k_omega scaled by the inertia), about w_d instead
    of 0, and the integral term stands for (21)'s heading term.
    """
    return inertia * (k_omega * (omega_des - omega) + ki * integral)
