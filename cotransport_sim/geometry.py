"""Vectorised planar geometry: ray casting, segment distances, frames (numpy only)."""

from __future__ import annotations

import numba
import numpy as np

_EPS = 1e-12


def rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def to_world(pose: tuple[float, float, float], points: np.ndarray) -> np.ndarray:
    """Points ``(..., 2)`` in a frame at ``pose = (x, y, theta)`` -> world frame."""
    x, y, th = pose
    return np.asarray(points) @ rotation(th).T + np.array([x, y])


def cast_rays(
    origin: np.ndarray, directions: np.ndarray, segments: np.ndarray, max_range: float
) -> np.ndarray:
    """Distance along each unit ray to the first segment it hits, ``inf`` if none within
    ``max_range``. ``origin`` (2,) or (B, 2), ``directions`` (B, 2), ``segments`` (S, 2, 2).

    Ray o + t d meets segment a + s e where t = (a - o) x e / (d x e), s = (a - o) x d /
    (d x e), 0 <= s <= 1, t > 0. Segments whose bounding box lies farther than ``max_range``
    from the origin are skipped (none of them can be hit within range).
    """
    o = np.asarray(origin, dtype=float).reshape(-1, 2)
    return _cast_rays(
        np.ascontiguousarray(o),
        np.ascontiguousarray(directions, dtype=float),
        np.ascontiguousarray(segments, dtype=float).reshape(-1, 2, 2),
        float(max_range),
    )


@numba.njit(cache=True)
def _cast_rays(origins, directions, segments, max_range):
    nb, ns = directions.shape[0], segments.shape[0]
    out = np.full(nb, np.inf)
    for j in range(ns):
        ax, ay = segments[j, 0, 0], segments[j, 0, 1]
        ex, ey = segments[j, 1, 0] - ax, segments[j, 1, 1] - ay
        lox, hix = min(ax, ax + ex), max(ax, ax + ex)
        loy, hiy = min(ay, ay + ey), max(ay, ay + ey)
        for i in range(nb):
            k = i if origins.shape[0] > 1 else 0
            ox, oy = origins[k, 0], origins[k, 1]
            if ox < lox - max_range or ox > hix + max_range:
                continue
            if oy < loy - max_range or oy > hiy + max_range:
                continue
            dx, dy = directions[i, 0], directions[i, 1]
            denom = dx * ey - dy * ex
            if abs(denom) <= _EPS:
                continue
            aox, aoy = ax - ox, ay - oy
            t = (aox * ey - aoy * ex) / denom
            s = (aox * dy - aoy * dx) / denom
            if 0.0 <= s <= 1.0 and 1e-9 < t <= max_range and t < out[i]:
                out[i] = t
    return out


def cast_fan(
    origin: tuple[float, float],
    heading: float,
    angles: np.ndarray,
    segments: np.ndarray,
    max_range: float,
) -> np.ndarray:
    """:func:`cast_rays` for a laser's fan: beam k points along ``heading + angles[k]``, the
    angles evenly spaced and increasing. Each segment is tested only against the beams within
    its angular extent seen from the origin (one beam of slack on each side), and segments out
    of range not at all; the exact test of :func:`cast_rays` decides every candidate."""
    angles = np.ascontiguousarray(angles, dtype=float)
    if angles.size < 2:
        a = heading + angles
        return cast_rays(
            np.asarray(origin), np.stack([np.cos(a), np.sin(a)], 1), segments, max_range
        )
    return _cast_fan(
        float(origin[0]),
        float(origin[1]),
        float(heading),
        angles,
        np.ascontiguousarray(segments, dtype=float).reshape(-1, 2, 2),
        float(max_range),
    )


@numba.njit(cache=True)
def _cast_fan(ox, oy, heading, angles, segments, max_range):
    nb = angles.size
    a0 = angles[0]
    inc = (angles[nb - 1] - a0) / (nb - 1)
    dx = np.cos(heading + angles)
    dy = np.sin(heading + angles)
    out = np.full(nb, np.inf)
    two_pi = 2.0 * np.pi
    for j in range(segments.shape[0]):
        ax, ay = segments[j, 0, 0], segments[j, 0, 1]
        ex, ey = segments[j, 1, 0] - ax, segments[j, 1, 1] - ay
        if ox < min(ax, ax + ex) - max_range or ox > max(ax, ax + ex) + max_range:
            continue
        if oy < min(ay, ay + ey) - max_range or oy > max(ay, ay + ey) + max_range:
            continue
        aox, aoy = ax - ox, ay - oy
        # angular extent of the segment from the origin, relative to beam 0's direction
        t0 = np.arctan2(aoy, aox) - heading - a0
        t1 = np.arctan2(aoy + ey, aox + ex) - heading - a0
        span = (t1 - t0 + np.pi) % two_pi - np.pi
        width = abs(span)
        lo = min(t0, t0 + span) % two_pi
        for base in (lo, lo - two_pi):
            if width > np.pi - 1e-6 or inc <= 0.0:
                k_lo, k_hi = 0, nb - 1  # the origin (nearly) on the segment: every beam
            else:
                k_lo = max(int(np.floor(base / inc)) - 1, 0)
                k_hi = min(int(np.ceil((base + width) / inc)) + 1, nb - 1)
            for k in range(k_lo, k_hi + 1):
                denom = dx[k] * ey - dy[k] * ex
                if abs(denom) <= _EPS:
                    continue
                t = (aox * ey - aoy * ex) / denom
                s = (aox * dy[k] - aoy * dx[k]) / denom
                if 0.0 <= s <= 1.0 and 1e-9 < t <= max_range and t < out[k]:
                    out[k] = t
    return out


