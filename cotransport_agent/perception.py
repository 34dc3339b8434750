"""From an agent's own scans to the obstacle points its barriers use (section IV-D).

scan -> points in the world frame (through the load pose the agent senses and the laser mount)
-> clusters (single linkage within ``cluster_tolerance_m``) -> tracks (an obstacle that stays
in view keeps its id; one that leaves view and returns gets a new id, so its barriers are
re-instantiated with fresh poles) -> for each track, its point nearest to each protected point.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np

from cotransport_agent.config import PerceptionConfig
from cotransport_msgs_py.types import LoadState, Scan


def _scan_args(scan: Scan, pose: tuple[float, float, float]) -> tuple:
    """The arguments of :func:`_scan_returns` for ``scan`` seen from load pose ``pose``."""
    x, y, th = pose
    mx, my, myaw = scan.mount
    return (
        scan.ranges,
        float(scan.range_min),
        float(scan.range_max),
        float(scan.angle_min),
        float(scan.angle_increment),
        float(x),
        float(y),
        float(th),
        float(mx),
        float(my),
        float(myaw),
    )


@numba.njit(cache=True)
def _scan_returns(ranges, range_min, range_max, angle_min, inc, x, y, th, mx, my, myaw):
    n = ranges.size
    beam = np.empty(n, dtype=np.int64)
    m = 0
    for k in range(n):
        r = np.float64(ranges[k])
        if r == -np.inf or (np.isfinite(r) and range_min <= r <= range_max):
            beam[m] = k
            m += 1
    pts = np.empty((m, 2))
    c, s = np.cos(th), np.sin(th)
    lx, ly = x + c * mx - s * my, y + s * mx + c * my
    for i in range(m):
        k = beam[i]
        r = np.float64(ranges[k])
        if r == -np.inf:
            r = range_min
        a = th + myaw + (angle_min + inc * k)
        pts[i, 0] = lx + r * np.cos(a)
        pts[i, 1] = ly + r * np.sin(a)
    return pts, beam[:m]


def scan_points(scan: Scan, pose: tuple[float, float, float]) -> np.ndarray:
    """World-frame points ``(N, 2)`` of a scan's returns, seen from load pose ``pose``.

    Finite ranges within [range_min, range_max] are returns; ``+inf`` (REP-117: nothing hit) is
    dropped; ``-inf`` (something closer than range_min) is placed at range_min, the
    conservative reading.
    """
    return _scan_returns(*_scan_args(scan, pose))[0]


def scan_surface(
    scan: Scan, pose: tuple[float, float, float], max_gap: float
) -> tuple[np.ndarray, np.ndarray]:
    """A scan's returns (:func:`scan_points`) and the surface between them: index pairs
    (S, 2) of consecutive beams that both hit, no farther apart than ``max_gap``. The scanned
    surface is then the polyline through them, not only its sampled points."""
    return _scan_surface(*_scan_args(scan, pose), float(max_gap))


@numba.njit(cache=True)
def _scan_surface(ranges, range_min, range_max, angle_min, inc, x, y, th, mx, my, myaw, max_gap):
    """:func:`_scan_returns` and :func:`_surface_links` in one call."""
    pts, beam = _scan_returns(ranges, range_min, range_max, angle_min, inc, x, y, th, mx, my, myaw)
    return pts, _surface_links(pts, beam, max_gap)


@numba.njit(cache=True)
def _surface_links(pts, beam, max_gap):
    n = pts.shape[0]
    links = np.empty((max(n - 1, 0), 2), dtype=np.int64)
    m = 0
    g2 = max_gap * max_gap
    for i in range(n - 1):
        dx, dy = pts[i + 1, 0] - pts[i, 0], pts[i + 1, 1] - pts[i, 1]
        if beam[i + 1] - beam[i] == 1 and dx * dx + dy * dy <= g2:
            links[m, 0], links[m, 1] = i, i + 1
            m += 1
    return links[:m]


def nearest_on_polyline(
    queries: np.ndarray, points: np.ndarray, segments: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each query (Q, 2): the nearest point of ``points`` (N, 2) and of the segments
    between them (``segments``: index pairs), and its distance. A segment's point replaces the
    nearest return only when strictly nearer."""
    return _nearest_on_polyline(
        np.ascontiguousarray(queries, dtype=float),
        np.ascontiguousarray(points, dtype=float),
        np.ascontiguousarray(segments, dtype=np.int64).reshape(-1, 2),
    )


