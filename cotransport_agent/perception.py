"""From an agent's own scans to the obstacle points its barriers use (section IV-D).

scan -> points in the world frame (through the load pose the agent senses and the laser mount)
-> clusters (single linkage within ``cluster_tolerance_m``) -> tracks (an obstacle that stays
in view keeps its id; one that leaves view and returns gets a new id, so its barriers are
re-instantiated with fresh poles) -> for each track, its point nearest to each protected point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cotransport_agent.config import PerceptionConfig
from cotransport_msgs_py.types import LoadState, Scan


def scan_points(scan: Scan, pose: tuple[float, float, float]) -> np.ndarray:
    """World-frame points ``(N, 2)`` of a scan's returns, seen from load pose ``pose``.

    Finite ranges within [range_min, range_max] are returns; ``+inf`` (REP-117: nothing hit) is
    dropped; ``-inf`` (something closer than range_min) is placed at range_min, the
    conservative reading.
    """
    r = scan.ranges.astype(float)
    close = np.isneginf(r)
    keep = (np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)) | close
    if not np.any(keep):
        return np.zeros((0, 2))
    r = np.where(close, scan.range_min, r)[keep]
    ang = scan.angles[keep]
    x, y, th = pose
    mx, my, myaw = scan.mount
    c, s = np.cos(th), np.sin(th)
    lx, ly = x + c * mx - s * my, y + s * mx + c * my
    a = th + myaw + ang
    return np.stack([lx + r * np.cos(a), ly + r * np.sin(a)], axis=1)


def scan_surface(
    scan: Scan, pose: tuple[float, float, float], max_gap: float
) -> tuple[np.ndarray, np.ndarray]:
    """A scan's returns (:func:`scan_points`) and the surface between them: index pairs
    (S, 2) of consecutive beams that both hit, no farther apart than ``max_gap``. The scanned
    surface is then the polyline through them, not only its sampled points."""
    pts = scan_points(scan, pose)
    if pts.shape[0] < 2:
        return pts, np.zeros((0, 2), dtype=int)
    r = scan.ranges.astype(float)
    keep = (np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)) | np.isneginf(r)
    beam = np.flatnonzero(keep)
    adjacent = np.diff(beam) == 1
    close = np.sum(np.diff(pts, axis=0) ** 2, axis=1) <= max_gap * max_gap
    i = np.flatnonzero(adjacent & close)
    return pts, np.stack([i, i + 1], axis=1)


def nearest_on_polyline(
    queries: np.ndarray, points: np.ndarray, segments: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each query (Q, 2): the nearest point of ``points`` (N, 2) and of the segments
    between them (``segments``: index pairs), and its distance."""
    diff = queries[:, None, :] - points[None, :, :]
    d2 = np.sum(diff * diff, axis=-1)
    k = np.argmin(d2, axis=1)
    best = points[k].copy()
    best_d2 = d2[np.arange(len(queries)), k]
    if segments.shape[0]:
        a, b = points[segments[:, 0]], points[segments[:, 1]]
        ab = b - a
        length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
        t = np.clip(np.einsum("qsj,sj->qs", queries[:, None, :] - a[None], ab) / length2, 0, 1)
        proj = a[None] + t[..., None] * ab[None]
        pd2 = np.sum((queries[:, None, :] - proj) ** 2, axis=-1)
        j = np.argmin(pd2, axis=1)
        rows = np.arange(len(queries))
        better = pd2[rows, j] < best_d2
        best[better] = proj[rows[better], j[better]]
        best_d2 = np.where(better, pd2[rows, j], best_d2)
    return best, np.sqrt(best_d2)


def cluster(points: np.ndarray, tolerance: float) -> list[np.ndarray]:
    """Single-linkage clusters: points closer than ``tolerance`` (chained) share a cluster."""
    labels = cluster_labels(points, tolerance)
    return [points[labels == k] for k in range(int(labels.max()) + 1 if labels.size else 0)]


def cluster_labels(points: np.ndarray, tolerance: float) -> np.ndarray:
    """The cluster index of each point (single linkage within ``tolerance``)."""
    n = points.shape[0]
    if n == 0:
        return np.zeros(0, dtype=int)
    d2 = np.sum((points[:, None, :] - points[None, :, :]) ** 2, axis=-1)
    adj = d2 <= tolerance * tolerance
    labels = np.full(n, -1)
    current = 0
    for seed in range(n):
        if labels[seed] >= 0:
            continue
        frontier = np.zeros(n, dtype=bool)
        frontier[seed] = True
        member = frontier.copy()
        while frontier.any():
            frontier = adj[frontier].any(axis=0) & ~member
            member |= frontier
        labels[member] = current
        current += 1
    return labels


@dataclass(frozen=True, slots=True)
class Track:
    """An obstacle as one agent currently sees it."""

    id: int
    points: np.ndarray
    segments: np.ndarray | None = None
    """Index pairs into ``points``: the scanned surface between consecutive returns."""