def polygon_segments_distance(polygon: np.ndarray, segments: np.ndarray) -> float:
    """Smallest distance between a closed polygon (its area) and a set of segments: 0 when a
    segment crosses or touches an edge or lies inside."""
    if segments.shape[0] == 0:
        return float("inf")
    return float(
        _polygon_segments_distance(
            np.ascontiguousarray(polygon, dtype=float),
            np.ascontiguousarray(segments, dtype=float).reshape(-1, 2, 2),
        )
    )


@numba.njit(cache=True)
def _point_segment_d2(px, py, ax, ay, bx, by):
    ex, ey = bx - ax, by - ay
    ee = max(ex * ex + ey * ey, _EPS)
    s = min(max(((px - ax) * ex + (py - ay) * ey) / ee, 0.0), 1.0)
    dx, dy = px - ax - s * ex, py - ay - s * ey
    return dx * dx + dy * dy


@numba.njit(cache=True)
def _crosses(p0x, p0y, p1x, p1y, q0x, q0y, q1x, q1y):
    rx, ry, sx, sy = p1x - p0x, p1y - p0y, q1x - q0x, q1y - q0y
    denom = rx * sy - ry * sx
    if abs(denom) <= _EPS:
        return False
    qpx, qpy = q0x - p0x, q0y - p0y
    t = (qpx * sy - qpy * sx) / denom
    u = (qpx * ry - qpy * rx) / denom
    return 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0


@numba.njit(cache=True)
def _inside(px, py, polygon):
    inside = False
    nv = polygon.shape[0]
    for v in range(nv):
        x0, y0 = polygon[v, 0], polygon[v, 1]
        x1, y1 = polygon[(v + 1) % nv, 0], polygon[(v + 1) % nv, 1]
        if (y0 > py) != (y1 > py):
            xi = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
            if px < xi:
                inside = not inside
    return inside


@numba.njit(cache=True)
def _polygon_segments_distance(polygon, segments):
    nv, ns = polygon.shape[0], segments.shape[0]
    best = np.inf
    for j in range(ns):
        ax, ay, bx, by = segments[j, 0, 0], segments[j, 0, 1], segments[j, 1, 0], segments[j, 1, 1]
        if _inside(ax, ay, polygon):
            return 0.0
        for v in range(nv):
            x0, y0 = polygon[v, 0], polygon[v, 1]
            x1, y1 = polygon[(v + 1) % nv, 0], polygon[(v + 1) % nv, 1]
            if _crosses(x0, y0, x1, y1, ax, ay, bx, by):
                return 0.0
            best = min(best, _point_segment_d2(x0, y0, ax, ay, bx, by))
            best = min(best, _point_segment_d2(ax, ay, x0, y0, x1, y1))
            best = min(best, _point_segment_d2(bx, by, x0, y0, x1, y1))
    return np.sqrt(best)


@numba.njit(cache=True)
def _offset_from_segment(px, py, path, i):
    """p minus its nearest point on the segment path[i] -> path[i + 1]: (p - a) - t (b - a),
    t = clip((p - a).(b - a) / |b - a|^2, 0, 1)."""
    ax, ay = path[i, 0], path[i, 1]
    abx, aby = path[i + 1, 0] - ax, path[i + 1, 1] - ay
    len2 = max(abx * abx + aby * aby, 1e-18)
    t = min(max(((px - ax) * abx + (py - ay) * aby) / len2, 0.0), 1.0)
    return px - (ax + t * abx), py - (ay + t * aby)


@numba.njit(cache=True)
def polyline_distances(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point (K, 2) from the polyline ``path`` (P >= 2, 2): the least over its
    segments of |p - nearest point| (:func:`_offset_from_segment`). NaN where a point's
    coordinate or a vertex is NaN or infinite (inf - inf on the way). Segments are compared by
    squared distance, and the nearest one's is taken through hypot (where every square
    overflows, hypot of each)."""
    out = np.empty(points.shape[0])
    segments = path.shape[0] - 1
    for k in range(points.shape[0]):
        px, py = points[k, 0], points[k, 1]
        best, bx, by, nan = np.inf, np.inf, np.inf, False
        for i in range(segments):
            dx, dy = _offset_from_segment(px, py, path, i)
            d2 = dx * dx + dy * dy
            if np.isnan(d2):
                nan = True
                break
            if d2 < best:
                best, bx, by = d2, dx, dy
        if nan:
            out[k] = np.nan
        elif best < np.inf:
            out[k] = np.hypot(bx, by)
        else:  # every square overflowed (or the point is at infinity)
            least = np.inf
            for i in range(segments):
                dx, dy = _offset_from_segment(px, py, path, i)
                least = min(least, np.hypot(dx, dy))
            out[k] = least
    return out
