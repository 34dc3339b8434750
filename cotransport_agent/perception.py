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
    pts, links, _ = _scan_surface(*_scan_args(scan, pose), float(max_gap))
    return pts, links


@numba.njit(cache=True)
def _scan_surface(ranges, range_min, range_max, angle_min, inc, x, y, th, mx, my, myaw, max_gap):
    """:func:`_scan_returns` and :func:`_surface_links` in one call, and the silhouette
    ends of the surface (:func:`_silhouette_ends`)."""
    pts, beam = _scan_returns(ranges, range_min, range_max, angle_min, inc, x, y, th, mx, my, myaw)
    links = _surface_links(pts, beam, max_gap)
    return pts, links, _silhouette_ends(ranges, range_max, pts, beam, links, max_gap)


@numba.njit(cache=True)
def _in_view(points, keep, ranges, range_max, angle_min, inc, x, y, th, mx, my, myaw):
    """Clear ``keep[i]`` for each point (world) a beam of this scan points at within range
    (the beam nearest to its bearing, whose reading is a return or +inf: the scan shows what
    is there now); a point outside the field of view, beyond ``range_max`` or on a beam with
    no valid reading (NaN, -inf) keeps its flag."""
    n = ranges.size
    if n == 0:
        return
    c, s = np.cos(th), np.sin(th)
    lx, ly = x + c * mx - s * my, y + s * mx + c * my
    yaw = th + myaw
    two_pi = 2.0 * np.pi
    for i in range(points.shape[0]):
        if not keep[i]:
            continue
        dx, dy = points[i, 0] - lx, points[i, 1] - ly
        if dx * dx + dy * dy >= range_max * range_max:
            continue
        a = np.arctan2(dy, dx) - yaw - angle_min
        a -= two_pi * np.floor(a / two_pi)  # the bearing from angle_min, in [0, 2 pi)
        k = int(np.floor(a / inc + 0.5))
        if k >= n:
            continue
        r = np.float64(ranges[k])
        if np.isnan(r) or r == -np.inf:
            continue
        keep[i] = False


@numba.njit(cache=True)
def _spaced(points, memory, spacing):
    """The rows of ``points`` at least ``spacing`` from every row of ``memory`` and from each
    other (greedy, in order)."""
    out = np.empty_like(points)
    count = 0
    s2 = spacing * spacing
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        near = False
        for j in range(memory.shape[0]):
            dx, dy = px - memory[j, 0], py - memory[j, 1]
            if dx * dx + dy * dy < s2:
                near = True
                break
        if not near:
            for j in range(count):
                dx, dy = px - out[j, 0], py - out[j, 1]
                if dx * dx + dy * dy < s2:
                    near = True
                    break
        if not near:
            out[count, 0], out[count, 1] = px, py
            count += 1
    return out[:count]


@numba.njit(cache=True)
def _silhouette_ends(ranges, range_max, pts, beam, links, tol):
    """The ends of the scanned surface's chains where the obstacle's outline ends: the next
    beam beyond the chain's end saw nothing (+inf) or something farther away (by more than
    ``tol``), and the end is well within range (a chain cut by the range, the field of view
    or a nearer obstacle is not an outline's end). Such an end moves with the obstacle along
    its face, which the face itself cannot show. Rows (E, 5): the end return (world), the
    unit tangent of its face pointing out of the chain, and the spacing of the returns there
    (how far the outline may extend beyond the end return)."""
    n = pts.shape[0]
    nb = ranges.size
    out = np.zeros((2 * links.shape[0] + 1, 5))
    count = 0
    starts = np.zeros(n, dtype=np.bool_)
    ends = np.zeros(n, dtype=np.bool_)
    has_in = np.zeros(n, dtype=np.bool_)
    has_out = np.zeros(n, dtype=np.bool_)
    for j in range(links.shape[0]):
        has_out[links[j, 0]] = True
        has_in[links[j, 1]] = True
    for i in range(n):
        starts[i] = has_out[i] and not has_in[i]
        ends[i] = has_in[i] and not has_out[i]
    for i in range(n):
        if not (starts[i] or ends[i]):
            continue
        k = beam[i]
        r = np.float64(ranges[k])
        if not (np.isfinite(r) and r < 0.9 * range_max):
            continue
        nk = k - 1 if starts[i] else k + 1
        if nk < 0 or nk >= nb:
            continue
        rn = np.float64(ranges[nk])
        if not (rn == np.inf or (np.isfinite(rn) and rn > r + tol)):
            continue
        other = i + 1 if starts[i] else i - 1
        ox, oy = pts[i, 0] - pts[other, 0], pts[i, 1] - pts[other, 1]
        gap = np.sqrt(ox * ox + oy * oy)
        if gap < 1e-9:
            continue
        out[count, 0], out[count, 1] = pts[i, 0], pts[i, 1]
        out[count, 2], out[count, 3] = ox / gap, oy / gap
        out[count, 4] = gap
        count += 1
    return out[:count]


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


@numba.njit(cache=True)
def _nearest_surface(queries, points, segments):
    """:func:`_nearest_on_polyline`, and for each query the unit tangent of the segment its
    nearest point lies inside (zero where that point is a return: a vertex of the surface)."""
    best, dist = _nearest_on_polyline(queries, points, segments)
    tangent = np.zeros_like(best)
    for q in range(queries.shape[0]):
        for j in range(segments.shape[0]):
            ax, ay = points[segments[j, 0], 0], points[segments[j, 0], 1]
            bx, by = points[segments[j, 1], 0], points[segments[j, 1], 1]
            abx, aby = bx - ax, by - ay
            length = np.sqrt(abx * abx + aby * aby)
            if length < 1e-9:
                continue
            t = ((best[q, 0] - ax) * abx + (best[q, 1] - ay) * aby) / (length * length)
            if t <= 1e-9 or t >= 1.0 - 1e-9:
                continue
            cross = (best[q, 0] - ax) * aby - (best[q, 1] - ay) * abx
            if abs(cross) <= 1e-9 * length:
                tangent[q, 0], tangent[q, 1] = abx / length, aby / length
                break
    return best, dist, tangent


@numba.njit(cache=True)
def _edge_distance(ax, ay, ex, ey, px, py):
    """Distance of point p from the segment a -> a + e."""
    t = min(max(((px - ax) * ex + (py - ay) * ey) / max(ex * ex + ey * ey, 1e-18), 0.0), 1.0)
    return np.hypot(px - (ax + t * ex), py - (ay + t * ey))


