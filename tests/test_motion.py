"""Obstacle motion from the agent's own scans (cotransport_agent.perception.TrackMotion,
docs/method.md "Perception": registration against a keyframe's faces, a Kalman filter per
track that takes the translation along the directions the faces observe, and the belief that a
track moves), through ``Perception.points`` with real scans of cotransport_sim.lidar.Laser."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_agent.config import LaserSpec, PerceptionConfig
from cotransport_agent.perception import Perception, _fit_lines, _observed, _registration
from cotransport_msgs_py.types import LoadState
from cotransport_sim.lidar import Laser

DT = 0.01
OUTLINE = np.array([[-0.5, -0.4], [0.5, -0.4], [0.5, 0.4], [-0.5, 0.4]])
FRAME = "follower_1/laser_0"


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def laser(mount, fov_deg, beams, range_max, noise, seed) -> Laser:
    spec = LaserSpec(mount=mount, fov_deg=fov_deg, beams=beams, range_max=range_max)
    return Laser(spec, FRAME, noise, np.random.default_rng(seed))


def polygon_segments(poly: np.ndarray) -> np.ndarray:
    return np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)


# -- a static wall while the load slides along it -------------------------------------------------
@pytest.mark.parametrize(("noise", "seed"), [(0.0, 0), (0.02, 1), (0.02, 2)])
def test_a_wall_slid_along_does_not_move(noise, seed):
    """The load glides along +x at 0.5 m/s, 0.8 m from a long wall (y = 1.2) seen by the
    left laser of default.yaml (270 degrees, 109 beams; range 2 m so the wall stays one
    cluster): the returns slide along the wall, which shows no motion along its face. The
    barriers take no velocity at all; the raw estimate stays small, and along the wall (the
    direction nothing observes) it stays at the noise floor."""
    las = laser((0.0, 0.4, math.pi / 2), 270, 109, 2.0, noise, seed)
    wall = np.array([[[-20.0, 1.2], [20.0, 1.2]]])
    per = Perception(PerceptionConfig(), OUTLINE, OUTLINE, DT)
    raw, used, tracks = [], [], set()
    for k in range(200):
        x = 0.5 * k * DT
        rows = per.points(
            LoadState(x, 0.0, 0.0, 0.5, 0.0, 0.0), (las.scan((x, 0.0, 0.0), wall, k),)
        )
        track = int(rows.track[0])
        tracks.add(track)
        raw.append(per.motion.velocity(track))
        used.append(per.motion.barrier_velocity(track))
    assert tracks == {0}  # one wall, one track throughout
    raw, used = np.array(raw), np.array(used)
    assert np.all(used == 0.0)
    assert np.abs(raw[:, 0]).max() < 0.01
    late = np.hypot(*raw[50:].T)  # after the first 0.5 s
    assert late.max() < 0.08
    assert np.sqrt(np.mean(late**2)) < 0.03
    assert np.all(rows.velocity == 0.0)  # what the barrier rows carry


# -- a box crossing the field of view -------------------------------------------------------------
@pytest.mark.parametrize(("noise", "seed"), [(0.0, 0), (0.02, 3), (0.02, 4)])
def test_a_crossing_box_is_estimated_and_believed_moving(noise, seed):
    """A 0.5 m box 2 m ahead of a load at rest crosses at 0.5 m/s along +x from x = -1.5, its
    front and right faces in view: after 1.5 s (until 2 s) the estimate is within 0.1 m/s of
    the truth, and the barriers take the whole of it (the belief that it moves is 1)."""
    las = laser((0.0, 0.0, 0.0), 360, 720, 6.0, noise, seed)
    per = Perception(PerceptionConfig(), OUTLINE, OUTLINE, DT)
    square = np.array([[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]])
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    truth = np.array([0.5, 0.0])
    for k in range(201):
        poly = square + np.array([-1.5 + 0.5 * k * DT, 2.0])
        rows = per.points(state, (las.scan((0.0, 0.0, 0.0), polygon_segments(poly), k),))
        track = int(rows.track[0])
        if k == 0:
            first = track
        assert track == first
        if k >= 150:
            v = per.motion.velocity(track)
            assert np.hypot(*(v - truth)) < 0.1, k
            np.testing.assert_array_equal(per.motion.barrier_velocity(track), v)
            np.testing.assert_array_equal(rows.velocity, np.tile(v, (len(rows), 1)))
    assert per.motion.velocity_std(track) < 0.1


@pytest.mark.parametrize(("noise", "seed"), [(0.0, 0), (0.02, 5), (0.02, 6)])
def test_a_plate_moving_along_its_face_is_seen_moving_by_its_ends(noise, seed):
    """A 0.6 m plate 1.2 m ahead of a load at rest slides along its own face at 0.35 m/s:
    only one face is in view, whose information (thousands per m^2 along its normal) dwarfs
    its two silhouette ends' (hundreds, along the face). The ends alone show the motion, and
    the filter takes them (docs/method.md: a box crossing the course was believed static for
    1.4 s while one follower saw only its side face); after 1 s the estimate is within
    0.1 m/s of the truth and the barriers take it whole."""
    las = laser((0.0, 0.0, math.pi / 2), 180, 181, 4.0, noise, seed)
    per = Perception(PerceptionConfig(), OUTLINE, OUTLINE, DT)
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    truth = np.array([0.35, 0.0])
    for k in range(151):
        x0 = -0.6 + 0.35 * k * DT
        plate = np.array([[[x0, 1.2], [x0 + 0.6, 1.2]]])
        rows = per.points(state, (las.scan((0.0, 0.0, 0.0), plate, k),))
        track = int(rows.track[0])
        if k == 0:
            first = track
        assert track == first
        if k >= 100:
            v = per.motion.velocity(track)
            assert np.hypot(*(v - truth)) < 0.1, (k, v)
            np.testing.assert_array_equal(per.motion.barrier_velocity(track), v)


def test_motion_update_takes_the_direction_only_an_end_observes():
    """_motion_update with a face's information along y and an end's along x: the velocity
    along x is corrected (the end is a measurement, whatever its ratio to the face's); with
    the end's part given as face information instead, x keeps its prediction (the ratio test
    of :func:`_observed`: a weak direction of nearly parallel faces is noise)."""
    from cotransport_agent.perception import _motion_update

    x, p = np.zeros(4), np.diag([1e-4, 1e-4, 0.25, 0.25])
    face = np.diag([0.0, 10000.0])
    end = np.diag([300.0, 0.0])
    eta = np.array([300.0 * 0.01, 0.0])  # the end says: 1 cm further along x
    with_end, _ = _motion_update(x, p, face + end, eta, DT, 0.0225, 2.0, 0.1, 0.0, end)
    as_face, _ = _motion_update(x, p, face + end, eta, DT, 0.0225, 2.0, 0.1, 0.0, 0.0 * end)
    assert with_end[0] > 1e-4 and with_end[2] > 1e-3  # both moved towards the end
    assert as_face[0] == 0.0 and as_face[2] == 0.0


# -- which directions the registration observes ---------------------------------------------------
def test_observed_hand_worked():
    """Both eigenvectors where the information spans the plane, the strong one alone where
    the weak one is below min_ratio of it, none without information."""
    dirs, count = _observed(np.diag([10.0, 0.5]), 0.1)  # a wall: normal along x
    assert count == 1
    np.testing.assert_allclose(np.abs(dirs[0]), [1.0, 0.0], atol=1e-12)
    dirs, count = _observed(np.diag([0.5, 10.0]), 0.1)
    assert count == 1
    np.testing.assert_allclose(np.abs(dirs[0]), [0.0, 1.0], atol=1e-12)
    dirs, count = _observed(np.diag([10.0, 2.0]), 0.1)  # a corner
    assert count == 2
    np.testing.assert_allclose(np.abs(dirs), np.eye(2), atol=1e-12)
    assert _observed(np.zeros((2, 2)), 0.1)[1] == 0
    # a wall at 30 degrees: lam = w n n^T (+ a trace of noise across)
    n = np.array([math.cos(math.radians(120)), math.sin(math.radians(120))])
    lam = 40.0 * np.outer(n, n) + 0.01 * np.eye(2)
    dirs, count = _observed(lam, 0.1)
    assert count == 1
    assert abs(float(dirs[0] @ n)) == pytest.approx(1.0, abs=1e-12)
    # an exactly square corner at any angle: equal information both ways
    t = np.array([n[1], -n[0]])
    dirs, count = _observed(25.0 * (np.outer(n, n) + np.outer(t, t)), 0.1)
    assert count == 2
    np.testing.assert_allclose(dirs @ dirs.T, np.eye(2), atol=1e-12)


def face_returns(start, tangent, count, spacing) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(tangent, dtype=float) / np.hypot(*tangent)
    pts = np.asarray(start, dtype=float) + spacing * np.arange(count)[:, None] * t
    links = np.array([(i, i + 1) for i in range(count - 1)], dtype=np.int64)
    return pts, links


def register(points, lines, offset=(0.0, 0.0)):
    """Lambda, eta and the count (no ends here, so no ends' part)."""
    return _registration(
        points,
        lines,
        np.zeros((0, 5)),
        np.zeros((0, 5)),
        np.asarray(offset, dtype=float),
        0.2,
        0.3,
        0.02**2,
        0.08,
    )[:3]


def test_wall_information_is_one_direction_and_a_corner_two():
    """The registration of a face's own returns against its keyframe: a wall's information
    is n n^T (one observed direction, its normal); a corner's spans the plane."""
    wall, wall_links = face_returns((0.0, 1.0), (1.0, 0.0), 20, 0.05)
    lines = _fit_lines(wall, wall_links, 0.06, 0.15)
    lam, eta, count = register(wall, lines)
    assert count == 20
    np.testing.assert_allclose(eta, 0.0, atol=1e-9)
    dirs, observed = _observed(lam, 0.1)
    assert observed == 1
    np.testing.assert_allclose(np.abs(dirs[0]), [0.0, 1.0], atol=1e-9)
    leg, _ = face_returns((0.95, 1.05), (0.0, 1.0), 19, 0.05)
    corner = np.concatenate([wall, leg])
    links = np.array([(i, i + 1) for i in range(len(corner) - 1)], dtype=np.int64)
    lines = _fit_lines(corner, links, 0.06, 0.15)
    assert lines.shape[0] == 2
    lam, _, _ = register(corner, lines)
    assert _observed(lam, 0.1)[1] == 2


@settings(max_examples=60, deadline=None)
@given(
    angle=fl(-math.pi, math.pi),
    normal_shift=fl(-0.1, 0.1),
    slide=fl(-0.2, 0.2),
    offset=fl(-0.05, 0.05),
)
def test_registration_recovers_the_normal_shift(angle, normal_shift, slide, offset):
    """A face's returns moved by ``normal_shift`` along its normal and ``slide`` along it: the
    registration against the keyframe (shifted by the prediction ``offset`` along the normal)
    says the offset still to apply along the normal is normal_shift - offset, whatever the
    slide (which it cannot see)."""
    t = np.array([math.cos(angle), math.sin(angle)])
    n = np.array([-t[1], t[0]])
    key, links = face_returns(2.0 * n - 0.75 * t, t, 31, 0.05)
    lines = _fit_lines(key, links, 0.06, 0.15)
    now = key + normal_shift * n + slide * t
    lam, eta, count = register(now, lines, offset * n)
    assert count >= 15  # the returns that still fall on the keyframe's face
    dirs, observed = _observed(lam, 0.1)
    assert observed == 1
    assert abs(float(dirs[0] @ n)) == pytest.approx(1.0, abs=1e-9)
    weight = float(n @ lam @ n)
    assert float(n @ eta) / weight == pytest.approx(normal_shift - offset, abs=1e-9)


# -- a slow obstacle: the detector's slower filter ------------------------------------------------
def _approach(detect: float, noise: float, seed: int, speed: float = 0.15):
    """A 0.5 m box 3 m ahead of a load at rest (default.yaml's 270-degree, 109-beam laser)
    comes straight at it at ``speed``: when the barriers first take its whole velocity, and
    the velocity they take after 4 s."""
    las = laser((0.0, 0.0, math.pi / 2), 270, 109, 4.0, noise, seed)
    cfg = PerceptionConfig(motion_detect_accel_std=detect)
    per = Perception(cfg, OUTLINE, OUTLINE, DT)
    square = np.array([[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]])
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    confirmed = None
    for k in range(401):
        poly = square + np.array([0.3, 3.0 - speed * k * DT])
        rows = per.points(state, (las.scan((0.0, 0.0, 0.0), polygon_segments(poly), k),))
        track = int(rows.track[0])
        if confirmed is None and per.motion.moving(track) >= 1.0:
            confirmed = k * DT
    return confirmed, per.motion.barrier_velocity(track)


@pytest.mark.parametrize(("noise", "seed"), [(0.0, 0), (0.02, 3), (0.02, 4)])
def test_a_slow_box_is_believed_moving_by_the_detector(noise, seed):
    """``motion_detect_accel_std``: the belief that a track moves is decided by a second,
    slower filter, whose velocity settles at a smaller standard deviation. A box at 0.15 m/s,
    under three sigma of the responsive filter's floor (about 0.055 m/s), is confirmed within
    a second and the barriers take its speed; with one filter (0) it is
    confirmed late or never (the earlier default; docs/robustness.md)."""
    truth = np.array([0.0, -0.15])
    confirmed, used = _approach(0.05, noise, seed)
    assert confirmed is not None and confirmed < 1.0
    assert np.hypot(*(used - truth)) < 0.03
    one_filter, _ = _approach(0.0, noise, seed)
    assert one_filter is None or one_filter > confirmed


def test_the_detector_leaves_a_static_box_static():
    """A box that stands still is not believed moving by the slower filter either (the
    deadband and three sigma hold for it too), noise on."""
    for seed in (7, 8):
        confirmed, used = _approach(0.05, 0.02, seed, speed=0.0)
        assert confirmed is None
        np.testing.assert_array_equal(used, [0.0, 0.0])