class ObstacleTracker:
    """Associates clusters over time: the same obstacle in consecutive scans keeps its id."""

    def __init__(self, config: PerceptionConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self._next_id = 0

    def update(
        self, clusters: list[np.ndarray], segments: list[np.ndarray] | None = None
    ) -> list[Track]:
        gate2 = self.config.track_gate_m**2
        pairs = []
        for ci, c in enumerate(clusters):
            for tj, t in enumerate(self.tracks):
                d2 = np.min(np.sum((c[:, None, :] - t.points[None, :, :]) ** 2, axis=-1))
                if d2 <= gate2:
                    pairs.append((d2, ci, tj))
        pairs.sort()
        used_c: set[int] = set()
        used_t: set[int] = set()
        ids: dict[int, int] = {}
        for _, ci, tj in pairs:
            if ci in used_c or tj in used_t:
                continue
            used_c.add(ci)
            used_t.add(tj)
            ids[ci] = self.tracks[tj].id
        out = []
        for ci, c in enumerate(clusters):
            if ci not in ids:
                ids[ci] = self._next_id
                self._next_id += 1
            out.append(Track(ids[ci], c, None if segments is None else segments[ci]))
        self.tracks = out
        return out


@dataclass(frozen=True, slots=True)
class ObstaclePoint:
    """The point of obstacle ``track`` nearest to protected point ``point`` (index)."""

    track: int
    point: int
    position: np.ndarray
    distance: float


class Perception:
    """One agent's obstacle perception: its scans only, its own load-pose estimate."""

    def __init__(self, config: PerceptionConfig, protected_points) -> None:
        self.config = config
        self.protected = np.asarray(protected_points, dtype=float)
        self.tracker = ObstacleTracker(config)
        self._smoothed: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def reset(self) -> None:
        self.tracker.reset()
        self._smoothed: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def update(self, state: LoadState, scans: tuple[Scan, ...]) -> list[ObstaclePoint]:
        """Nearest obstacle points per (track, protected point), nearest tracks first, at most
        ``max_obstacles`` tracks. With ``point_smoothing`` < 1 each (track, protected point)
        keeps an alpha-beta filter (constant velocity per step) of its obstacle point in the
        world frame: alpha = ``point_smoothing``, beta = ``point_velocity_gain``; a feature
        that moves steadily (a moving obstacle, or the nearest point sliding along a wall) is
        followed without lag, and beam-to-beam jitter is averaged."""
        pose = (state.x, state.y, state.theta)
        surface = self.config.nearest == "surface"
        parts, links, offset = [], [], 0
        for scan in scans:
            pts, seg = scan_surface(scan, pose, self.config.cluster_tolerance_m)
            parts.append(pts)
            links.append(seg + offset)
            offset += pts.shape[0]
        pts = np.concatenate(parts) if parts else np.zeros((0, 2))
        seg = np.concatenate(links) if links else np.zeros((0, 2), dtype=int)
        c, s = np.cos(state.theta), np.sin(state.theta)
        prot = self.protected @ np.array([[c, s], [-s, c]]) + np.array([state.x, state.y])
        if self.config.activation_range_m is not None and pts.shape[0]:
            dmin = np.sqrt(np.min(np.sum((pts[:, None] - prot[None]) ** 2, axis=-1), axis=1))
            near = dmin <= self.config.activation_range_m
            index = np.cumsum(near) - 1
            seg = index[seg[near[seg].all(axis=1)]] if seg.size else seg
            pts = pts[near]
        labels = cluster_labels(pts, self.config.cluster_tolerance_m)
        groups = range(int(labels.max()) + 1 if labels.size else 0)
        clusters = [pts[labels == k] for k in groups]
        local = np.zeros_like(labels)
        for k in groups:
            local[labels == k] = np.arange(np.count_nonzero(labels == k))
        per_cluster = [
            local[seg[labels[seg[:, 0]] == k]] if surface and seg.size else np.zeros((0, 2), int)
            for k in groups
        ]
        tracks = self.tracker.update(clusters, per_cluster)
        per_track = []
        gain, vgain = self.config.point_smoothing, self.config.point_velocity_gain
        smoothed = {}
        for t in tracks:
            empty = np.zeros((0, 2), dtype=int)
            nearest, dist = nearest_on_polyline(
                prot, t.points, t.segments if t.segments is not None else empty
            )
            if gain < 1.0:
                old = self._smoothed.get(t.id)
                vel = np.zeros_like(nearest)
                if old is not None:
                    predicted = old[0] + old[1]
                    residual = nearest - predicted
                    nearest = predicted + gain * residual
                    vel = old[1] + vgain * residual
                smoothed[t.id] = (nearest, vel)
                dist = np.sqrt(np.sum((prot - nearest) ** 2, axis=1))
            items = [
                ObstaclePoint(t.id, k, nearest[k], float(dist[k])) for k in range(prot.shape[0])
            ]
            per_track.append((min(i.distance for i in items), items))
        self._smoothed = smoothed
        per_track.sort(key=lambda x: x[0])
        return [i for _, items in per_track[: self.config.max_obstacles] for i in items]