@numba.njit(cache=True)
def _track_rows(
    center,
    theta,
    vel,
    omega,
    verts,
    nv,
    edges,
    points,
    segments,
    old,
    has_old,
    gain,
    beta,
    dt,
    vm,
    jump,
):
    """The barrier rows of one track (``Perception.points``): a row per body vertex (the
    nearest point of the track's scanned surface to it) then a row per body edge (the track's
    return nearest to the edge, and the edge's point nearest to that return), each obstacle
    point through an alpha-beta filter (gains ``gain``, ``beta``) whose prediction moves it
    as the geometry says it moves (the track's velocity ``vm``; a point on a face also slides
    along the face with the vertex) plus the correction the filter has learnt (what that
    model misses: a mis-estimated obstacle velocity, a point sliding round a corner). A
    measurement that puts the obstacle nearer to the load than the prediction by more than
    ``jump`` (three range noises: a real change, a new face or corner) is taken as it is,
    danger is never delayed; any other is filtered (the scans' jitter, the beams sliding over
    an obstacle's end, is not passed on as force chatter). ``old`` (R, 4) is each row's
    filter state from the last step: point (world) and correction velocity.

    Returns the body point (load frame), the obstacle point (world), the obstacle face's unit
    tangent (world; zero unless the point slides on a face), the body edge's unit tangent
    (load frame; zero unless the body point slides on the edge), the distance, and the filter
    state (R, 4), per row."""
    c, s = np.cos(theta), np.sin(theta)
    ne = edges.shape[0]
    rows = nv + ne
    body = np.zeros((rows, 2))
    pos = np.zeros((rows, 2))
    otan = np.zeros((rows, 2))
    btan = np.zeros((rows, 2))
    dist = np.zeros(rows)
    state = np.zeros((rows, 4))
    world = np.empty((nv, 2))
    for i in range(nv):
        world[i, 0] = center[0] + c * verts[i, 0] - s * verts[i, 1]
        world[i, 1] = center[1] + s * verts[i, 0] + c * verts[i, 1]
    near, _, tang = _nearest_surface(world, points, segments)
    for i in range(nv):
        body[i, 0], body[i, 1] = verts[i, 0], verts[i, 1]
        otan[i, 0], otan[i, 1] = tang[i, 0], tang[i, 1]
        px, py = near[i, 0], near[i, 1]
        cvx, cvy = 0.0, 0.0
        if has_old and gain < 1.0:
            rx, ry = world[i, 0] - center[0], world[i, 1] - center[1]
            wx, wy = vel[0] - omega * ry - vm[0], vel[1] + omega * rx - vm[1]
            slide = wx * tang[i, 0] + wy * tang[i, 1]
            cvx, cvy = old[i, 2], old[i, 3]
            qx = old[i, 0] + dt * (vm[0] + slide * tang[i, 0] + cvx)
            qy = old[i, 1] + dt * (vm[1] + slide * tang[i, 1] + cvy)
            if (
                np.hypot(world[i, 0] - px, world[i, 1] - py)
                > np.hypot(world[i, 0] - qx, world[i, 1] - qy) - jump
            ):
                resx, resy = px - qx, py - qy
                px, py = qx + gain * resx, qy + gain * resy
                cvx, cvy = cvx + beta / dt * resx, cvy + beta / dt * resy
            else:
                cvx, cvy = 0.0, 0.0
        pos[i, 0], pos[i, 1] = px, py
        state[i, 0], state[i, 1], state[i, 2], state[i, 3] = px, py, cvx, cvy
        dist[i] = np.hypot(world[i, 0] - px, world[i, 1] - py)
    for e in range(ne):
        ia, ib = edges[e, 0], edges[e, 1]
        ax, ay = world[ia, 0], world[ia, 1]
        ex, ey = world[ib, 0] - ax, world[ib, 1] - ay
        length2 = max(ex * ex + ey * ey, 1e-18)
        bestd, bx, by = np.inf, 0.0, 0.0
        for k in range(points.shape[0]):
            t = ((points[k, 0] - ax) * ex + (points[k, 1] - ay) * ey) / length2
            t = min(max(t, 0.0), 1.0)
            dx, dy = points[k, 0] - (ax + t * ex), points[k, 1] - (ay + t * ey)
            d2 = dx * dx + dy * dy
            if d2 < bestd:
                bestd, bx, by = d2, points[k, 0], points[k, 1]
        row = nv + e
        cvx, cvy = 0.0, 0.0
        if has_old and gain < 1.0:
            cvx, cvy = old[row, 2], old[row, 3]
            qx, qy = old[row, 0] + dt * (vm[0] + cvx), old[row, 1] + dt * (vm[1] + cvy)
            if (
                _edge_distance(ax, ay, ex, ey, bx, by)
                > _edge_distance(ax, ay, ex, ey, qx, qy) - jump
            ):
                resx, resy = bx - qx, by - qy
                bx, by = qx + gain * resx, qy + gain * resy
                cvx, cvy = cvx + beta / dt * resx, cvy + beta / dt * resy
            else:
                cvx, cvy = 0.0, 0.0
        pos[row, 0], pos[row, 1] = bx, by
        state[row, 0], state[row, 1], state[row, 2], state[row, 3] = bx, by, cvx, cvy
        t = min(max(((bx - ax) * ex + (by - ay) * ey) / length2, 0.0), 1.0)
        ux, uy = verts[ib, 0] - verts[ia, 0], verts[ib, 1] - verts[ia, 1]
        body[row, 0], body[row, 1] = verts[ia, 0] + t * ux, verts[ia, 1] + t * uy
        if 0.0 < t < 1.0:
            ul = np.sqrt(ux * ux + uy * uy)
            btan[row, 0], btan[row, 1] = ux / ul, uy / ul
        wx = center[0] + c * body[row, 0] - s * body[row, 1]
        wy = center[1] + s * body[row, 0] + c * body[row, 1]
        dist[row] = np.hypot(wx - bx, wy - by)
    return body, pos, otan, btan, dist, state


@numba.njit(cache=True)
def _pieces(points, segments, tol):
    """Split-and-merge of a scanned surface: each chain of consecutive links (a run of
    returns in beam order) is split at the return farthest from the chord of its piece
    while that return lies farther than ``tol`` from it. Rows (P, 3): first return, last
    return, chain number; consecutive pieces of a chain share their split return. Pieces come
    in chain order, and in order along each chain."""
    n = segments.shape[0]
    out = np.zeros((max(2 * n, 1), 3), dtype=np.int64)
    count = 0
    stack = np.zeros((2 * n + 2, 2), dtype=np.int64)
    j = 0
    chain = 0
    while j < n:
        start = segments[j, 0]
        while j + 1 < n and segments[j + 1, 0] == segments[j, 1]:
            j += 1
        end = segments[j, 1]
        j += 1
        stack[0, 0], stack[0, 1] = start, end
        top = 1
        while top > 0:  # depth first, the right half pushed first: pieces come out in order
            top -= 1
            lo, hi = stack[top, 0], stack[top, 1]
            ax, ay = points[lo, 0], points[lo, 1]
            ex, ey = points[hi, 0] - ax, points[hi, 1] - ay
            length = np.sqrt(ex * ex + ey * ey)
            worst, at = 0.0, -1
            if length > 1e-12:
                for i in range(lo + 1, hi):
                    dev = abs((points[i, 0] - ax) * ey - (points[i, 1] - ay) * ex) / length
                    if dev > worst:
                        worst, at = dev, i
            if worst > tol and lo < at < hi:
                stack[top, 0], stack[top, 1] = at, hi
                stack[top + 1, 0], stack[top + 1, 1] = lo, at
                top += 2
                continue
            out[count, 0], out[count, 1], out[count, 2] = lo, hi, chain
            count += 1
        chain += 1
    return out[:count]


