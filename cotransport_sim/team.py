"""Generated teams: a leader and N followers placed around a convex load outline.

Pure geometry, no configuration schema: the outline's arc-length parametrisation and outward
normals, the agents' stations and attachment points, each follower's laser (mount, field of
view, the range it needs) and a coverage check of the outline by a set of lasers.

Arc length ``s`` runs counter-clockwise from vertex 0; every function accepts any real ``s``
(taken modulo the perimeter). The leader sits at the *front*, where the ray from the COM (the
origin) along +x meets the outline; follower ``k`` of ``N`` sits ``(k - 1/2) P / N`` after it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

Vec2 = tuple[float, float]
Pose2 = tuple[float, float, float]
_TWO_PI = 2.0 * math.pi


def _unit(x: float, y: float) -> Vec2:
    n = math.hypot(x, y)
    return (x / n, y / n)


class Outline:
    """A convex counter-clockwise polygon parametrised by arc length from its vertex 0."""

    def __init__(self, vertices: Sequence[Sequence[float]]) -> None:
        self.vertices: list[Vec2] = [(float(p[0]), float(p[1])) for p in vertices]
        n = len(self.vertices)
        if n < 3:
            raise ValueError("an outline needs at least 3 vertices")
        self.lengths: list[float] = []
        self.edge_normals: list[Vec2] = []
        for i in range(n):
            (ax, ay), (bx, by) = self.vertices[i], self.vertices[(i + 1) % n]
            self.lengths.append(math.hypot(bx - ax, by - ay))
            self.edge_normals.append(_unit(by - ay, -(bx - ax)))
        self.starts: list[float] = [0.0]
        for length in self.lengths[:-1]:
            self.starts.append(self.starts[-1] + length)
        self.perimeter: float = self.starts[-1] + self.lengths[-1]
        self.tol: float = 1e-9 * max(1.0, self.perimeter)

    def locate(self, s: float) -> tuple[int, float]:
        """Edge index and distance along that edge of arc length ``s``."""
        s = s % self.perimeter
        i = 0
        while i + 1 < len(self.starts) and self.starts[i + 1] <= s:
            i += 1
        return i, min(s - self.starts[i], self.lengths[i])

    def vertex_at(self, s: float) -> int | None:
        """Index of the vertex at arc length ``s`` (within a relative 1e-9), else ``None``."""
        i, t = self.locate(s)
        if t <= self.tol:
            return i
        if self.lengths[i] - t <= self.tol:
            return (i + 1) % len(self.vertices)
        return None

    def point(self, s: float) -> Vec2:
        """The outline point at arc length ``s``."""
        i, t = self.locate(s)
        (ax, ay), (bx, by) = self.vertices[i], self.vertices[(i + 1) % len(self.vertices)]
        f = t / self.lengths[i]
        return (ax + f * (bx - ax), ay + f * (by - ay))

    def vertex_normal(self, i: int) -> Vec2:
        """Bisector of the outward normals of the two edges meeting at vertex ``i``."""
        (px, py), (qx, qy) = self.edge_normals[i - 1], self.edge_normals[i]
        return _unit(px + qx, py + qy)

    def normal(self, s: float) -> Vec2:
        """Outward unit normal at ``s``; on a vertex, the bisector of the adjacent normals."""
        v = self.vertex_at(s)
        if v is not None:
            return self.vertex_normal(v)
        return self.edge_normals[self.locate(s)[0]]

    def front(self) -> float:
        """Arc length where the ray from the origin along +x meets the outline."""
        n = len(self.vertices)
        for i in range(n):
            (ax, ay), (bx, by) = self.vertices[i], self.vertices[(i + 1) % n]
            if ay <= 0.0 < by:
                f = -ay / (by - ay)
                if ax + f * (bx - ax) > 0.0:
                    return self.starts[i] + f * self.lengths[i]
        raise ValueError("the origin must lie inside the outline")

    def rightmost_at(self, y: float) -> Vec2:
        """The outline point of largest x at height ``y``."""
        n = len(self.vertices)
        xs = []
        for i in range(n):
            (ax, ay), (bx, by) = self.vertices[i], self.vertices[(i + 1) % n]
            if min(ay, by) <= y <= max(ay, by):
                if ay == by:
                    xs += [ax, bx]
                else:
                    xs.append(ax + (y - ay) / (by - ay) * (bx - ax))
        if not xs:
            raise ValueError(f"the outline does not reach y = {y}")
        return (max(xs), y)

    def vertices_within(self, a: float, b: float) -> list[int]:
        """Vertices whose arc length lies in ``[a, b]`` (``a <= b``, unwrapped)."""
        return [
            i
            for i, s in enumerate(self.starts)
            if (s - a) % self.perimeter <= (b - a) + self.tol
            or (s - a) % self.perimeter >= self.perimeter - self.tol
        ]

    def offset_samples(self, offset: float, step: float) -> np.ndarray:
        """Points at distance ``offset`` outside the outline, at most about ``step`` apart:
        each edge shifted along its normal, and a circular arc around each vertex."""
        out: list[Vec2] = []
        n = len(self.vertices)
        for i in range(n):
            (ax, ay), (bx, by) = self.vertices[i], self.vertices[(i + 1) % n]
            nx, ny = self.edge_normals[i]
            k = max(2, math.ceil(self.lengths[i] / step) + 1)
            for f in np.linspace(0.0, 1.0, k):
                out.append((ax + f * (bx - ax) + offset * nx, ay + f * (by - ay) + offset * ny))
            bis = self.vertex_normal(i)
            out.append((ax + offset * bis[0], ay + offset * bis[1]))
            a0 = math.atan2(*reversed(self.edge_normals[i - 1]))
            sweep = (math.atan2(ny, nx) - a0) % _TWO_PI
            m = max(2, math.ceil(sweep / min(math.radians(5.0), step / offset)) + 1)
            for phi in np.linspace(a0, a0 + sweep, m):
                out.append((ax + offset * math.cos(phi), ay + offset * math.sin(phi)))
        return np.asarray(out)


@dataclass(frozen=True)
class LaserPlan:
    """A follower's laser: mount in the load frame, field of view, beams, range it needs."""

    mount: Pose2
    fov_deg: float
    beams: int
    range_needed: float


