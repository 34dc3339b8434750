"""Simulated laser rangefinders: ray casting against pymunk, REP-117 ranges, noise, mounts."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pymunk
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from cotransport_agent.config import LaserSpec
from cotransport_sim.geometry import cast_fan, cast_rays
from cotransport_sim.lidar import Laser
from cotransport_sim.scenario import scenario_from_dict
from cotransport_sim.world import World

coord = st.floats(-5.0, 5.0, allow_nan=False)
point = st.tuples(coord, coord)
segment = st.tuples(point, point).filter(
    lambda s: math.hypot(s[1][0] - s[0][0], s[1][1] - s[0][1]) > 1e-3
)


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def degenerate(origin: np.ndarray, d: np.ndarray, seg: np.ndarray, range_max: float) -> bool:
    """Whether ray ``origin + t d`` (unit ``d``, t in (0, range_max]) meets ``seg`` in a way
    where two correct implementations may disagree by rounding: the origin within 1e-6 of the
    segment, an endpoint within 1e-6 of the ray's line (grazing, collinear), a crossing at a
    shallow angle (nearly parallel), or a crossing within 1e-6 of range_max."""
    a, b = seg
    e = b - a
    length = float(np.hypot(*e))
    s = np.clip(np.dot(origin - a, e) / (length * length), 0.0, 1.0)
    if np.hypot(*(origin - (a + s * e))) < 1e-6:
        return True
    side_a, side_b = _cross(d, a - origin), _cross(d, b - origin)
    if min(abs(side_a), abs(side_b)) < 1e-6:
        return True
    if side_a * side_b > 0:
        return False  # the segment lies on one side of the ray's line: a clean miss
    denom = _cross(d, e)
    if abs(denom) < 1e-3 * length:
        return True
    t = _cross(a - origin, e) / denom
    return abs(t - range_max) < 1e-6


def pymunk_ranges(
    origin: np.ndarray, dirs: np.ndarray, segs: np.ndarray, range_max: float
) -> np.ndarray:
    space = pymunk.Space()
    for a, b in segs:
        space.add(pymunk.Segment(space.static_body, tuple(a), tuple(b), 0))
    out = np.full(len(dirs), np.inf)
    for k, d in enumerate(dirs):
        end = origin + range_max * d
        info = space.segment_query_first(tuple(origin), tuple(end), 0, pymunk.ShapeFilter())
        if info is not None:
            out[k] = info.alpha * range_max
    return out


@settings(max_examples=150, deadline=None)
@given(
    segs=st.lists(segment, min_size=1, max_size=6),
    origin=point,
    angles=st.lists(st.floats(-math.pi, math.pi), max_size=6),
    aims=st.lists(st.tuples(st.integers(0, 5), st.floats(0.02, 0.98)), max_size=6),
    range_max=st.floats(0.5, 15.0),
)
def test_cast_rays_agrees_with_pymunk(segs, origin, angles, aims, range_max):
    """Random rays, and rays aimed at a point of a random segment (likely hits)."""
    assume(angles or aims)
    segs = np.asarray(segs, dtype=float)
    o = np.asarray(origin, dtype=float)
    for k, frac in aims:
        a, b = segs[k % len(segs)]
        target = a + frac * (b - a)
        assume(np.hypot(*(target - o)) > 1e-3)
        angles = [*angles, math.atan2(target[1] - o[1], target[0] - o[0])]
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for d in dirs:
        for seg in segs:
            assume(not degenerate(o, d, seg, range_max))
    ours = cast_rays(o, dirs, segs, range_max)
    ref = pymunk_ranges(o, dirs, segs, range_max)
    assert ours.shape == (len(dirs),)
    np.testing.assert_array_equal(np.isinf(ours), np.isinf(ref))
    assert np.all(np.isinf(ours) == (ours == np.inf))  # a miss is +inf, never nan or -inf
    hit = np.isfinite(ref)
    event(f"beams hitting: {int(hit.sum())} of {len(dirs)}" if hit.any() else "no hits")
    np.testing.assert_allclose(ours[hit], ref[hit], rtol=0, atol=1e-9)


def test_cast_rays_hand_cases():
    # Two walls in line: the nearer one wins; one behind the origin is ignored.
    segs = np.array(
        [[[2.0, -1.0], [2.0, 1.0]], [[3.0, -1.0], [3.0, 1.0]], [[-1.0, -1.0], [-1.0, 1.0]]]
    )
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [math.cos(0.35), math.sin(0.35)]])
    r = cast_rays(np.zeros(2), dirs, segs, 10.0)
    np.testing.assert_allclose(r, [2.0, np.inf, 1.0, 2.0 / math.cos(0.35)], atol=1e-12)
    # Beyond max_range: no hit.
    assert np.all(cast_rays(np.zeros(2), dirs[:1], segs, 1.5) == np.inf)
    # No segments at all.
    assert np.all(cast_rays(np.zeros(2), dirs, np.zeros((0, 2, 2)), 10.0) == np.inf)
    # Per-beam origins (B, 2).
    origins = np.array([[0.0, 0.0], [1.5, 0.0]])
    r = cast_rays(origins, np.array([[1.0, 0.0], [1.0, 0.0]]), segs, 10.0)
    np.testing.assert_allclose(r, [2.0, 0.5], atol=1e-12)


# -- a laser facing a wall -------------------------------------------------------------------------
def wall_at(d: float, half_length: float = 50.0) -> np.ndarray:
    """A wall x = d across the laser's forward direction."""
    return np.array([[[d, -half_length], [d, half_length]]])