@numba.njit(cache=True)
def _line_of(points, lo, hi):
    """Total-least-squares line through returns lo..hi: centre, unit tangent (oriented from
    lo to hi) and sum of the squared spread along it."""
    m = hi - lo + 1
    cx, cy = 0.0, 0.0
    for i in range(lo, hi + 1):
        cx += points[i, 0]
        cy += points[i, 1]
    cx, cy = cx / m, cy / m
    sxx, sxy, syy = 0.0, 0.0, 0.0
    for i in range(lo, hi + 1):
        dx, dy = points[i, 0] - cx, points[i, 1] - cy
        sxx += dx * dx
        sxy += dx * dy
        syy += dy * dy
    ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    tx, ty = np.cos(ang), np.sin(ang)
    if (points[hi, 0] - points[lo, 0]) * tx + (points[hi, 1] - points[lo, 1]) * ty < 0.0:
        tx, ty = -tx, -ty
    spread = 0.0
    for i in range(lo, hi + 1):
        sv = (points[i, 0] - cx) * tx + (points[i, 1] - cy) * ty
        spread += sv * sv
    return cx, cy, tx, ty, spread


@numba.njit(cache=True)
def _fit_lines(points, segments, tol, min_length):
    """The straight faces of a scanned surface (:func:`_pieces`), each piece of four
    returns or more, at least about ``min_length`` long (a spread of its returns along it
    like that of returns spaced evenly over ``min_length``), with its total-least-squares
    line. Rows (L, 7): centre (2), unit tangent
    (2), the extent [s_min, s_max] of its returns along it, and the variance of its
    direction per unit range variance, 1 / sum (s_i - s_mean)^2 (the slope's of a line fit).
    Fitted over many returns, a face's normal is accurate where a single link's is noise."""
    pieces = _pieces(points, segments, tol)
    out = np.zeros((max(pieces.shape[0], 1), 7))
    count = 0
    for k in range(pieces.shape[0]):
        lo, hi = pieces[k, 0], pieces[k, 1]
        if hi - lo + 1 < 4:
            continue
        cx, cy, tx, ty, spread = _line_of(points, lo, hi)
        if spread <= 1e-12 or spread < (hi - lo + 1) * min_length**2 / 12.0:
            continue
        smin, smax = np.inf, -np.inf
        for i in range(lo, hi + 1):
            sv = (points[i, 0] - cx) * tx + (points[i, 1] - cy) * ty
            smin, smax = min(smin, sv), max(smax, sv)
        out[count, 0], out[count, 1], out[count, 2], out[count, 3] = cx, cy, tx, ty
        out[count, 4], out[count, 5], out[count, 6] = smin, smax, 1.0 / spread
        count += 1
    return out[:count]


@numba.njit(cache=True)
def _refit(points, lo, hi, fused, band):
    """The line of returns lo..hi (total least squares; the chord of two returns), refitted
    with the fused returns of earlier scans (``fused``) that lie within ``band`` of it and
    within a spacing of its extent: centre, unit tangent (oriented lo -> hi) and the extent
    [s_lo, s_hi] of every return it holds along it."""
    if hi - lo + 1 >= 3:
        cx, cy, tx, ty, _ = _line_of(points, lo, hi)
    else:
        cx, cy = 0.5 * (points[lo, 0] + points[hi, 0]), 0.5 * (points[lo, 1] + points[hi, 1])
        ex, ey = points[hi, 0] - points[lo, 0], points[hi, 1] - points[lo, 1]
        length = max(np.sqrt(ex * ex + ey * ey), 1e-12)
        tx, ty = ex / length, ey / length
    s_lo = (points[lo, 0] - cx) * tx + (points[lo, 1] - cy) * ty
    s_hi = (points[hi, 0] - cx) * tx + (points[hi, 1] - cy) * ty
    if fused.shape[0] == 0:
        return cx, cy, tx, ty, s_lo, s_hi
    reach = (s_hi - s_lo) / max(hi - lo, 1)
    sx, sy, m = 0.0, 0.0, 0
    for i in range(lo, hi + 1):
        sx += points[i, 0]
        sy += points[i, 1]
        m += 1
    keep = np.zeros(fused.shape[0], dtype=np.bool_)
    for i in range(fused.shape[0]):
        dx, dy = fused[i, 0] - cx, fused[i, 1] - cy
        along = dx * tx + dy * ty
        if abs(-dx * ty + dy * tx) <= band and s_lo - reach <= along <= s_hi + reach:
            keep[i] = True
            sx += fused[i, 0]
            sy += fused[i, 1]
            m += 1
    if m == hi - lo + 1:
        return cx, cy, tx, ty, s_lo, s_hi
    mx, my = sx / m, sy / m
    sxx, sxy, syy = 0.0, 0.0, 0.0
    for i in range(lo, hi + 1):
        dx, dy = points[i, 0] - mx, points[i, 1] - my
        sxx += dx * dx
        sxy += dx * dy
        syy += dy * dy
    for i in range(fused.shape[0]):
        if keep[i]:
            dx, dy = fused[i, 0] - mx, fused[i, 1] - my
            sxx += dx * dx
            sxy += dx * dy
            syy += dy * dy
    ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    nx, ny = np.cos(ang), np.sin(ang)
    if nx * tx + ny * ty < 0.0:
        nx, ny = -nx, -ny
    lo_s, hi_s = np.inf, -np.inf
    for i in range(lo, hi + 1):
        sv = (points[i, 0] - mx) * nx + (points[i, 1] - my) * ny
        lo_s, hi_s = min(lo_s, sv), max(hi_s, sv)
    for i in range(fused.shape[0]):
        if keep[i]:
            sv = (fused[i, 0] - mx) * nx + (fused[i, 1] - my) * ny
            lo_s, hi_s = min(lo_s, sv), max(hi_s, sv)
    return mx, my, nx, ny, lo_s, hi_s


