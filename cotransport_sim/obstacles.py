"""Obstacles as sets of segments: static walls and polygons, and kinematic moving obstacles."""

from __future__ import annotations

import bisect

import numpy as np

from cotransport_msgs_py.obstacle_wire import POLYGON, SEGMENT, ObstacleShape
from cotransport_sim.scenario import (
    ConstantVelocity,
    CrossingMotion,
    MovingObstacle,
    PolygonShape,
    SegmentShape,
    World,
)


def shape_segments(shape: SegmentShape | PolygonShape) -> np.ndarray:
    """Edges ``(S, 2, 2)`` of an obstacle shape (a polygon's edges close the loop)."""
    pts = np.asarray(shape.points, dtype=float)
    if isinstance(shape, SegmentShape):
        return pts[None, :, :]
    return np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)


class Trajectory2D:
    """Position of a moving obstacle's origin as a function of time (translation only)."""

    def __init__(self, spec: MovingObstacle) -> None:
        self.spec = spec
        m = spec.motion
        self.delay = spec.delay_s
        if isinstance(m, ConstantVelocity):
            self.start = np.asarray(spec.start, dtype=float)
            self.velocity = np.asarray(m.velocity, dtype=float)
            return
        if isinstance(m, CrossingMotion):
            self.start = np.asarray(m.start(), dtype=float)
            self.velocity = np.asarray(m.velocity(), dtype=float)
            return
        pts = np.asarray(m.points, dtype=float)
        if spec.start is not None:
            pts = np.vstack([np.asarray(spec.start, dtype=float), pts])
        if m.mode == "loop":
            pts = np.vstack([pts, pts[:1]])
        self.points = pts
        self.legs = np.diff(pts, axis=0)
        self.lens = np.linalg.norm(self.legs, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.lens)])
        self.total = float(self.cum[-1])
        self._cum = self.cum.tolist()

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Origin position and velocity at time ``t`` (s)."""
        m = self.spec.motion
        tau = max(0.0, t - self.delay)
        moving = 1.0 if t >= self.delay else 0.0
        if isinstance(m, ConstantVelocity | CrossingMotion):
            return self.start + self.velocity * tau, self.velocity * moving
        s = m.speed * tau
        direction = 1.0
        if m.mode == "loop":
            s = s % self.total
        else:
            s = s % (2.0 * self.total)
            if s > self.total:
                s, direction = 2.0 * self.total - s, -1.0
        k = min(max(bisect.bisect_right(self._cum, s) - 1, 0), len(self.lens) - 1)
        unit = self.legs[k] / self.lens[k]
        return self.points[k] + unit * (s - self.cum[k]), unit * (m.speed * direction * moving)


def _max_speed(spec: MovingObstacle) -> float:
    m = spec.motion
    if isinstance(m, ConstantVelocity):
        return float(np.hypot(*m.velocity))
    return float(m.speed)  # path and crossing


class ObstacleField:
    """All obstacles of a world; segments of moving ones at any time."""

    def __init__(self, world: World) -> None:
        static = [shape_segments(s) for s in world.obstacles]
        b = world.bounds
        if b.walls:
            corners = np.array(
                [[b.x_min, b.y_min], [b.x_max, b.y_min], [b.x_max, b.y_max], [b.x_min, b.y_max]]
            )
            static.append(np.stack([corners, np.roll(corners, -1, axis=0)], axis=1))
        self.static_shapes = list(world.obstacles)
        self.walls = corners if b.walls else None
        self.static_segments = np.concatenate(static) if static else np.zeros((0, 2, 2))
        self.moving = list(world.moving_obstacles)
        self.moving_local = [shape_segments(m.shape) for m in self.moving]
        self.moving_motion = [Trajectory2D(m) for m in self.moving]
        self.max_speed = max((_max_speed(m) for m in self.moving), default=0.0)
        """The fastest any moving obstacle goes (m/s)."""
        self._offsets_at: float | None = None
        self._offsets: list[tuple[np.ndarray, np.ndarray]] = []

    def moving_offsets(self, t: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Origin position and velocity of each moving obstacle at ``t`` (the last time asked
        is remembered: every consumer of one step asks for the same time)."""
        if t != self._offsets_at:
            self._offsets = [mo.state(t) for mo in self.moving_motion]
            self._offsets_at = t
        return self._offsets

    def moving_segments(self, t: float) -> np.ndarray:
        """The moving obstacles' segments ``(S, 2, 2)`` in the world frame at time ``t``."""
        parts = [
            local + pos
            for local, (pos, _) in zip(self.moving_local, self.moving_offsets(t), strict=True)
        ]
        return np.concatenate(parts) if parts else np.zeros((0, 2, 2))

    def segments(self, t: float) -> np.ndarray:
        """Every obstacle segment ``(S, 2, 2)`` in the world frame at time ``t``."""
        return np.concatenate([self.static_segments, self.moving_segments(t)])

    def shapes(self, t: float) -> list[ObstacleShape]:
        """Every obstacle at time ``t`` as the ``/obstacles`` markers carry it: static shapes
        (ids from 0, the boundary walls as one polygon), then moving ones with their velocity."""
        out = []
        for shape in self.static_shapes:
            kind = SEGMENT if isinstance(shape, SegmentShape) else POLYGON
            out.append(ObstacleShape(len(out), kind, np.asarray(shape.points, dtype=float)))
        if self.walls is not None:
            out.append(ObstacleShape(len(out), POLYGON, self.walls))
        for spec, (pos, vel) in zip(self.moving, self.moving_offsets(t), strict=True):
            kind = SEGMENT if isinstance(spec.shape, SegmentShape) else POLYGON
            pts = np.asarray(spec.shape.points, dtype=float) + pos
            out.append(ObstacleShape(len(out), kind, pts, True, (float(vel[0]), float(vel[1]))))
        return out
