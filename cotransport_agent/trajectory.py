"""Desired load trajectories for the leader, with analytic p_d(t), p_d_dot(t) and, for the
feed-forward of the leader's tracking law, p_d_ddot(t)."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from cotransport_agent.config import CircleTrajectory, WaypointTrajectory


class Trajectory(Protocol):
    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired position (2,) and velocity (2,) at time ``t`` (s)."""
        ...

    def acceleration(self, t: float) -> np.ndarray:
        """Desired acceleration (2,) at time ``t`` (s)."""
        ...

    @property
    def end_s(self) -> float:
        """When the trajectory comes to rest for good (inf: never)."""
        ...


class Circle:
    """p_d = c + R (cos phi, sin phi), phi = phase + s 2 pi t / T, s = +1 (ccw) or -1 (cw)."""

    def __init__(self, spec: CircleTrajectory) -> None:
        self.c = np.asarray(spec.center, dtype=float)
        self.r = spec.radius
        self.w = (1.0 if spec.direction == "ccw" else -1.0) * 2.0 * math.pi / spec.period_s
        self.phase = spec.phase

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        phi = self.phase + self.w * t
        c, s = math.cos(phi), math.sin(phi)
        return self.c + self.r * np.array([c, s]), self.r * self.w * np.array([-s, c])

    def acceleration(self, t: float) -> np.ndarray:
        phi = self.phase + self.w * t
        return -self.r * self.w * self.w * np.array([math.cos(phi), math.sin(phi)])

    @property
    def end_s(self) -> float:
        return math.inf


class Waypoints:
    """Timed waypoints joined by a C1 cubic Hermite spline.

    Tangents are Catmull-Rom (centred differences in time) at interior points and zero at both
    ends, so the load starts and ends at rest; before the first and after the last time p_d is
    held.
    """

    def __init__(self, spec: WaypointTrajectory) -> None:
        pts = np.asarray(spec.points, dtype=float)
        self.t = pts[:, 0]
        self.p = pts[:, 1:]
        m = np.zeros_like(self.p)
        if len(self.t) > 2:
            m[1:-1] = (self.p[2:] - self.p[:-2]) / (self.t[2:] - self.t[:-2])[:, None]
        self.m = m

    @property
    def end_s(self) -> float:
        return float(self.t[-1])

    def acceleration(self, t: float) -> np.ndarray:
        if t <= self.t[0] or t >= self.t[-1]:
            return np.zeros(2)
        k = int(np.searchsorted(self.t, t, side="right") - 1)
        h = self.t[k + 1] - self.t[k]
        s = (t - self.t[k]) / h
        e00, e10, e01, e11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
        p0, p1, m0, m1 = self.p[k], self.p[k + 1], self.m[k] * h, self.m[k + 1] * h
        return (e00 * p0 + e10 * m0 + e01 * p1 + e11 * m1) / (h * h)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if t <= self.t[0]:
            return self.p[0].copy(), np.zeros(2)
        if t >= self.t[-1]:
            return self.p[-1].copy(), np.zeros(2)
        k = int(np.searchsorted(self.t, t, side="right") - 1)
        h = self.t[k + 1] - self.t[k]
        s = (t - self.t[k]) / h
        h00, h10, h01, h11 = (
            2 * s**3 - 3 * s**2 + 1,
            s**3 - 2 * s**2 + s,
            -2 * s**3 + 3 * s**2,
            s**3 - s**2,
        )
        d00, d10, d01, d11 = (
            6 * s**2 - 6 * s,
            3 * s**2 - 4 * s + 1,
            -6 * s**2 + 6 * s,
            3 * s**2 - 2 * s,
        )
        p0, p1, m0, m1 = self.p[k], self.p[k + 1], self.m[k] * h, self.m[k + 1] * h
        pos = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
        vel = (d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1) / h
        return pos, vel


def make_trajectory(spec: CircleTrajectory | WaypointTrajectory) -> Trajectory:
    if isinstance(spec, CircleTrajectory):
        return Circle(spec)
    return Waypoints(spec)