@dataclass(frozen=True)
class AgentPlan:
    """One generated agent."""

    name: str
    role: str
    station: float
    attachments: tuple[Vec2, Vec2]
    laser: LaserPlan | None = None


def beams_for(fov_deg: float, resolution_deg: float) -> int:
    """Beams that space a field of view at most ``resolution_deg`` apart (end beams included,
    a full circle without a duplicate beam)."""
    if fov_deg >= 360.0:
        return math.ceil(360.0 / resolution_deg - 1e-9)
    return math.ceil(fov_deg / resolution_deg - 1e-9) + 1


def _bearing(origin: Vec2, yaw: float, p: Vec2) -> float:
    """Angle of ``p`` seen from ``origin``, relative to ``yaw``, in [0, 2 pi)."""
    return (math.atan2(p[1] - origin[1], p[0] - origin[0]) - yaw) % _TWO_PI


def _window_end(outline: Outline, s: float, offset: float, forward: bool) -> Vec2:
    """The offset point at a window end; at a vertex, the far end of its corner arc."""
    v = outline.vertex_at(s)
    if v is None:
        x, y = outline.point(s)
        nx, ny = outline.normal(s)
    else:
        x, y = outline.vertices[v]
        nx, ny = outline.edge_normals[v] if forward else outline.edge_normals[v - 1]
    return (x + offset * nx, y + offset * ny)