@numba.njit(cache=True)
def _faces(points, segments, tol, fused, band):
    """The obstacle's outline as its scans show it (beyond the paper): each chain of the
    current scan's returns split into straight pieces (:func:`_pieces`), each piece replaced
    by its line refitted with the track's fused returns of the last scans (``fused``, moved
    with the track; :func:`_refit`), consecutive lines meeting at their intersection (the
    corner the beams straddle; the shared return where the lines are nearly parallel or meet
    far from it), and each chain's ends at the farthest return along its line, extended by
    half the spacing of the returns there (a return stands for the surface up to half-way to
    the next beam, which saw nothing). A return with no link stays a point. Returns the
    outline's vertices (V, 2) and its links (S, 2): the polyline whose nearest point and
    vertices the barriers use. It averages the laser's noise over each face and over time
    and keeps corners sharp, where the polyline through one scan's returns cuts every corner
    by up to a beam spacing and jumps as the beams slide over the obstacle."""
    n = points.shape[0]
    pieces = _pieces(points, segments, tol)
    npc = pieces.shape[0]
    verts = np.zeros((npc + n + 2, 2))
    links = np.zeros((npc + n + 2, 2), dtype=np.int64)
    nv, nl = 0, 0
    linked = np.zeros(n, dtype=np.bool_)
    for j in range(segments.shape[0]):
        linked[segments[j, 0]] = True
        linked[segments[j, 1]] = True
    k = 0
    while k < npc:
        chain = pieces[k, 2]
        first = k
        while k + 1 < npc and pieces[k + 1, 2] == chain:
            k += 1
        last = k
        k += 1
        m = last - first + 1
        lines = np.zeros((m, 6))
        for q in range(first, last + 1):
            cx, cy, tx, ty, s_lo, s_hi = _refit(points, pieces[q, 0], pieces[q, 1], fused, band)
            lines[q - first] = (cx, cy, tx, ty, s_lo, s_hi)
        # the chain's start, half a spacing before its farthest return
        lo = pieces[first, 0]
        cx, cy, tx, ty, s_lo = lines[0, 0], lines[0, 1], lines[0, 2], lines[0, 3], lines[0, 4]
        half = 0.5 * np.hypot(points[lo + 1, 0] - points[lo, 0], points[lo + 1, 1] - points[lo, 1])
        verts[nv, 0], verts[nv, 1] = cx + (s_lo - half) * tx, cy + (s_lo - half) * ty
        nv += 1
        for q in range(m - 1):
            a, b = lines[q], lines[q + 1]
            shared = pieces[first + q, 1]
            sx, sy = points[shared, 0], points[shared, 1]
            cross = a[2] * b[3] - a[3] * b[2]
            px, py = sx, sy
            if abs(cross) > 0.17:  # more than about 10 degrees between the faces
                dx, dy = b[0] - a[0], b[1] - a[1]
                s_a = (dx * b[3] - dy * b[2]) / cross
                ix, iy = a[0] + s_a * a[2], a[1] + s_a * a[3]
                spacing = np.hypot(
                    points[shared, 0] - points[shared - 1, 0],
                    points[shared, 1] - points[shared - 1, 1],
                ) + np.hypot(
                    points[shared + 1, 0] - points[shared, 0],
                    points[shared + 1, 1] - points[shared, 1],
                )
                if np.hypot(ix - sx, iy - sy) <= spacing:
                    px, py = ix, iy
            verts[nv, 0], verts[nv, 1] = px, py
            links[nl, 0], links[nl, 1] = nv - 1, nv
            nv += 1
            nl += 1
        hi = pieces[last, 1]
        cx, cy, tx, ty, s_hi = (
            lines[m - 1, 0],
            lines[m - 1, 1],
            lines[m - 1, 2],
            lines[m - 1, 3],
            lines[m - 1, 5],
        )
        half = 0.5 * np.hypot(points[hi, 0] - points[hi - 1, 0], points[hi, 1] - points[hi - 1, 1])
        verts[nv, 0], verts[nv, 1] = cx + (s_hi + half) * tx, cy + (s_hi + half) * ty
        links[nl, 0], links[nl, 1] = nv - 1, nv
        nv += 1
        nl += 1
    for i in range(n):
        if not linked[i]:
            verts[nv, 0], verts[nv, 1] = points[i, 0], points[i, 1]
            nv += 1
    return verts[:nv], links[:nl]


@numba.njit(cache=True)
def _ends_of(points, ends):
    """The silhouette ends (rows of :func:`_silhouette_ends`) that are returns of ``points``."""
    keep = np.zeros(ends.shape[0], dtype=np.bool_)
    count = 0
    for e in range(ends.shape[0]):
        for i in range(points.shape[0]):
            if points[i, 0] == ends[e, 0] and points[i, 1] == ends[e, 1]:
                keep[e] = True
                count += 1
                break
    out = np.empty((count, 5))
    j = 0
    for e in range(ends.shape[0]):
        if keep[e]:
            out[j] = ends[e]
            j += 1
    return out


@numba.njit(cache=True)
def _registration(points, lines, ends, key_ends, offset, gate, end_gate, range_var, max_gap):
    """Point-to-line registration of a track's returns against its keyframe's faces
    (:func:`_fit_lines`) shifted by ``offset``: the information Lambda = sum n n^T / var and
    eta = sum n r / var (r = n . (p - q), the residual along the face's normal n) of the
    translation still to apply, over the returns that fall inside a face's extent within
    ``gate`` of it (:func:`_face_information`), plus its silhouette ends'
    (:func:`_end_information`); the count of returns used; and the ends' part of Lambda
    (which :func:`_motion_update` needs apart)."""
    lam, eta, count = _face_information(points, lines, offset, gate, range_var)
    lam_end, eta_end = _end_information(ends, key_ends, offset, end_gate, range_var, max_gap)
    return lam + lam_end, eta + eta_end, count, lam_end


@numba.njit(cache=True)
def _end_information(ends, key_ends, offset, end_gate, range_var, max_gap):
    """The information (Lambda, eta) of a track's silhouette ends (:func:`_registration`). A
    face's tangential shift is unobservable from it, but not from where its outline ends:
    each silhouette end of the current scan (``ends``) is compared along its face with the
    keyframe's end (``key_ends``) pointing the same way nearest to it, within ``end_gate``
    (the faces' information pins the offset along their normals only, so along a face the
    prediction may be off by more than a face's gate). Where an end lies between two beams is
    a quantisation whose error drifts as the beams slide along the face (not white noise), so
    its variance is taken as (g^2 + g_key^2) / 3, four times a uniform quantisation's, and an
    end whose returns are more than ``max_gap`` apart (far away) is not used."""
    lam = np.zeros((2, 2))
    eta = np.zeros(2)
    for e in range(ends.shape[0]):
        if ends[e, 4] > max_gap:
            continue
        px, py = ends[e, 0] - offset[0], ends[e, 1] - offset[1]
        tx, ty = ends[e, 2], ends[e, 3]
        best, res, var = end_gate, 0.0, 0.0
        for j in range(key_ends.shape[0]):
            if tx * key_ends[j, 2] + ty * key_ends[j, 3] < 0.95 or key_ends[j, 4] > max_gap:
                continue
            dx, dy = px - key_ends[j, 0], py - key_ends[j, 1]
            if np.hypot(dx, dy) < best:
                best = np.hypot(dx, dy)
                res = dx * tx + dy * ty
                var = (ends[e, 4] ** 2 + key_ends[j, 4] ** 2) / 3.0 + 2.0 * range_var
        if best < end_gate:
            lam[0, 0] += tx * tx / var
            lam[0, 1] += tx * ty / var
            lam[1, 0] += tx * ty / var
            lam[1, 1] += ty * ty / var
            eta[0] += tx * res / var
            eta[1] += ty * res / var
    return lam, eta