@numba.njit(cache=True)
def _nearest_on_polyline(queries, points, segments):
    nq = queries.shape[0]
    best = np.empty((nq, 2))
    dist = np.empty(nq)
    for q in range(nq):
        qx, qy = queries[q, 0], queries[q, 1]
        bd2, bx, by = np.inf, 0.0, 0.0
        for i in range(points.shape[0]):
            ex, ey = qx - points[i, 0], qy - points[i, 1]
            d2 = ex * ex + ey * ey
            if d2 < bd2:
                bd2, bx, by = d2, points[i, 0], points[i, 1]
        sd2, sx, sy = np.inf, 0.0, 0.0
        for j in range(segments.shape[0]):
            ax, ay = points[segments[j, 0], 0], points[segments[j, 0], 1]
            abx, aby = points[segments[j, 1], 0] - ax, points[segments[j, 1], 1] - ay
            length2 = max(abx * abx + aby * aby, 1e-18)
            t = ((qx - ax) * abx + (qy - ay) * aby) / length2
            t = min(max(t, 0.0), 1.0)
            px, py = ax + t * abx, ay + t * aby
            ex, ey = qx - px, qy - py
            d2 = ex * ex + ey * ey
            if d2 < sd2:
                sd2, sx, sy = d2, px, py
        if sd2 < bd2:
            bd2, bx, by = sd2, sx, sy
        best[q, 0], best[q, 1] = bx, by
        dist[q] = np.sqrt(bd2)
    return best, dist


def cluster(points: np.ndarray, tolerance: float) -> list[np.ndarray]:
    """Single-linkage clusters: points closer than ``tolerance`` (chained) share a cluster."""
    labels = cluster_labels(points, tolerance)
    return [points[labels == k] for k in range(int(labels.max()) + 1 if labels.size else 0)]


def cluster_labels(points: np.ndarray, tolerance: float) -> np.ndarray:
    """The cluster index of each point (single linkage within ``tolerance``), clusters
    numbered in the order of their first point.

    Consecutive points within ``tolerance`` are linked first (a scan's returns come in beam
    order, so these runs are most of the links); runs are then merged where any two of their
    points are within ``tolerance``, checked only for runs whose bounding boxes come that close.
    The result is exact single linkage whatever the order of the points."""
    if points.shape[0] == 0:
        return np.zeros(0, dtype=int)
    return _cluster_labels(np.ascontiguousarray(points, dtype=float), float(tolerance))


@numba.njit(cache=True)
def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True)
def _cluster_labels(points, tolerance):
    n = points.shape[0]
    t2 = tolerance * tolerance
    run = np.zeros(n, dtype=np.int64)
    for i in range(1, n):
        dx, dy = points[i, 0] - points[i - 1, 0], points[i, 1] - points[i - 1, 1]
        run[i] = run[i - 1] + (0 if dx * dx + dy * dy <= t2 else 1)
    nr = run[n - 1] + 1
    start = np.empty(nr + 1, dtype=np.int64)
    lo = np.full((nr, 2), np.inf)
    hi = np.full((nr, 2), -np.inf)
    for i in range(n):
        r = run[i]
        if i == 0 or run[i - 1] != r:
            start[r] = i
        for c in range(2):
            lo[r, c] = min(lo[r, c], points[i, c])
            hi[r, c] = max(hi[r, c], points[i, c])
    start[nr] = n
    parent = np.arange(nr)
    for i in range(nr):
        for j in range(i + 1, nr):
            gx = max(max(lo[i, 0] - hi[j, 0], lo[j, 0] - hi[i, 0]), 0.0)
            gy = max(max(lo[i, 1] - hi[j, 1], lo[j, 1] - hi[i, 1]), 0.0)
            if gx * gx + gy * gy > t2:
                continue
            ri, rj = _root(parent, i), _root(parent, j)
            if ri == rj:
                continue
            linked = False
            for p in range(start[i], start[i + 1]):
                for q in range(start[j], start[j + 1]):
                    dx, dy = points[p, 0] - points[q, 0], points[p, 1] - points[q, 1]
                    if dx * dx + dy * dy <= t2:
                        linked = True
                        break
                if linked:
                    break
            if linked:
                parent[max(ri, rj)] = min(ri, rj)
    label_of_root = np.full(nr, -1)
    labels = np.empty(n, dtype=np.int64)
    count = 0
    for r in range(nr):
        root = _root(parent, r)
        if label_of_root[root] < 0:
            label_of_root[root] = count
            count += 1
    for i in range(n):
        labels[i] = label_of_root[_root(parent, run[i])]
    return labels


