"""Obstacle geometry as ``visualization_msgs/MarkerArray`` carries it (pure, no ROS).

Each obstacle is one ``LINE_STRIP`` marker whose points are the world-frame vertices at the
current pose; a polygon is closed by repeating its first vertex. The marker namespace encodes
whether the obstacle moves (:data:`NS_MOVING` / :data:`NS_STATIC`). The MarkerArray carries
geometry only: velocities are not encoded and decode as ``(0, 0)`` (see :func:`through_markers`).
Points are float64 in the message, so the geometry round trip is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NS_STATIC = "obstacles/static"
NS_MOVING = "obstacles/moving"
SEGMENT = "segment"
POLYGON = "polygon"
LINE_WIDTH = 0.05
"""Marker ``scale.x`` [m]."""
COLOR_STATIC = (0.0, 0.0, 0.0, 1.0)
"""RGBA of static obstacles (black)."""
COLOR_MOVING = (1.0, 0.5, 0.0, 1.0)
"""RGBA of moving obstacles (orange)."""

_INT32 = 2**31


@dataclass(frozen=True, slots=True, eq=False)
class ObstacleShape:
    """One obstacle: ``points`` (K, 2) are world-frame vertices [m] at the current pose.

    A ``segment`` has exactly 2 points; a ``polygon`` has K >= 3 vertices, listed once (not
    closed). ``velocity`` [m/s] is world-frame; it does not travel in the MarkerArray.
    """

    id: int
    kind: str
    points: np.ndarray
    moving: bool = False
    velocity: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=np.float64, copy=True)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError("ObstacleShape.points must have shape (K, 2)")
        if not -_INT32 <= int(self.id) < _INT32:
            raise ValueError(f"obstacle id {self.id} does not fit a marker id (int32)")
        if self.kind == SEGMENT:
            if pts.shape[0] != 2:
                raise ValueError("a segment has exactly 2 points")
        elif self.kind == POLYGON:
            if pts.shape[0] < 3:
                raise ValueError("a polygon has at least 3 vertices")
            if np.array_equal(pts[0], pts[-1]):
                raise ValueError("list polygon vertices once: do not repeat the first vertex")
        else:
            raise ValueError(f"unknown obstacle kind {self.kind!r}")
        pts.flags.writeable = False
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "moving", bool(self.moving))
        object.__setattr__(self, "velocity", (float(self.velocity[0]), float(self.velocity[1])))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObstacleShape):
            return NotImplemented
        return (
            self.id == other.id
            and self.kind == other.kind
            and np.array_equal(self.points, other.points)
            and self.moving == other.moving
            and self.velocity == other.velocity
        )


def shape_to_strip(shape: ObstacleShape) -> tuple[str, np.ndarray]:
    """Marker namespace and LINE_STRIP points (M, 2) of ``shape`` (closed for polygons)."""
    ns = NS_MOVING if shape.moving else NS_STATIC
    pts = shape.points
    if shape.kind == POLYGON:
        pts = np.vstack([pts, pts[:1]])
    return ns, pts


def strip_to_shape(marker_id: int, ns: str, points: np.ndarray) -> ObstacleShape:
    """Inverse of :func:`shape_to_strip`; ``velocity`` decodes as ``(0, 0)``."""
    if ns not in (NS_STATIC, NS_MOVING):
        raise ValueError(f"not an obstacle marker namespace: {ns!r}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError("strip points must have shape (M, 2)")
    closed = pts.shape[0] > 2 and np.array_equal(pts[0], pts[-1])
    kind = POLYGON if closed else SEGMENT
    return ObstacleShape(
        id=marker_id, kind=kind, points=pts[:-1] if closed else pts, moving=ns == NS_MOVING
    )


def through_markers(obstacles: list[ObstacleShape]) -> list[ObstacleShape]:
    """``obstacles`` exactly as a receiver decodes them from the MarkerArray (velocity zeroed)."""
    return [strip_to_shape(o.id, *shape_to_strip(o)) for o in obstacles]
