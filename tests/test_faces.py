"""The obstacle's faces and the load outline's rows (cotransport_agent.perception,
docs/method.md "Perception" and "Barriers"): split-and-merge of a scanned surface into
straight pieces, their total-least-squares lines, the outline they make (corners at the
lines' intersections, chain ends extended by half the end spacing), and the rows of
``geometry: outline`` whose minimum is the exact distance between the load's polygon and that
outline."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.config import LaserSpec, PerceptionConfig
from cotransport_agent.perception import (
    Perception,
    _faces,
    _fit_lines,
    _pieces,
    cluster_labels,
    nearest_on_polyline,
    scan_surface,
)
from cotransport_msgs_py.types import LoadState
from cotransport_sim.lidar import Laser

FRAME = "follower_1/laser_0"
NO_FUSED = np.zeros((0, 2))
TOL, BAND = 0.06, 0.04  # 3 and 2 range_std at the default range_std 0.02
OUTLINE = np.array([[-0.5, -0.4], [0.5, -0.4], [0.5, 0.4], [-0.5, 0.4]])  # 1 m x 0.8 m, ccw
PROTECTED = np.array(
    [[-0.5, -0.4], [0.0, -0.4], [0.5, -0.4], [0.5, 0.0], [0.5, 0.4], [0.0, 0.4], [-0.5, 0.4]]
)


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def chain(points) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(points, dtype=float)
    links = np.array([(i, i + 1) for i in range(len(pts) - 1)], dtype=np.int64).reshape(-1, 2)
    return pts, links


def box(cx: float, cy: float, size: float, angle: float = 0.0) -> np.ndarray:
    """The corners of a square with its first corner at (cx, cy), edges along ``angle``."""
    t = np.array([math.cos(angle), math.sin(angle)])
    n = np.array([-t[1], t[0]])
    c = np.array([cx, cy])
    return np.array([c, c + size * t, c + size * (t + n), c + size * n])


def segments_of(poly: np.ndarray) -> np.ndarray:
    return np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)


def laser(beams: int, fov_deg: float = 270.0, noise: float = 0.0, seed: int = 0) -> Laser:
    spec = LaserSpec(mount=(0.0, 0.0, 0.0), fov_deg=fov_deg, beams=beams, range_max=6.0)
    return Laser(spec, FRAME, noise, np.random.default_rng(seed))


# -- split-and-merge ----------------------------------------------------------------------------
def test_a_straight_wall_is_one_piece_one_line_one_face():
    """Eleven returns 0.1 m apart on y = 2 (x = 0 ... 1): one piece, one line (tangent +x, its
    returns from -0.5 to 0.5 about the centre, direction variance 1 / sum s^2 = 1 / 1.1), one
    face from x = -0.05 to 1.05 (each end extended by half the 0.1 m spacing)."""
    pts, links = chain([(0.1 * i, 2.0) for i in range(11)])
    np.testing.assert_array_equal(_pieces(pts, links, TOL), [[0, 10, 0]])
    lines = _fit_lines(pts, links, TOL, 0.15)
    assert lines.shape == (1, 7)
    np.testing.assert_allclose(lines[0], [0.5, 2.0, 1.0, 0.0, -0.5, 0.5, 1.0 / 1.1], atol=1e-12)
    verts, face_links = _faces(pts, links, TOL, NO_FUSED, BAND)
    np.testing.assert_allclose(verts, [[-0.05, 2.0], [1.05, 2.0]], atol=1e-12)
    np.testing.assert_array_equal(face_links, [[0, 1]])


def test_the_ends_extend_by_half_their_own_spacing():
    """Returns spaced 0.04 m at the start and 0.12 m at the end of a straight wall."""
    xs = [0.0, 0.04, 0.08, 0.12, 0.24, 0.36, 0.48]
    pts, links = chain([(x, -1.0) for x in xs])
    verts, face_links = _faces(pts, links, TOL, NO_FUSED, BAND)
    np.testing.assert_allclose(verts, [[-0.02, -1.0], [0.54, -1.0]], atol=1e-12)
    assert face_links.tolist() == [[0, 1]]


def test_an_l_shaped_chain_splits_at_its_corner():
    """(0,0) ... (0.5,0) then (0.5,0.1) ... (0.5,0.5): two pieces sharing the corner return,
    two lines, and a face outline through the corner."""
    pts, links = chain([(0.1 * i, 0.0) for i in range(6)] + [(0.5, 0.1 * i) for i in range(1, 6)])
    np.testing.assert_array_equal(_pieces(pts, links, TOL), [[0, 5, 0], [5, 10, 0]])
    lines = _fit_lines(pts, links, TOL, 0.15)
    assert lines.shape[0] == 2
    np.testing.assert_allclose(np.abs(lines[:, 2:4]), [[1.0, 0.0], [0.0, 1.0]], atol=1e-12)
    verts, face_links = _faces(pts, links, TOL, NO_FUSED, BAND)
    np.testing.assert_allclose(verts, [[-0.05, 0.0], [0.5, 0.0], [0.5, 0.55]], atol=1e-12)
    np.testing.assert_array_equal(face_links, [[0, 1], [1, 2]])


def test_separate_chains_and_a_lonely_return():
    """Two chains (no link between them) are numbered apart; a return without a link stays a
    point of the outline, linked to nothing."""
    a, _ = chain([(0.1 * i, 0.0) for i in range(5)])
    b, _ = chain([(3.0, 0.1 * i) for i in range(5)])
    pts = np.concatenate([a, b, [[9.0, 9.0]]])
    links = np.array([(i, i + 1) for i in range(4)] + [(i, i + 1) for i in range(5, 9)])
    np.testing.assert_array_equal(_pieces(pts, links, TOL), [[0, 4, 0], [5, 9, 1]])
    verts, face_links = _faces(pts, links, TOL, NO_FUSED, BAND)
    np.testing.assert_allclose(
        verts, [[-0.05, 0.0], [0.45, 0.0], [3.0, -0.05], [3.0, 0.45], [9.0, 9.0]], atol=1e-12
    )
    np.testing.assert_array_equal(face_links, [[0, 1], [2, 3]])


def test_a_return_within_the_tolerance_does_not_split():
    """A bump of 5 cm (below the 6 cm tolerance) keeps one piece; 7 cm splits it."""
    for bump, pieces in ((0.05, 1), (0.07, 2)):
        ys = [0.0] * 10
        ys[5] = bump
        pts, links = chain([(0.1 * i, y) for i, y in enumerate(ys)])
        assert _pieces(pts, links, TOL).shape[0] == pieces


def test_fit_lines_drops_short_pieces_and_pieces_of_few_returns():
    """A line needs four returns or more, spread like returns over min_length."""
    three, links3 = chain([(0.0, 0.0), (0.2, 0.0), (0.4, 0.0)])
    assert _fit_lines(three, links3, TOL, 0.15).shape[0] == 0
    short, links_s = chain([(0.01 * i, 0.0) for i in range(4)])  # 3 cm long
    assert _fit_lines(short, links_s, TOL, 0.15).shape[0] == 0
    assert _fit_lines(short, links_s, TOL, 0.01).shape[0] == 1


# -- a box's corner seen by a real laser -----------------------------------------------------------
CORNER = np.array([1.0, 0.8])


def corner_scan(phase: float, noise: float, seed: int, beams: int = 218):
    """A 1 m box whose corner nearest the laser is CORNER, two faces in view; the laser's
    beams turned by ``phase``."""
    las = laser(beams, noise=noise, seed=seed)
    pose = (0.0, 0.0, phase)
    scan = las.scan(pose, segments_of(box(*CORNER, 1.0)), 0)
    return scan_surface(scan, pose, 0.3), las


@settings(max_examples=40, deadline=None)
@given(frac=fl(0.0, 1.0), noise=st.sampled_from([0.0, 0.005]), seed=st.integers(0, 2**31))
def test_the_faces_keep_a_box_corner(frac, noise, seed):
    """Whatever the beams' phase, the faces' outline has a vertex within 1 cm of the true
    corner (1.25 degree beams, 5 mm range noise, the scene's)."""
    las = laser(218)
    (pts, links), _ = corner_scan(frac * las.spec.angle_increment, noise, seed)
    verts, face_links = _faces(pts, links, TOL, NO_FUSED, BAND)
    assert verts.shape[0] == 3 and face_links.shape[0] == 2  # two faces meeting at a corner
    assert np.min(np.hypot(*(verts - CORNER).T)) <= 0.01


def test_the_faces_corner_where_the_polyline_cuts_it():
    """Beams straddling the corner: the polyline through the returns passes more than 1 cm
    inside it, the faces' outline keeps it within a quarter of that."""
    las = laser(218)
    (pts, links), _ = corner_scan(0.125 * las.spec.angle_increment, 0.0, 0)
    verts, face_links = _faces(pts, links, TOL, NO_FUSED, BAND)
    _, cut = nearest_on_polyline(CORNER[None], pts, links)
    _, kept = nearest_on_polyline(CORNER[None], verts, face_links)
    assert cut[0] > 0.01
    assert kept[0] <= 0.25 * cut[0]


@pytest.mark.xfail(
    strict=True,
    reason="_faces fits each piece with the split return it shares with the next piece, a "
    "return of the other face: on noise-free returns the corner is off by up to ~1.2 cm",
)
@pytest.mark.parametrize("frac", [0.0, 0.125, 0.875])
def test_noise_free_faces_meet_at_the_exact_corner(frac):
    """Noise-free returns on two straight faces: the lines through each face's own returns
    meet at the true corner exactly, so the faces' corner should be within 1 mm whatever the
    beam spacing (here the scene's 109 beams over 270 degrees, ~7 returns per face)."""
    las = laser(109)
    (pts, links), _ = corner_scan(frac * las.spec.angle_increment, 0.0, 0, beams=109)
    verts, _ = _faces(pts, links, TOL, NO_FUSED, BAND)
    assert np.min(np.hypot(*(verts - CORNER).T)) <= 1e-3


# -- the outline's rows ---------------------------------------------------------------------------
def to_world(state: LoadState, body: np.ndarray) -> np.ndarray:
    c, s = math.cos(state.theta), math.sin(state.theta)
    body = np.asarray(body, dtype=float).reshape(-1, 2)
    return np.stack(
        [state.x + c * body[:, 0] - s * body[:, 1], state.y + s * body[:, 0] + c * body[:, 1]],
        axis=1,
    )


def point_segment(p, a, b) -> float:
    ab = b - a
    t = min(max(float((p - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0), 1.0)
    return float(np.hypot(*(p - (a + t * ab))))


def polygon_polyline_distance(poly: np.ndarray, verts: np.ndarray, links: np.ndarray) -> float:
    """Brute force, for a polygon and a polyline that do not cross: every polygon vertex
    against every polyline segment (and isolated vertex), every polyline vertex against every
    polygon edge."""
    best = math.inf
    linked = set(links.ravel().tolist())
    for p in poly:
        for i, j in links:
            best = min(best, point_segment(p, verts[i], verts[j]))
        for k, v in enumerate(verts):
            if k not in linked:
                best = min(best, float(np.hypot(*(p - v))))
    for v in verts:
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            best = min(best, point_segment(v, a, b))
    return best


@settings(max_examples=40, deadline=None)
@given(
    pose=st.tuples(fl(-3, 3), fl(-3, 3), fl(-math.pi, math.pi)),
    bearing=fl(-math.pi, math.pi),
    reach=fl(1.3, 3.0),
    spin=fl(0.0, math.pi / 2),
    size=fl(0.3, 0.8),
    noise=st.sampled_from([0.0, 0.005]),
)
def test_outline_rows_are_the_distance_between_the_bodies(pose, bearing, reach, spin, size, noise):
    """One box near the load, seen by a 360-degree laser at the load's centre: the minimum of
    the track's rows is the distance between the load's polygon and the faces' outline (built
    here from the same returns), every row's distance is that of its own pair, every body
    point lies on the load's outline and every obstacle point on the faces' outline."""
    state = LoadState(pose[0], pose[1], pose[2], 0.0, 0.0, 0.0)
    centre = np.array(pose[:2]) + reach * np.array([math.cos(bearing), math.sin(bearing)])
    obstacle = box(*(centre - 0.5 * size), size, spin)
    las = laser(720, fov_deg=360.0, noise=noise, seed=3)
    scan = las.scan(pose, segments_of(obstacle), 0)
    pts, links = scan_surface(scan, pose, 0.3)
    assume(pts.shape[0] >= 2 and cluster_labels(pts, 0.3).max() == 0)  # one obstacle, one track
    world_outline = to_world(state, OUTLINE)
    assume(
        polygon_polyline_distance(
            world_outline, obstacle, np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
        )
        > 0.2
    )
    per = Perception(PerceptionConfig(fusion_s=0.0), PROTECTED, OUTLINE)
    rows = per.points(state, (scan,))
    assert per.rows_per_track == 4 + 4
    assert len(rows) == 8 and len(set(rows.track.tolist())) == 1
    assert rows.point.tolist() == list(range(8))
    verts, face_links = _faces(pts, links, TOL, NO_FUSED, BAND)
    want = polygon_polyline_distance(world_outline, verts, face_links)
    assert float(rows.distance.min()) == pytest.approx(want, abs=1e-9)
    world_body = to_world(state, rows.body)
    np.testing.assert_allclose(rows.distance, np.hypot(*(world_body - rows.position).T), atol=1e-9)
    np.testing.assert_allclose(rows.body[:4], OUTLINE, atol=1e-12)  # vertex rows first
    for b in rows.body:
        on_edge = min(
            point_segment(b, p, q)
            for p, q in zip(OUTLINE, np.roll(OUTLINE, -1, axis=0), strict=True)
        )
        assert on_edge <= 1e-9
    _, off = nearest_on_polyline(rows.position, verts, face_links)
    assert np.all(off <= 1e-9)


def test_points_geometry_keeps_one_row_per_protected_point():
    """``geometry: points`` is the paper's V_i: one row per protected point, the outline's
    edges give none, and each row's load point is its protected point."""
    state = LoadState(0.0, 0.0, 0.3, 0.0, 0.0, 0.0)
    las = laser(720, fov_deg=360.0)
    segs = np.concatenate([segments_of(box(1.5, -0.3, 0.5)), segments_of(box(-2.5, 1.0, 0.5))])
    scan = las.scan((0.0, 0.0, 0.3), segs, 0)
    points = Perception(PerceptionConfig(geometry="points"), PROTECTED, OUTLINE)
    outline = Perception(PerceptionConfig(geometry="outline"), PROTECTED, OUTLINE)
    rows_p, rows_o = points.points(state, (scan,)), outline.points(state, (scan,))
    assert points.rows_per_track == len(PROTECTED) and outline.rows_per_track == 8
    assert len(rows_p) == 2 * len(PROTECTED) and len(rows_o) == 2 * 8
    np.testing.assert_allclose(rows_p.body, np.tile(PROTECTED, (2, 1)))
    assert np.all(rows_p.body_tangent == 0.0)
    # the outline's rows are never farther than the points' (the protected points lie on it)
    for track in set(rows_o.track.tolist()):
        assert rows_o.distance[rows_o.track == track].min() <= (
            rows_p.distance[rows_p.track == track].min() + 1e-9
        )


def test_outline_of_the_protected_points_by_default():
    """Without an outline the protected points, in order, are the polygon."""
    per = Perception(PerceptionConfig(), OUTLINE)
    assert per.rows_per_track == 8
    np.testing.assert_array_equal(per.edges, [[0, 1], [1, 2], [2, 3], [3, 0]])