@numba.njit(cache=True)
def _group(labels, seg):
    """Points grouped by cluster: the order that sorts them by label (stable), each cluster's
    start in it, and the surface links as index pairs local to their cluster, grouped alike."""
    n = labels.size
    k = labels.max() + 1
    count = np.zeros(k, dtype=np.int64)
    for i in range(n):
        count[labels[i]] += 1
    starts = np.zeros(k + 1, dtype=np.int64)
    for c in range(k):
        starts[c + 1] = starts[c] + count[c]
    fill = starts[:k].copy()
    order = np.empty(n, dtype=np.int64)
    local = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = labels[i]
        order[fill[c]] = i
        local[i] = fill[c] - starts[c]
        fill[c] += 1
    link_count = np.zeros(k, dtype=np.int64)
    for j in range(seg.shape[0]):
        link_count[labels[seg[j, 0]]] += 1
    link_starts = np.zeros(k + 1, dtype=np.int64)
    for c in range(k):
        link_starts[c + 1] = link_starts[c] + link_count[c]
    lfill = link_starts[:k].copy()
    links = np.empty((seg.shape[0], 2), dtype=np.int64)
    for j in range(seg.shape[0]):
        c = labels[seg[j, 0]]
        links[lfill[c], 0] = local[seg[j, 0]]
        links[lfill[c], 1] = local[seg[j, 1]]
        lfill[c] += 1
    return order, starts, links, link_starts


@numba.njit(cache=True)
def _nearest_smoothed(prot, points, segments, old_pos, old_vel, has_old, gain, vgain):
    """The nearest surface point of one track to each protected point, through its alpha-beta
    filter (``Perception.points``): position, velocity per step, and distance."""
    nearest, dist = _nearest_on_polyline(prot, points, segments)
    vel = np.zeros_like(nearest)
    if gain >= 1.0:
        return nearest, vel, dist, dist.min()
    if has_old:
        for q in range(prot.shape[0]):
            for c in range(2):
                predicted = old_pos[q, c] + old_vel[q, c]
                residual = nearest[q, c] - predicted
                nearest[q, c] = predicted + gain * residual
                vel[q, c] = old_vel[q, c] + vgain * residual
    for q in range(prot.shape[0]):
        dx, dy = prot[q, 0] - nearest[q, 0], prot[q, 1] - nearest[q, 1]
        dist[q] = np.sqrt(dx * dx + dy * dy)
    return nearest, vel, dist, dist.min()


@numba.njit(cache=True)
def _near_returns(points, segments, prot, reach):
    """The returns within ``reach`` of a protected point and the surface links whose two ends
    are both kept, renumbered (``activation_range_m``)."""
    n = points.shape[0]
    index = np.full(n, -1, np.int64)
    kept = 0
    for i in range(n):
        best = np.inf
        for q in range(prot.shape[0]):
            dx, dy = points[i, 0] - prot[q, 0], points[i, 1] - prot[q, 1]
            best = min(best, dx * dx + dy * dy)
        if np.sqrt(best) <= reach:
            index[i] = kept
            kept += 1
    out = np.empty((kept, 2))
    for i in range(n):
        if index[i] >= 0:
            out[index[i], 0] = points[i, 0]
            out[index[i], 1] = points[i, 1]
    links = np.empty((segments.shape[0], 2), np.int64)
    m = 0
    for k in range(segments.shape[0]):
        a, b = index[segments[k, 0]], index[segments[k, 1]]
        if a >= 0 and b >= 0:
            links[m, 0], links[m, 1] = a, b
            m += 1
    return out, links[:m]


@numba.njit(cache=True)
def _clusters(pts, seg, prot, reach, tolerance, surface):
    """The returns within ``reach`` of a protected point (all with ``reach`` < 0:
    :func:`_near_returns`), clustered (:func:`_cluster_labels`) and grouped by cluster
    (:func:`_group`): the points in cluster order, each cluster's start, the surface links
    (none unless ``surface``) local to their cluster and each cluster's first link; one call
    for :meth:`Perception.points`."""
    if reach >= 0.0 and pts.shape[0]:
        pts, seg = _near_returns(pts, seg, prot, reach)
    n = pts.shape[0]
    if n == 0:
        empty = np.zeros(1, dtype=np.int64)
        return pts, empty, np.zeros((0, 2), dtype=np.int64), empty
    labels = _cluster_labels(pts, tolerance)
    if not (surface and seg.size):
        seg = np.zeros((0, 2), dtype=np.int64)
    order, starts, links, link_starts = _group(labels, seg)
    ordered = np.empty((n, 2))
    for i in range(n):
        ordered[i, 0] = pts[order[i], 0]
        ordered[i, 1] = pts[order[i], 1]
    return ordered, starts, links, link_starts