def make_laser(noise: float = 0.0, seed: int = 0, **spec: Any) -> Laser:
    spec.setdefault("mount", (0.0, 0.0, 0.0))
    return Laser(LaserSpec(**spec), "test/laser_0", noise, np.random.default_rng(seed))


@pytest.mark.parametrize("d", [0.7, 2.0, 3.9])
def test_wall_at_known_distance(d):
    laser = make_laser(fov_deg=180, beams=13, range_min=0.05, range_max=5.0)  # 15 deg apart
    scan = laser.scan((0.0, 0.0, 0.0), wall_at(d), stamp_ns=123)
    assert scan.ranges.dtype == np.float32
    assert scan.ranges.shape == (13,)
    assert scan.stamp_ns == 123
    angles = scan.angle_min + scan.angle_increment * np.arange(13)
    np.testing.assert_allclose(angles, np.radians(np.arange(-90, 91, 15)), atol=1e-12)
    centre = 6
    assert scan.ranges[centre] == np.float32(d)
    expected = d / np.cos(angles)
    visible = (np.abs(angles) < math.pi / 2 - 1e-9) & (expected <= 5.0)
    np.testing.assert_allclose(scan.ranges[visible], expected[visible], rtol=1e-6)
    assert np.all(scan.ranges[~visible] == np.inf)
    assert (~visible).sum() >= 2  # at least the two beams parallel to the wall miss
    # The noise-free ranges in float64.
    np.testing.assert_allclose(
        laser.true_ranges((0.0, 0.0, 0.0), wall_at(d))[visible], expected[visible], atol=1e-12
    )


def test_nothing_in_range_is_plus_inf():
    laser = make_laser(fov_deg=360, beams=64, range_max=3.0)
    scan = laser.scan((0.0, 0.0, 0.0), wall_at(3.5), stamp_ns=0)
    assert np.all(scan.ranges == np.inf)
    scan = laser.scan((0.0, 0.0, 0.0), np.zeros((0, 2, 2)), stamp_ns=0)
    assert np.all(scan.ranges == np.inf)


def test_wall_closer_than_range_min_is_minus_inf():
    laser = make_laser(fov_deg=90, beams=3, range_min=0.2, range_max=5.0)  # -45, 0, 45 deg
    scan = laser.scan((0.0, 0.0, 0.0), wall_at(0.15), stamp_ns=0)
    # 0.15 / cos(45 deg) = 0.212 > range_min: that beam still reads the wall.
    assert scan.ranges[1] == -np.inf
    np.testing.assert_allclose(scan.ranges[[0, 2]], 0.15 * math.sqrt(2.0), rtol=1e-6)
    assert scan.range_min == 0.2 and scan.range_max == 5.0


def test_noise_is_clipped_to_the_valid_interval():
    laser = make_laser(noise=0.5, seed=3, fov_deg=60, beams=41, range_min=0.5, range_max=2.0)
    for _ in range(20):
        r = laser.scan((0.0, 0.0, 0.0), wall_at(1.5), stamp_ns=0).ranges
        finite = r[np.isfinite(r)]
        assert finite.size == 41
        assert np.all((finite >= np.float32(0.5)) & (finite <= np.float32(2.0)))


# -- noise statistics ------------------------------------------------------------------------------
def box(half: float) -> np.ndarray:
    c = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)


