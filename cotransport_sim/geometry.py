"""Vectorised planar geometry: ray casting, segment distances, frames (numpy only)."""

from __future__ import annotations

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

    All beams x all segments at once: ray o + t d meets segment a + s e where
    t = (a - o) x e / (d x e), s = (a - o) x d / (d x e), 0 <= s <= 1, t > 0.
    """
    b = directions.shape[0]
    if segments.shape[0] == 0:
        return np.full(b, np.inf)
    o = np.broadcast_to(np.asarray(origin, dtype=float), (b, 2))[:, None, :]
    d = directions[:, None, :]
    a = segments[None, :, 0, :]
    e = segments[None, :, 1, :] - segments[None, :, 0, :]
    ao = a - o
    denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ao[..., 0] * e[..., 1] - ao[..., 1] * e[..., 0]) / denom
        s = (ao[..., 0] * d[..., 1] - ao[..., 1] * d[..., 0]) / denom
    ok = (np.abs(denom) > _EPS) & (s >= 0.0) & (s <= 1.0) & (t > 1e-9) & (t <= max_range)
    t = np.where(ok, t, np.inf)
    return t.min(axis=1)


def point_segment_distance(p: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances ``(P, S)`` between points ``(P, 2)`` and segments ``(S, 2, 2)``."""
    a = segments[None, :, 0, :]
    e = segments[None, :, 1, :] - a
    ap = p[:, None, :] - a
    ee = np.maximum(np.sum(e * e, axis=-1), _EPS)
    s = np.clip(np.sum(ap * e, axis=-1) / ee, 0.0, 1.0)
    diff = ap - s[..., None] * e
    return np.sqrt(np.sum(diff * diff, axis=-1))


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def segments_intersect(s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """Boolean ``(A, B)``: whether segment ``s1[i]`` properly crosses or touches ``s2[j]``."""
    p, r = s1[:, None, 0, :], s1[:, None, 1, :] - s1[:, None, 0, :]
    q, s = s2[None, :, 0, :], s2[None, :, 1, :] - s2[None, :, 0, :]
    denom = _cross(r, s)
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(qp, s) / denom
        u = _cross(qp, r) / denom
    return (np.abs(denom) > _EPS) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule: which of ``points (P, 2)`` lie inside ``polygon (V, 2)``."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = polygon[None, :, 0], polygon[None, :, 1]
    x1, y1 = np.roll(polygon[:, 0], -1)[None, :], np.roll(polygon[:, 1], -1)[None, :]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return np.sum(crosses & (x < xi), axis=1) % 2 == 1


def polygon_edges(polygon: np.ndarray) -> np.ndarray:
    return np.stack([polygon, np.roll(polygon, -1, axis=0)], axis=1)


def polygon_segments_distance(polygon: np.ndarray, segments: np.ndarray) -> float:
    """Smallest distance between a closed polygon (its area) and a set of segments."""
    if segments.shape[0] == 0:
        return float("inf")
    edges = polygon_edges(polygon)
    if np.any(segments_intersect(edges, segments)):
        return 0.0
    if np.any(points_in_polygon(segments[:, 0, :], polygon)):
        return 0.0
    d1 = point_segment_distance(polygon, segments).min()
    d2 = point_segment_distance(segments.reshape(-1, 2), edges).min()
    return float(min(d1, d2))
