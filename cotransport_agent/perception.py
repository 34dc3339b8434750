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


def cluster(points: np.ndarray, tolerance: float) -> list[np.ndarray]:
    """Single-linkage clusters: points closer than ``tolerance`` (chained) share a cluster."""
    n = points.shape[0]
    if n == 0:
        return []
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
    return [points[labels == k] for k in range(current)]


@dataclass(frozen=True, slots=True)
class Track:
    """An obstacle as one agent currently sees it."""

    id: int
    points: np.ndarray


class ObstacleTracker:
    """Associates clusters over time: the same obstacle in consecutive scans keeps its id."""

    def __init__(self, config: PerceptionConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self._next_id = 0

    def update(self, clusters: list[np.ndarray]) -> list[Track]:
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
            out.append(Track(ids[ci], c))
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

    def reset(self) -> None:
        self.tracker.reset()

    def update(self, state: LoadState, scans: tuple[Scan, ...]) -> list[ObstaclePoint]:
        """Nearest obstacle points per (track, protected point), nearest tracks first, at most
        ``max_obstacles`` tracks."""
        pose = (state.x, state.y, state.theta)
        parts = [scan_points(s, pose) for s in scans]
        pts = np.concatenate(parts) if parts else np.zeros((0, 2))
        c, s = np.cos(state.theta), np.sin(state.theta)
        prot = self.protected @ np.array([[c, s], [-s, c]]) + np.array([state.x, state.y])
        if self.config.activation_range_m is not None and pts.shape[0]:
            dmin = np.sqrt(np.min(np.sum((pts[:, None] - prot[None]) ** 2, axis=-1), axis=1))
            pts = pts[dmin <= self.config.activation_range_m]
        tracks = self.tracker.update(cluster(pts, self.config.cluster_tolerance_m))
        per_track = []
        for t in tracks:
            d = np.sqrt(np.sum((prot[:, None, :] - t.points[None, :, :]) ** 2, axis=-1))
            nearest = np.argmin(d, axis=1)
            items = [
                ObstaclePoint(t.id, k, t.points[nearest[k]].copy(), float(d[k, nearest[k]]))
                for k in range(prot.shape[0])
            ]
            per_track.append((min(i.distance for i in items), items))
        per_track.sort(key=lambda x: x[0])
        return [i for _, items in per_track[: self.config.max_obstacles] for i in items]