@pytest.mark.parametrize("sigma", [0.003, 0.02])
def test_noise_statistics(sigma):
    laser = make_laser(noise=sigma, seed=42, fov_deg=360, beams=360, range_max=10.0)
    segs = box(2.0)
    pose = (0.1, -0.2, 0.3)
    truth = laser.true_ranges(pose, segs)
    assert np.all(np.isfinite(truth))
    err = np.concatenate(
        [laser.scan(pose, segs, stamp_ns=k).ranges.astype(float) - truth for k in range(20)]
    )
    assert err.size == 7200
    assert abs(err.std() / sigma - 1.0) < 0.1
    assert abs(err.mean()) < 5 * sigma / math.sqrt(err.size)
    # Independent draws per beam and per scan (no repeated noise vector).
    first, second = err[:360], err[360:720]
    assert abs(np.corrcoef(first, second)[0, 1]) < 0.2


def test_noise_is_reproducible_by_seed():
    def scans(seed: int) -> list[np.ndarray]:
        laser = make_laser(noise=0.01, seed=seed, fov_deg=270, beams=109)
        return [laser.scan((0.0, 0.0, 0.0), box(2.0), stamp_ns=k).ranges for k in range(3)]

    a, b, c = scans(5), scans(5), scans(6)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[0], a[1])  # the stream advances between scans


def test_zero_noise_reads_the_truth():
    laser = make_laser(noise=0.0, fov_deg=360, beams=90)
    r = laser.scan((0.0, 0.0, 0.0), box(2.0), stamp_ns=0).ranges
    np.testing.assert_array_equal(
        r, laser.true_ranges((0.0, 0.0, 0.0), box(2.0)).astype(np.float32)
    )


# -- mount transforms ------------------------------------------------------------------------------
def laser_world_pose(load_pose, mount):
    x, y, th = load_pose
    mx, my, myaw = mount
    return (
        x + math.cos(th) * mx - math.sin(th) * my,
        y + math.sin(th) * mx + math.cos(th) * my,
        (th + myaw),
    )


def wall_facing(lx: float, ly: float, heading: float, dist: float) -> np.ndarray:
    """A 40 m wall perpendicular to ``heading`` at ``dist`` ahead of ``(lx, ly)``."""
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    c = np.array([lx, ly]) + dist * u
    return np.array([[c - 20.0 * n, c + 20.0 * n]])


@settings(max_examples=25, deadline=None)
@given(
    load_pose=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi)),
    mount=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.4, 0.4), st.floats(-math.pi, math.pi)),
    dist=st.floats(0.5, 3.5),
)
def test_mounted_laser_on_moved_load_sees_wall(load_pose, mount, dist):
    lx, ly, heading = laser_world_pose(load_pose, mount)
    segs = wall_facing(lx, ly, heading, dist)
    laser = make_laser(mount=mount, fov_deg=90, beams=7, range_max=5.0)  # 15 deg apart
    scan = laser.scan(load_pose, segs, stamp_ns=0)
    assert scan.mount == pytest.approx(mount)
    angles = np.radians(np.arange(-45, 46, 15))
    np.testing.assert_allclose(scan.ranges, dist / np.cos(angles), rtol=1e-6)


@pytest.mark.parametrize(
    ("load_pose", "mount"),
    [
        ((0.0, 0.0, 0.0), (0.5, 0.0, 0.0)),
        ((1.0, -2.0, math.pi / 2), (0.5, 0.0, 0.0)),
        ((-1.0, 0.5, math.pi / 6), (0.0, 0.4, math.pi / 2)),
        ((2.0, 1.0, -2.5), (-0.5, -0.2, math.pi)),
    ],
)
def test_world_scan_uses_mount_and_load_pose(load_pose, mount):
    lx, ly, heading = laser_world_pose(load_pose, mount)
    a, b = wall_facing(lx, ly, heading, 2.5)[0]
    data = {
        "load": {
            "shape": {"type": "rectangle", "width": 1.0, "height": 0.8},
            "mass": 5.0,
            "initial": dict(zip(("x", "y", "theta"), load_pose, strict=True)),
        },
        "world": {"obstacles": [{"type": "segment", "points": [a.tolist(), b.tolist()]}]},
        "agents": [
            {
                "role": "follower",
                "attachments": [[0.5, 0.1], [0.5, -0.1]],
                "lasers": [{"mount": list(mount), "fov_deg": 90, "beams": 7, "range_max": 5.0}],
            }
        ],
    }
    scan = World(scenario_from_dict(data)).readings()["follower_1"].scans[0]
    assert scan.frame_id == "follower_1/laser_0"
    angles = np.radians(np.arange(-45, 46, 15))
    np.testing.assert_allclose(scan.ranges, 2.5 / np.cos(angles), rtol=1e-6)