@numba.njit(cache=True)
def _face_information(points, lines, offset, gate, range_var):
    """The faces' part of :func:`_registration`: each return's residual along the normal of
    the keyframe face it falls on. Its variance is the return's and the face's range noise
    (2 ``range_var``) plus the face's direction error times the return's distance s from the
    face's centre, s^2 range_var / sum (s_i - s_mean)^2: a face seen through few returns, or
    a return far along it, weighs less (the points slide along a face as the load moves, and
    a tilted face would turn that slide into motion)."""
    lam = np.zeros((2, 2))
    eta = np.zeros(2)
    count = 0
    for i in range(points.shape[0]):
        px, py = points[i, 0] - offset[0], points[i, 1] - offset[1]
        best, nx, ny, res, var = gate, 0.0, 0.0, 0.0, 0.0
        for j in range(lines.shape[0]):
            tx, ty = lines[j, 2], lines[j, 3]
            dx, dy = px - lines[j, 0], py - lines[j, 1]
            along = dx * tx + dy * ty
            if along < lines[j, 4] or along > lines[j, 5]:
                continue
            off = -dx * ty + dy * tx
            if abs(off) < best:
                best, nx, ny, res = abs(off), -ty, tx, off
                var = range_var * (2.0 + along * along * lines[j, 6])
        if best < gate:
            lam[0, 0] += nx * nx / var
            lam[0, 1] += nx * ny / var
            lam[1, 0] += nx * ny / var
            lam[1, 1] += ny * ny / var
            eta[0] += nx * res / var
            eta[1] += ny * res / var
            count += 1
    return lam, eta, count


@numba.njit(cache=True)
def _motion_update(x, p, lam, eta, dt, accel_var, speed_time, min_ratio, moving, lam_end):
    """One step of a track's Kalman filter over x = [offset (2), velocity (2)]: the velocity
    a random walk driven by white acceleration of spectral density ``accel_var`` that reverts
    to rest with time constant ``speed_time`` (an Ornstein-Uhlenbeck process: most obstacles
    stand still, and a velocity nothing observes any more fades) unless the track is
    believed to move (``moving`` in [0, 1] slows the reversion down to none: a moving
    obstacle keeps its velocity where its faces stop showing it), the offset its integral;
    then an update with the registration's information (Lambda, eta) along each direction it
    observes
    (:func:`_observed` of the faces' part, ``lam - lam_end``; a direction the silhouette ends'
    information ``lam_end`` covers is observed whatever its ratio to the faces'). A direction
    it does not observe keeps its prediction: the gain is projected onto the observed
    directions (and the covariance updated in Joseph form, which holds for any gain), so that
    noise on nearly parallel faces' normals cannot leak into the unobserved motion along
    them."""
    phi = np.exp(-dt * (1.0 - moving) / speed_time)
    qv = accel_var * dt
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    f[2, 2] = f[3, 3] = phi
    q = np.zeros((4, 4))
    for k in range(2):
        q[k, k] = qv * dt * dt / 3.0
        q[k, 2 + k] = q[2 + k, k] = qv * dt / 2.0
        q[2 + k, 2 + k] = qv
    x = f @ x
    p = f @ p @ f.T + q
    dirs, count = _observed(lam - lam_end, min_ratio)
    if count == 0:
        dirs, count = _observed(lam, min_ratio)
    elif count == 1:
        wx, wy = dirs[1, 0], dirs[1, 1]  # the faces' weak direction
        along = wx * (lam_end[0, 0] * wx + lam_end[0, 1] * wy) + wy * (
            lam_end[1, 0] * wx + lam_end[1, 1] * wy
        )
        if along > END_INFO_MIN:
            count = 2  # an outline's end shows the motion along the face
    for j in range(count):
        nx, ny = dirs[j, 0], dirs[j, 1]
        weight = nx * (lam[0, 0] * nx + lam[0, 1] * ny) + ny * (lam[1, 0] * nx + lam[1, 1] * ny)
        if weight <= 1e-12:
            continue
        z = (nx * eta[0] + ny * eta[1]) / weight  # the offset still to apply along n
        r = 1.0 / weight
        h = np.zeros(4)
        h[0], h[1] = nx, ny
        ph = p @ h
        s = h @ ph + r
        k = ph / s
        # only the observed components of the offset and the velocity are corrected
        proj = np.zeros((4, 4))
        proj[0, 0], proj[0, 1], proj[1, 0], proj[1, 1] = nx * nx, nx * ny, nx * ny, ny * ny
        proj[2:, 2:] = proj[:2, :2]
        if count == 2:
            proj = np.eye(4)
        k = proj @ k
        x = x + k * z
        ikh = np.eye(4) - np.outer(k, h)
        p = ikh @ p @ ikh.T + r * np.outer(k, k)
    return x, 0.5 * (p + p.T)


END_INFO_MIN = 1.0
"""Least information (1/m^2: a position std of 1 m) a silhouette end must give along a face
for :func:`_motion_update` to take that direction as observed."""


@numba.njit(cache=True)
def _observed(lam, min_ratio):
    """The unit directions the registration's information ``lam`` observes: both eigenvectors
    where the faces seen span the plane (a box's corner, a post), only the strong one where
    they are nearly parallel (a wall: the weak direction's information, below ``min_ratio``
    of the strong one's, comes from the noise on the scanned faces' normals)."""
    a, b, d = lam[0, 0], lam[0, 1], lam[1, 1]
    out = np.zeros((2, 2))
    tr = a + d
    if tr <= 1e-12:
        return out, 0
    disc = np.sqrt(max(0.25 * (a - d) ** 2 + b * b, 0.0))
    big, small = 0.5 * tr + disc, 0.5 * tr - disc
    if abs(b) > 1e-15:
        vx, vy = big - d, b
    elif a >= d:
        vx, vy = 1.0, 0.0
    else:
        vx, vy = 0.0, 1.0
    nrm = np.sqrt(vx * vx + vy * vy)
    out[0, 0], out[0, 1] = vx / nrm, vy / nrm
    out[1, 0], out[1, 1] = -vy / nrm, vx / nrm
    return out, 2 if small >= min_ratio * big else 1


@numba.njit(cache=True)
def _rekeyed(x, p, range_var):
    """A filter's state at a new keyframe: the offset since it zero (known to the range
    noise), the velocity and its covariance kept."""
    q = np.zeros((4, 4))
    q[0, 0] = q[1, 1] = range_var
    q[2:, 2:] = p[2:, 2:]
    out = np.zeros(4)
    out[2:] = x[2:]
    return out, q