@numba.njit(cache=True)
def _min_d2(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest squared distance between a point of ``a`` and one of ``b``."""
    best = np.inf
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            dx, dy = a[i, 0] - b[j, 0], a[i, 1] - b[j, 1]
            best = min(best, dx * dx + dy * dy)
    return best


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
                d2 = _min_d2(c, t.points)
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


@dataclass(frozen=True, slots=True)
class ObstaclePoints:
    """:class:`ObstaclePoint` rows as arrays: ``track`` (K,), ``point`` (K,), ``position``
    (K, 2) in the world frame, ``distance`` (K,)."""

    track: np.ndarray
    point: np.ndarray
    position: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return self.track.size

    def as_list(self) -> list[ObstaclePoint]:
        return [
            ObstaclePoint(int(t), int(k), self.position[i], float(d))
            for i, (t, k, d) in enumerate(
                zip(self.track.tolist(), self.point.tolist(), self.distance.tolist(), strict=True)
            )
        ]


@functools.lru_cache(maxsize=256)
def _point_indices(points: int, tracks: int) -> np.ndarray:
    """0..points-1 once per track (cached, read-only)."""
    out = np.tile(np.arange(points), tracks)
    out.flags.writeable = False
    return out


_NO_POINTS = ObstaclePoints(
    np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0)
)


class Perception:
    """One agent's obstacle perception: its scans only, its own load-pose estimate."""

    def __init__(self, config: PerceptionConfig, protected_points) -> None:
        self.config = config
        self.protected = np.asarray(protected_points, dtype=float)
        self.tracker = ObstacleTracker(config)
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self._smoothed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._held: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}

    def update(self, state: LoadState, scans: tuple[Scan, ...]) -> list[ObstaclePoint]:
        """:meth:`points` as a list of :class:`ObstaclePoint`."""
        return self.points(state, scans).as_list()

    def points(self, state: LoadState, scans: tuple[Scan, ...]) -> ObstaclePoints:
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
            held = self._held.get(scan.frame_id)
            if (
                scan.ranges.size == 0
                and held is not None
                and held[2] < self.config.dropout_hold_steps
            ):
                pts, seg = held[0], held[1]
                self._held[scan.frame_id] = (pts, seg, held[2] + 1)
            else:
                pts, seg = scan_surface(scan, pose, self.config.cluster_tolerance_m)
                if scan.ranges.size:
                    self._held[scan.frame_id] = (pts, seg, 0)
            parts.append(pts)
            links.append(seg + offset)
            offset += pts.shape[0]
        if not parts:
            pts, seg = np.zeros((0, 2)), np.zeros((0, 2), dtype=int)
        else:
            pts = np.concatenate(parts) if len(parts) > 1 else parts[0]
            seg = np.concatenate(links) if len(links) > 1 else links[0]
        c, s = math.cos(state.theta), math.sin(state.theta)
        prot = self.protected @ np.array([[c, s], [-s, c]]) + np.array([state.x, state.y])
        reach = self.config.activation_range_m
        ordered, starts, links, link_starts = _clusters(
            np.ascontiguousarray(pts, float),
            np.ascontiguousarray(seg, np.int64).reshape(-1, 2),
            prot,
            -1.0 if reach is None else float(reach),
            float(self.config.cluster_tolerance_m),
            surface,
        )
        if ordered.shape[0] == 0:
            self.tracker.update([], [])
            self._smoothed = {}
            return _NO_POINTS
        bounds = starts.tolist()
        link_bounds = link_starts.tolist()
        clusters = [ordered[bounds[i] : bounds[i + 1]] for i in range(len(bounds) - 1)]
        per_cluster = [links[link_bounds[i] : link_bounds[i + 1]] for i in range(len(bounds) - 1)]
        tracks = self.tracker.update(clusters, per_cluster)
        gain, vgain = self.config.point_smoothing, self.config.point_velocity_gain
        smoothed = {}
        found = []
        for t in tracks:
            old = self._smoothed.get(t.id) if gain < 1.0 else None
            nearest, vel, dist, dmin = _nearest_smoothed(
                prot,
                t.points,
                t.segments,
                old[0] if old is not None else prot,
                old[1] if old is not None else prot,
                old is not None,
                gain,
                vgain,
            )
            if gain < 1.0:
                smoothed[t.id] = (nearest, vel)
            found.append((dmin, t.id, nearest, dist))
        self._smoothed = smoothed
        found.sort(key=lambda x: x[0])
        kept = found[: self.config.max_obstacles]
        if not kept:
            return _NO_POINTS
        n = self.protected.shape[0]
        return ObstaclePoints(
            np.array([t for _, t, _, _ in kept], np.int64).repeat(n),
            _point_indices(n, len(kept)),
            np.concatenate([p for _, _, p, _ in kept]),
            np.concatenate([d for _, _, _, d in kept]),
        )