# -- the load's own outline ------------------------------------------------------------------------
@pytest.mark.parametrize(("occludes", "expected"), [(False, 3.5), (True, 1.0)])
def test_load_occludes_lasers(occludes, expected):
    """A laser on the back edge looking forward through the 1 m long load at a wall x = 3."""
    data = {
        "sim": {"load_occludes_lasers": occludes},
        "load": {"shape": {"type": "rectangle", "width": 1.0, "height": 0.8}, "mass": 5.0},
        "world": {"obstacles": [{"type": "segment", "points": [[3.0, -3.0], [3.0, 3.0]]}]},
        "agents": [
            {
                "role": "follower",
                "attachments": [[-0.5, 0.1], [-0.5, -0.1]],
                "lasers": [{"mount": [-0.5, 0.0, 0.0], "fov_deg": 20, "beams": 3}],
            }
        ],
    }
    scan = World(scenario_from_dict(data)).readings()["follower_1"].scans[0]
    assert scan.ranges[1] == pytest.approx(expected, abs=1e-6)
    # The off-centre beams (+-10 deg) hit the front edge / wall at expected / cos(10 deg).
    np.testing.assert_allclose(
        scan.ranges[[0, 2]], expected / math.cos(math.radians(10)), rtol=1e-6
    )


@pytest.mark.parametrize(("fov", "beams"), [(360, 8), (360, 360), (270, 109), (90, 2)])
def test_beam_angles(fov, beams):
    scan = make_laser(fov_deg=fov, beams=beams).scan((0.0, 0.0, 0.0), box(2.0), stamp_ns=0)
    angles = scan.angle_min + scan.angle_increment * np.arange(beams)
    if fov == 360:
        # A full circle: evenly spaced from -pi, the last beam one step short of +pi.
        assert scan.angle_min == pytest.approx(-math.pi)
        assert scan.angle_increment == pytest.approx(2 * math.pi / beams)
        wrapped = np.round(np.mod(angles, 2 * math.pi), 9)
        assert len(set(wrapped)) == beams
    else:
        assert angles[0] == pytest.approx(-math.radians(fov) / 2)
        assert angles[-1] == pytest.approx(math.radians(fov) / 2)
    assert scan.ranges.shape == (beams,)


# -- the fan caster against the brute-force caster and pymunk -------------------------------------
@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    beams=st.integers(2, 400),
    full_circle=st.booleans(),
    segments=st.integers(0, 40),
)
def test_fan_caster_equals_brute_force(seed, beams, full_circle, segments):
    """Culling segments by range and beams by angle changes no range: the fan caster gives
    exactly what testing every beam against every segment gives (segments through or near the
    origin included)."""
    rng = np.random.default_rng(seed)
    fov = 2 * math.pi if full_circle else rng.uniform(0.1, 2 * math.pi)
    angles = (
        -math.pi + fov / beams * np.arange(beams)
        if full_circle
        else -fov / 2 + fov / (beams - 1) * np.arange(beams)
    )
    c = rng.uniform(-4, 4, (segments, 2))
    d = rng.normal(size=(segments, 2)) * rng.uniform(0.01, 3, (segments, 1))
    segs = np.stack([c - d, c + d], 1)
    if segments and rng.random() < 0.3:
        segs[0] = [[-1.0, 0.0], [1.0, 0.0]]  # through the origin's neighbourhood
    origin = (float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.1, 0.1)))
    heading, reach = float(rng.uniform(-7, 7)), float(rng.uniform(0.5, 6))
    a = heading + angles
    brute = cast_rays(np.array(origin), np.stack([np.cos(a), np.sin(a)], 1), segs, reach)
    np.testing.assert_array_equal(cast_fan(origin, heading, angles, segs, reach), brute)


def test_fan_caster_matches_pymunk_segment_queries():
    """An independent anchor: pymunk's own ray queries over the same beams."""
    rng = np.random.default_rng(5)
    c = rng.uniform(-5, 5, (32, 2))
    d = rng.normal(size=(32, 2)) * 0.5
    segs = np.stack([c - d, c + d], 1)
    space = pymunk.Space()
    for a, b in segs:
        space.add(pymunk.Segment(space.static_body, tuple(a), tuple(b), 0.0))
    angles = -math.pi + 2 * math.pi / 360 * np.arange(360)
    ours = cast_fan((0.3, -0.2), 0.4, angles, segs, 4.0)
    for k, ang in enumerate(angles):
        end = (0.3 + 4.0 * math.cos(0.4 + ang), -0.2 + 4.0 * math.sin(0.4 + ang))
        hit = space.segment_query_first((0.3, -0.2), end, 0.0, pymunk.ShapeFilter())
        if hit is None:
            assert math.isinf(ours[k])
        else:
            assert ours[k] == pytest.approx(hit.alpha * 4.0, abs=1e-9)