@numba.njit(cache=True)
def _motion_step(
    points, segments, ends, key_lines, key_ends, key_age, x, p, xd, pd, moving, detect,
    dt, accel_var, detect_var, speed_time, range_var, gate, end_gate, max_gap, tol,
    keyframe_steps, band, belief_step,
):  # fmt: skip
    """One period of a seen track's motion estimate (:class:`TrackMotion`), in one call: the
    registration of its returns (and its silhouette ends among ``ends``) against the
    keyframe, the detector's filter (``detect``) on its own innovation and the responsive
    filter (:func:`_motion_update`), a new keyframe when due or when too few returns overlap
    it, and the belief that it moves (hysteresis: towards 1 while the deciding filter's speed
    exceeds ``band`` and three standard deviations along it, towards 0 while below half of
    both, by ``belief_step`` a period). Returns the track's new state."""
    mine = _ends_of(points, ends)
    lam, eta, count, lam_end = _registration(
        points, key_lines, mine, key_ends, x[:2] + dt * x[2:], gate, end_gate, range_var,
        max_gap,
    )  # fmt: skip
    if detect:
        # the detector's own innovation: the registration measured the offset against the
        # responsive filter's prediction
        ahead = x[:2] + dt * x[2:] - (xd[:2] + dt * xd[2:])
        xd, pd = _motion_update(
            xd, pd, lam, eta + lam @ ahead, dt, detect_var, speed_time, 0.1, moving, lam_end
        )
    x, p = _motion_update(x, p, lam, eta, dt, accel_var, speed_time, 0.1, moving, lam_end)
    key_age += 1
    if key_age >= keyframe_steps or count < max(3, points.shape[0] // 2):
        key_lines, key_ends, key_age = _fit_lines(points, segments, tol, 0.15), mine, 0
        x, p = _rekeyed(x, p, range_var)
        if detect:
            xd, pd = _rekeyed(xd, pd, range_var)
    v = xd[2:] if detect else x[2:]
    pv = np.ascontiguousarray((pd if detect else p)[2:, 2:])
    speed = np.hypot(v[0], v[1])
    sigma = 0.0
    if speed > 1e-12:
        u = v / speed
        sigma = np.sqrt(max(u @ pv @ u, 0.0))
    if speed > band and speed > 3.0 * sigma:
        moving = min(1.0, moving + belief_step)
    elif speed < 0.5 * band or speed < 1.5 * sigma:
        moving = max(0.0, moving - belief_step)
    return key_lines, key_ends, key_age, x, p, xd, pd, moving


@dataclass
class _Motion:
    """One track's motion estimate: the faces of a keyframe of its returns (world,
    :func:`_fit_lines`), and the Kalman filter of its offset since then and its velocity."""

    key_lines: np.ndarray
    key_ends: np.ndarray
    key_age: int
    x: np.ndarray
    p: np.ndarray
    moving: float = 0.0
    """Belief in [0, 1] that the track moves (:func:`_motion_step`)."""
    xd: np.ndarray | None = None
    pd: np.ndarray | None = None
    """The detector's state and covariance (``motion_detect_accel_std``; else unused)."""


class TrackMotion:
    """Each track's velocity from the agent's own scans (beyond the paper, which takes obstacle
    points as static within a step): every step a track's returns are registered, point to
    line, against a keyframe of that track's earlier returns, and a constant-velocity Kalman
    filter per track takes the translation along the directions the faces observe. Its
    keyframe is renewed after ``motion_keyframe_s`` or when too few returns overlap it. A
    wall seen while the load slides along it does not move: the slide is along its face,
    where the registration has no information (the nearest point's own slide along a face is
    handled by the barrier's geometry, not here)."""

    def __init__(self, config: PerceptionConfig, dt: float) -> None:
        self.config = config
        self.dt = float(dt)
        self._keyframe_steps = max(1, round(config.motion_keyframe_s / self.dt))
        self._speed_var = config.motion_speed_std**2
        self._accel_var = config.motion_accel_std**2
        detect = config.motion_detect_accel_std
        self._detect_var = detect**2 if detect > 0.0 else None
        self._range_var = config.range_std**2
        self.reset()

    def reset(self) -> None:
        self._tracks: dict[int, _Motion] = {}

    def velocity(self, track: int) -> np.ndarray:
        """The track's estimated velocity (world, m/s); zero for a track not seen before."""
        m = self._tracks.get(track)
        return m.x[2:].copy() if m is not None else np.zeros(2)

    def velocity_std(self, track: int) -> float:
        """Square root of the largest eigenvalue of the track's velocity covariance (m/s)."""
        m = self._tracks.get(track)
        if m is None:
            return math.inf
        return float(np.sqrt(max(np.linalg.eigvalsh(m.p[2:, 2:]).max(), 0.0)))

    def moving(self, track: int) -> float:
        """The track's belief in [0, 1] that it moves (:func:`_motion_step`); 0 if unseen."""
        m = self._tracks.get(track)
        return m.moving if m is not None else 0.0

    def shift(self, track: int) -> np.ndarray:
        """Where the track is predicted to move in one period (for association)."""
        m = self._tracks.get(track)
        return self.dt * m.x[2:] if m is not None else np.zeros(2)

    def update(self, tracks: list[Track], ends: np.ndarray | None = None) -> None:
        """Advance every track present by one period with its returns and the scans'
        silhouette ends (:func:`_silhouette_ends`, rows (E, 5)); forget the other tracks."""
        cfg = self.config
        out: dict[int, _Motion] = {}
        tol = 3.0 * cfg.range_std
        gate = 4.0 * cfg.range_std + 0.05
        ends = np.zeros((0, 5)) if ends is None else ends
        detect = self._detect_var is not None
        detect_var = self._detect_var if detect else 0.0
        band = cfg.speed_deadband_mps
        belief_step = self.dt / cfg.motion_confirm_s
        for t in tracks:
            seg = t.segments if t.segments is not None else np.zeros((0, 2), dtype=np.int64)
            m = self._tracks.get(t.id)
            if m is None:
                mine = _ends_of(t.points, ends)
                p = np.zeros((4, 4))
                p[0, 0] = p[1, 1] = self._range_var
                p[2, 2] = p[3, 3] = self._speed_var
                out[t.id] = _Motion(
                    _fit_lines(t.points, seg, tol, 0.15), mine, 0, np.zeros(4), p,
                    xd=np.zeros(4), pd=p.copy(),
                )  # fmt: skip
                continue
            (m.key_lines, m.key_ends, m.key_age, m.x, m.p, m.xd, m.pd, m.moving) = _motion_step(
                t.points, seg, ends, m.key_lines, m.key_ends, m.key_age, m.x, m.p, m.xd, m.pd,
                m.moving, detect, self.dt, self._accel_var, detect_var,
                cfg.motion_speed_time_s, self._range_var, gate, cfg.cluster_tolerance_m,
                cfg.motion_end_gap_m, tol, self._keyframe_steps, band, belief_step,
            )  # fmt: skip
            out[t.id] = m
        self._tracks = out

    def barrier_velocity(self, track: int) -> np.ndarray:
        """The velocity the barriers use: p v, with v the estimate and p in [0, 1] the
        track's belief that it moves (:func:`_motion_step`): 0 for an obstacle whose estimated
        speed is within its noise (a static obstacle's estimation noise is not read as
        motion), 1 for one confirmed moving, which then keeps its whole estimated speed (a
        shrunk speed would let a moving obstacle gain on the load at the difference)."""
        m = self._tracks.get(track)
        if m is None:
            return np.zeros(2)
        return m.moving * m.x[2:]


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
        self,
        clusters: list[np.ndarray],
        segments: list[np.ndarray] | None = None,
        shifts: dict[int, np.ndarray] | None = None,
    ) -> list[Track]:
        """The tracks of this step's clusters; ``shifts`` moves each last track (by id) by its
        predicted motion before the gate is applied."""
        gate2 = self.config.track_gate_m**2
        pairs = []
        for tj, t in enumerate(self.tracks):
            shift = shifts.get(t.id) if shifts else None
            pts = t.points if shift is None else t.points + shift
            for ci, c in enumerate(clusters):
                d2 = _min_d2(c, pts)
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
    """Row ``point`` of obstacle ``track``: its obstacle point ``position`` (world) and the
    load's point ``body`` (load frame) nearest to it, ``distance`` apart."""

    track: int
    point: int
    position: np.ndarray
    distance: float
    body: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class ObstaclePoints:
    """The barrier rows of a step as arrays, row i of (K,) or (K, 2) each: ``track`` and
    ``point`` (the row within its track: a body vertex or protected point, then with
    ``geometry: outline`` a body edge), the obstacle point ``position`` (world), the load's
    point ``body`` (load frame), ``distance``; the obstacle's velocity ``velocity`` (world),
    the unit tangent ``obstacle_tangent`` (world) of the face the obstacle point slides on and
    ``body_tangent`` (load frame) of the edge the body point slides on (zero where it does
    not slide). The barrier's derivatives (cotransport_agent.barrier) use all of them."""

    track: np.ndarray
    point: np.ndarray
    position: np.ndarray
    distance: np.ndarray
    body: np.ndarray
    velocity: np.ndarray
    obstacle_tangent: np.ndarray
    body_tangent: np.ndarray

    def __len__(self) -> int:
        return self.track.size

    def as_list(self) -> list[ObstaclePoint]:
        return [
            ObstaclePoint(int(t), int(k), self.position[i], float(d), self.body[i])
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


_NO_FUSED: tuple[np.ndarray, tuple[int, ...]] = (np.zeros((0, 2)), ())
"""A track with no earlier scans to fuse."""
_NO_POINTS = ObstaclePoints(
    np.zeros(0, dtype=int),
    np.zeros(0, dtype=int),
    np.zeros((0, 2)),
    np.zeros(0),
    np.zeros((0, 2)),
    np.zeros((0, 2)),
    np.zeros((0, 2)),
    np.zeros((0, 2)),
)


class Perception:
    """One agent's obstacle perception: its scans only, its own load-pose estimate.

    ``protected_points`` (load frame) are the rows of ``geometry: points``; ``outline`` (the
    load's polygon, load frame; default: the protected points in order) gives the vertex and
    edge rows of ``geometry: outline``. ``dt`` is the control period."""

    def __init__(
        self,
        config: PerceptionConfig,
        protected_points,
        outline=None,
        dt: float = 0.01,
    ) -> None:
        self.config = config
        self.dt = float(dt)
        self.protected = np.asarray(protected_points, dtype=float).reshape(-1, 2)
        if config.geometry == "outline":
            verts = self.protected if outline is None else outline
            self.vertices = np.ascontiguousarray(verts, dtype=float).reshape(-1, 2)
            nv = self.vertices.shape[0]
            # a closed polygon; two vertices are one segment (not the same edge twice)
            self.edges = (
                np.array([(i, (i + 1) % nv) for i in range(nv if nv > 2 else 1)], np.int64)
                if nv >= 2
                else np.zeros((0, 2), dtype=np.int64)
            )
        else:
            self.vertices = np.ascontiguousarray(self.protected)
            self.edges = np.zeros((0, 2), dtype=np.int64)
        self.rows_per_track = self.vertices.shape[0] + self.edges.shape[0]
        self._radius = float(np.hypot(self.vertices[:, 0], self.vertices[:, 1]).max(initial=0.0))
        tau = config.point_filter_s
        self.gain = 1.0 if tau <= 0.0 else 1.0 - math.exp(-self.dt / tau)
        # Kalata's steady-state alpha-beta pair, beta = alpha^2 / (2 - alpha) (slightly
        # under-damped: a receding step overshoots by about 17 %; docs/method.md)
        self.beta = self.gain**2 / (2.0 - self.gain) if self.gain < 1.0 else 0.0
        self.fusion_scans = max(1, round(config.fusion_s / self.dt) + 1)
        self.jump = 3.0 * config.range_std
        self.tracker = ObstacleTracker(config)
        self.motion = TrackMotion(config, self.dt) if config.obstacle_motion == "tracked" else None
        self.memory_steps = round(config.memory_s / self.dt)
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        if self.motion is not None:
            self.motion.reset()
        self._smoothed: dict[int, np.ndarray] = {}
        self._fused: dict[int, tuple[np.ndarray, tuple[int, ...]]] = {}
        """Per track: the returns of its last ``fusion_scans - 1`` scans, moved with its
        velocity to the current time, as one array, and each scan's number of returns."""
        self._held: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, int]] = {}
        self.memory = np.zeros((0, 2))
        """Remembered returns of static obstacles (world, ``memory_s``), each tagged with its
        track (``memory_track``); what stays is what left the agent's view."""
        self.memory_track = np.zeros(0, dtype=np.int64)
        self._memory_age = np.zeros(0, dtype=np.int64)

    MAX_MEMORY = 2048
    """Most remembered points (the oldest are forgotten first)."""

    def _keep_memory(self, keep: np.ndarray) -> None:
        self.memory = self.memory[keep]
        self.memory_track = self.memory_track[keep]
        self._memory_age = self._memory_age[keep]

    def _forget_in_view(self, state: LoadState, scans: tuple[Scan, ...]) -> None:
        """Forget the remembered points a beam of this step's scans points at (the scan shows
        what is there), those older than ``memory_s`` and those beyond ``memory_range_m``."""
        keep = self._memory_age < self.memory_steps
        reach = self._radius + self.config.memory_range_m
        keep &= np.hypot(self.memory[:, 0] - state.x, self.memory[:, 1] - state.y) <= reach
        pose = (state.x, state.y, state.theta)
        for scan in scans:
            args = _scan_args(scan, pose)
            _in_view(self.memory, keep, args[0], *args[2:])
        self._keep_memory(keep)

    def _recalled(self, tracks: list[Track]) -> tuple[dict[int, np.ndarray], list[Track]]:
        """The remembered points of each live track (by id), and the tracks only the memory
        holds now (out of view, their ids kept). A track now believed moving has its memory
        forgotten: a moving obstacle is where the scans show it."""
        if self.memory.shape[0] == 0:
            return {}, []
        live = {t.id for t in tracks}
        moving = {
            t.id for t in tracks if self.motion is not None and self.motion.moving(t.id) > 0.0
        }
        if moving:
            self._keep_memory(~np.isin(self.memory_track, list(moving)))
        joined: dict[int, np.ndarray] = {}
        recalled: list[Track] = []
        for tid in np.unique(self.memory_track).tolist():
            pts = np.ascontiguousarray(self.memory[self.memory_track == tid])
            if tid in live:
                joined[tid] = pts
            else:
                recalled.append(Track(tid, pts, None))
        return joined, recalled

    def _remember(self, tracks: list[Track]) -> None:
        """Age the memory by a step and add the returns of this step's static tracks (moving
        belief 0), tagged with their track, not within ``memory_spacing_m`` of a remembered
        point; those still in view are forgotten at the next step."""
        self._memory_age = self._memory_age + 1
        for t in tracks:
            if self.motion is not None and self.motion.moving(t.id) != 0.0:
                continue
            new = _spaced(
                np.ascontiguousarray(t.points), self.memory, float(self.config.memory_spacing_m)
            )
            if new.shape[0]:
                self.memory = np.concatenate([self.memory, new])
                self.memory_track = np.concatenate(
                    [self.memory_track, np.full(new.shape[0], t.id, dtype=np.int64)]
                )
                self._memory_age = np.concatenate(
                    [self._memory_age, np.zeros(new.shape[0], dtype=np.int64)]
                )
        if self.memory.shape[0] > self.MAX_MEMORY:
            newest = np.sort(np.argsort(self._memory_age, kind="stable")[: self.MAX_MEMORY])
            self._keep_memory(newest)

    def update(self, state: LoadState, scans: tuple[Scan, ...]) -> list[ObstaclePoint]:
        """:meth:`points` as a list of :class:`ObstaclePoint`."""
        return self.points(state, scans).as_list()

    def _returns(self, state: LoadState, scans: tuple[Scan, ...]):
        """Every scan's returns (world), surface links and silhouette ends, dropouts held
        (``dropout_hold_steps``)."""
        pose = (state.x, state.y, state.theta)
        parts, links, ends, offset = [], [], [], 0
        for scan in scans:
            held = self._held.get(scan.frame_id)
            if (
                scan.ranges.size == 0
                and held is not None
                and held[3] < self.config.dropout_hold_steps
            ):
                pts, seg, end = held[0], held[1], held[2]
                self._held[scan.frame_id] = (pts, seg, end, held[3] + 1)
            else:
                pts, seg, end = _scan_surface(
                    *_scan_args(scan, pose), float(self.config.cluster_tolerance_m)
                )
                if scan.ranges.size:
                    self._held[scan.frame_id] = (pts, seg, end, 0)
            parts.append(pts)
            links.append(seg + offset)
            ends.append(end)
            offset += pts.shape[0]
        if not parts:
            return np.zeros((0, 2)), np.zeros((0, 2), dtype=np.int64), np.zeros((0, 5))
        if len(parts) == 1:
            return parts[0], links[0], ends[0]
        return np.concatenate(parts), np.concatenate(links), np.concatenate(ends)

    def points(self, state: LoadState, scans: tuple[Scan, ...]) -> ObstaclePoints:
        """The barrier rows of this step (:class:`ObstaclePoints`), nearest tracks first, at
        most ``max_obstacles`` tracks, ``rows_per_track`` rows each. With ``point_filter_s`` >
        0 each row's obstacle point is low-passed in the world frame with that time constant,
        its prediction moving it with the track's velocity and, on a face, along the face, so
        that a steadily moving or sliding point is followed without lag."""
        cfg = self.config
        pts, seg, ends = self._returns(state, scans)
        remembering = self.memory_steps > 0
        if remembering and self.memory.shape[0]:
            self._forget_in_view(state, scans)
        c, s = math.cos(state.theta), math.sin(state.theta)
        center = np.array([state.x, state.y])
        prot = self.vertices @ np.array([[c, s], [-s, c]]) + center
        reach = cfg.activation_range_m
        ordered, starts, links, link_starts = _clusters(
            np.ascontiguousarray(pts, float),
            np.ascontiguousarray(seg, np.int64).reshape(-1, 2),
            prot,
            -1.0 if reach is None else float(reach),
            float(cfg.cluster_tolerance_m),
            cfg.nearest != "points" or self.motion is not None,
        )
        if ordered.shape[0] == 0:
            tracks = self.tracker.update([], [])
            if self.motion is not None:
                self.motion.update([], ends)
        else:
            bounds = starts.tolist()
            link_bounds = link_starts.tolist()
            clusters = [ordered[bounds[i] : bounds[i + 1]] for i in range(len(bounds) - 1)]
            per_cluster = [
                links[link_bounds[i] : link_bounds[i + 1]] for i in range(len(bounds) - 1)
            ]
            shifts = None
            if self.motion is not None:
                shifts = {t.id: self.motion.shift(t.id) for t in self.tracker.tracks}
            tracks = self.tracker.update(clusters, per_cluster, shifts)
            if self.motion is not None:
                self.motion.update(tracks, ends)
        joined, recalled = self._recalled(tracks) if remembering else ({}, [])
        if remembering:
            self._remember(tracks)
        if not tracks and not recalled:
            self._smoothed = {}
            self._fused = {}
            return _NO_POINTS
        surface = cfg.nearest == "surface"
        faces = cfg.nearest == "faces"
        tol = 3.0 * cfg.range_std
        band = 2.0 * cfg.range_std
        fused_next: dict[int, tuple[np.ndarray, ...]] = {}
        no_links = np.zeros((0, 2), dtype=np.int64)
        vel = np.array([state.vx, state.vy])
        smoothed: dict[int, np.ndarray] = {}
        found = []
        zero = np.zeros(2)
        live = len(tracks)
        for j, t in enumerate(tracks + recalled):
            old = self._smoothed.get(t.id)
            # the barriers take the shrunk velocity; the geometry (the fused returns, the
            # low-pass's prediction) moves with the estimate itself, which lags nothing; a
            # track the memory holds is static
            in_view = j < live and self.motion is not None
            vm = self.motion.barrier_velocity(t.id) if in_view else zero
            v_est = self.motion.velocity(t.id) if in_view else zero
            links_t = t.segments if t.segments is not None else no_links
            # a live track's remembered part: its returns out of view, after its live ones,
            # unlinked (points of its outline)
            mem = joined.get(t.id) if j < live else None
            pts_in = t.points if mem is None else np.concatenate([t.points, mem])
            if faces:
                fused, counts = self._fused.get(t.id, _NO_FUSED)
                pts_t, links_t = _faces(pts_in, links_t, tol, fused, band)
                if self.fusion_scans > 1 and j < live:
                    # the last fusion_scans - 2 of them and this scan, moved on by one period
                    keep = counts[max(0, len(counts) - self.fusion_scans + 2) :]
                    drop = fused.shape[0] - sum(keep)
                    moved = np.concatenate([fused[drop:], t.points]) + self.dt * v_est
                    fused_next[t.id] = (moved, (*keep, t.points.shape[0]))
            else:
                pts_t, links_t = pts_in, (links_t if surface else no_links)
            body, pos, otan, btan, dist, filt = _track_rows(
                center,
                float(state.theta),
                vel,
                float(state.omega),
                self.vertices,
                self.vertices.shape[0],
                self.edges,
                pts_t,
                links_t,
                old if old is not None else np.zeros((self.rows_per_track, 4)),
                old is not None,
                self.gain,
                self.beta,
                self.dt,
                v_est,
                self.jump,
            )
            smoothed[t.id] = filt
            found.append((float(dist.min()), t.id, body, pos, otan, btan, dist, vm))
        self._smoothed = smoothed
        self._fused = fused_next
        found.sort(key=lambda x: x[0])
        kept = found[: cfg.max_obstacles]
        n = self.rows_per_track
        return ObstaclePoints(
            np.array([f[1] for f in kept], np.int64).repeat(n),
            _point_indices(n, len(kept)),
            np.concatenate([f[3] for f in kept]),
            np.concatenate([f[6] for f in kept]),
            np.concatenate([f[2] for f in kept]),
            np.repeat(np.array([f[7] for f in kept]), n, axis=0),
            np.concatenate([f[4] for f in kept]),
            np.concatenate([f[5] for f in kept]),
        )