def required_view(
    outline: Outline, station: float, a: float, b: float, offset: float
) -> tuple[float, float]:
    """Half-angle (rad) and range a laser at ``station`` facing out along the normal needs to
    see every point ``offset`` outside the arc ``[a, b]`` (``a <= station <= b``, unwrapped).

    Seen from a point inside a convex closed curve, the bearing to the curve turns
    monotonically along it, so the extreme bearings are those of the window's two ends: going
    forward the bearing rises from 0, going backward it falls from 0. A half-angle of pi or
    more needs a full circle. The range is bounded by the ends and by each vertex in the
    window plus the offset (its corner arc), the farthest a straight piece can reach.
    """
    p0 = outline.point(station)
    yaw = math.atan2(*reversed(outline.normal(station)))
    ahead = _bearing(p0, yaw, _window_end(outline, b, offset, forward=True))
    behind = (-_bearing(p0, yaw, _window_end(outline, a, offset, forward=False))) % _TWO_PI
    half = max(ahead, behind)
    ends = [_window_end(outline, b, offset, True), _window_end(outline, a, offset, False)]
    reach = max([offset] + [math.dist(p0, e) for e in ends])
    for v in outline.vertices_within(a, b):
        reach = max(reach, math.dist(p0, outline.vertices[v]) + offset)
    return half, reach


def plan_team(
    vertices: Sequence[Sequence[float]],
    *,
    followers: int,
    leader: bool = True,
    spread: float = 0.3,
    min_fov_deg: float = 180.0,
    resolution_deg: float = 2.5,
    fov_margin_deg: float = 5.0,
    offset: float = 0.05,
) -> list[AgentPlan]:
    """Place a leader (optional) and ``followers`` followers around a convex CCW outline.

    Attachment points lie ``spread`` apart along the outline around each agent's station,
    clipped to a third of the arc to its nearest neighbour. The leader's two points are where
    the lines y = +-c meet the front of the outline, so their midpoint lies on the +x axis.
    Each follower's laser sits at its station facing along the outward normal; its field of
    view covers the arc between the midpoints to its neighbouring followers, ``offset``
    outside, plus ``fov_margin_deg``, within ``[min_fov_deg, 360]``.
    """
    if followers < 1:
        raise ValueError("a generated team needs at least one follower")
    outline = Outline(vertices)
    per = outline.perimeter
    front = outline.front()
    spacing = per / followers
    stations = [front + (k - 0.5) * spacing for k in range(1, followers + 1)]
    agents: list[AgentPlan] = []
    if leader:
        half = min(0.5 * spread, spacing / 6.0)
        c = min(outline.point(front + half)[1], -outline.point(front - half)[1])
        pair = (outline.rightmost_at(-c), outline.rightmost_at(c))
        agents.append(AgentPlan("leader", "leader", front % per, pair))
    for k, s in enumerate(stations, start=1):
        gap = 0.5 * spacing if leader and k in (1, followers) else spacing
        half = min(0.5 * spread, gap / 3.0)
        pair = (outline.point(s - half), outline.point(s + half))
        px, py = outline.point(s)
        nx, ny = outline.normal(s)
        ang, reach = required_view(outline, s, s - 0.5 * spacing, s + 0.5 * spacing, offset)
        fov = 360.0 if ang >= math.pi else math.degrees(2.0 * ang) + fov_margin_deg
        fov = min(360.0, max(min_fov_deg, fov))
        laser = LaserPlan((px, py, math.atan2(ny, nx)), fov, beams_for(fov, resolution_deg), reach)
        agents.append(AgentPlan(f"follower_{k}", "follower", s % per, pair, laser))
    return agents


@dataclass(frozen=True)
class LaserView:
    """A laser as the coverage check sees it."""

    mount: Pose2
    fov_deg: float
    range_min: float
    range_max: float


def uncovered(
    outline: Outline, lasers: Sequence[LaserView], offset: float, step: float
) -> np.ndarray:
    """The sample points ``offset`` outside the outline (about ``step`` apart) that no laser
    sees: outside every laser's field of view or range. Empty (shape (0, 2)) when covered."""
    pts = outline.offset_samples(offset, step)
    seen = np.zeros(len(pts), dtype=bool)
    eps = 1e-9
    for las in lasers:
        x, y, yaw = las.mount
        rel = pts - np.array([x, y])
        dist = np.hypot(rel[:, 0], rel[:, 1])
        ok = (dist >= las.range_min - eps) & (dist <= las.range_max + eps)
        if las.fov_deg < 360.0:
            ang = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - yaw)))
            ok &= np.abs(ang) <= math.radians(0.5 * las.fov_deg) + eps
        seen |= ok
    return pts[~seen]
