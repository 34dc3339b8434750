"""From an agent's own scans to the obstacle points its barriers use (section IV-D)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from cotransport_agent.config import LaserSpec, PerceptionConfig
from cotransport_agent.perception import (
    ObstacleTracker,
    Perception,
    cluster,
    cluster_labels,
    scan_points,
)
from cotransport_msgs_py.types import LoadState, Scan
from cotransport_sim.lidar import Laser

FRAME = "follower_1/laser_0"
PROTECTED = [(-0.5, -0.4), (0.5, -0.4), (0.5, 0.4), (-0.5, 0.4), (0.0, 0.4)]


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def make_scan(ranges, angle_min, inc, rmin, rmax, mount, stamp_ns=0) -> Scan:
    return Scan(
        frame_id=FRAME,
        stamp_ns=stamp_ns,
        ranges=np.asarray(ranges, dtype=np.float32),
        angle_min=angle_min,
        angle_increment=inc,
        range_min=rmin,
        range_max=rmax,
        mount=tuple(mount),
    )


def square(cx: float, cy: float, half: float = 0.2) -> np.ndarray:
    p = np.array(
        [
            [cx - half, cy - half],
            [cx + half, cy - half],
            [cx + half, cy + half],
            [cx - half, cy + half],
        ]
    )
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


def disc(cx: float, cy: float, radius: float = 0.2, sides: int = 24) -> np.ndarray:
    """A round obstacle (regular polygon): no long face a beam can graze. (A square's face hit
    at grazing incidence can leave a gap wider than the cluster tolerance between neighbouring
    beams, so that one square legitimately yields two clusters.)"""
    a = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    p = np.stack([cx + radius * np.cos(a), cy + radius * np.sin(a)], axis=1)
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


def laser(mount=(0.0, 0.0, 0.0), beams=720, range_max=8.0) -> Laser:
    spec = LaserSpec(mount=mount, fov_deg=360, beams=beams, range_min=0.05, range_max=range_max)
    return Laser(spec, FRAME, 0.0, np.random.default_rng(0))


def world_protected(state: LoadState) -> np.ndarray:
    c, s = math.cos(state.theta), math.sin(state.theta)
    return np.array(
        [(state.x + c * px - s * py, state.y + s * px + c * py) for px, py in PROTECTED]
    )


# -- scan -> world points --------------------------------------------------------------------
@settings(max_examples=50, deadline=None)
@given(
    pose=st.tuples(fl(-5, 5), fl(-5, 5), fl(-math.pi, math.pi)),
    mount=st.tuples(fl(-1, 1), fl(-1, 1), fl(-math.pi, math.pi)),
    angle_min=fl(-math.pi, 0.0),
    inc=fl(1e-3, 0.1),
    kinds=st.lists(
        st.sampled_from(["ok", "ok", "ok", "+inf", "-inf", "nan", "far", "near"]),
        min_size=1,
        max_size=40,
    ),
    seed=st.integers(0, 2**32 - 1),
)
def test_scan_points_in_world(pose, mount, angle_min, inc, kinds, seed):
    rmin, rmax = 0.1, 6.0
    rng = np.random.default_rng(seed)
    ranges = []
    expected = []
    x, y, th = pose
    lx = x + math.cos(th) * mount[0] - math.sin(th) * mount[1]
    ly = y + math.sin(th) * mount[0] + math.cos(th) * mount[1]
    for k, kind in enumerate(kinds):
        r = {"+inf": math.inf, "-inf": -math.inf, "nan": math.nan}.get(kind)
        if kind == "ok":
            r = float(rng.uniform(rmin + 0.01, rmax - 0.01))
        elif kind == "far":
            r = rmax + 0.5
        elif kind == "near":
            r = rmin * 0.5
        ranges.append(r)
        if kind in ("ok", "-inf"):
            rr = rmin if kind == "-inf" else r
            a = th + mount[2] + angle_min + k * inc
            expected.append((lx + rr * math.cos(a), ly + rr * math.sin(a)))
    scan = make_scan(ranges, angle_min, inc, rmin, rmax, mount)
    pts = scan_points(scan, pose)
    assert pts.shape == (len(expected), 2)
    if expected:
        np.testing.assert_allclose(pts, np.array(expected), rtol=0, atol=1e-5)


def test_scan_points_hand_worked():
    """Load at (1, 2) facing +y, laser 0.5 m ahead in the load frame facing back (yaw pi):
    a beam at angle 0 with range 2 points along -y from (1, 2.5); the -inf beam at angle pi
    (pointing +y in the world) is placed at range_min."""
    scan = make_scan([2.0, np.inf, -np.inf], 0.0, math.pi / 2, 0.1, 5.0, (0.5, 0.0, math.pi))
    pts = scan_points(scan, (1.0, 2.0, math.pi / 2))
    np.testing.assert_allclose(pts, [[1.0, 0.5], [1.0, 2.5 + 0.1]], atol=1e-6)


def test_scan_of_a_wall_lies_on_the_wall():
    las = laser(mount=(0.3, -0.2, 0.7))
    wall = np.array([[[3.0, -10.0], [3.0, 10.0]]])
    pose = (0.5, 1.0, 0.4)
    scan = las.scan(pose, wall, 0)
    pts = scan_points(scan, pose)
    assert pts.shape[0] > 50
    np.testing.assert_allclose(pts[:, 0], 3.0, atol=1e-5)


def test_all_beams_empty_gives_no_points():
    scan = make_scan([np.inf] * 10, -1.0, 0.2, 0.1, 5.0, (0.0, 0.0, 0.0))
    assert scan_points(scan, (0.0, 0.0, 0.0)).shape == (0, 2)


# -- clustering --------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    centers=st.lists(st.tuples(fl(-20, 20), fl(-20, 20)), min_size=1, max_size=5),
    seed=st.integers(0, 2**32 - 1),
)
def test_clusters_separate_distant_groups(centers, seed):
    """Groups of points on short chains (spacing < tolerance) around centres >= 3 m apart."""
    cs = np.array(centers)
    d = np.hypot(*(cs[:, None] - cs[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assume(len(cs) == 1 or d.min() >= 3.0)
    rng = np.random.default_rng(seed)
    groups = []
    for c in cs:
        angle = rng.uniform(0, 2 * math.pi)
        n = int(rng.integers(1, 12))
        t = np.arange(n) * 0.1  # chained at 0.1 m < tolerance 0.3 m
        groups.append(c + np.outer(t, [math.cos(angle), math.sin(angle)]))
    pts = np.concatenate(groups)
    perm = rng.permutation(len(pts))
    out = cluster(pts[perm], 0.3)
    assert len(out) == len(cs)
    got = sorted(sorted(map(tuple, c.round(9))) for c in out)
    want = sorted(sorted(map(tuple, g.round(9))) for g in groups)
    assert got == want


def brute_force_single_linkage(points: np.ndarray, tol: float) -> np.ndarray:
    """Connected components of the graph |p_i - p_j| <= tol, numbered by first point."""
    n = len(points)
    adj = np.sum((points[:, None] - points[None]) ** 2, axis=-1) <= tol * tol
    labels = np.full(n, -1)
    for seed in range(n):
        if labels[seed] < 0:
            member = np.zeros(n, dtype=bool)
            member[seed] = True
            frontier = member.copy()
            while frontier.any():
                frontier = adj[frontier].any(axis=0) & ~member
                member |= frontier
            labels[member] = labels.max() + 1
    return labels


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 60),
    spread=st.floats(0.2, 5.0),
    ordered=st.booleans(),
)
def test_cluster_labels_equal_brute_force_single_linkage(seed, n, spread, ordered):
    """The run-then-merge clustering is exact single linkage, in scan order or any other."""
    rng = np.random.default_rng(seed)
    if ordered:  # a scan-like polyline with gaps, doubling back on itself
        steps = rng.normal(0.0, 0.12, (n, 2)) * rng.choice([1.0, 4.0], (n, 1), p=[0.8, 0.2])
        pts = np.cumsum(steps, axis=0) * spread
    else:
        pts = rng.uniform(-spread, spread, (n, 2))
    np.testing.assert_array_equal(cluster_labels(pts, 0.3), brute_force_single_linkage(pts, 0.3))


def test_cluster_is_single_linkage():
    pts = np.array([[0.0, 0.0], [0.25, 0.0], [0.5, 0.0], [0.75, 0.0], [1.2, 0.0]])
    out = cluster(pts, 0.3)
    assert sorted(len(c) for c in out) == [1, 4]  # chained points join; the 0.45 m gap splits
    assert cluster(np.zeros((0, 2)), 0.3) == []


def test_two_separated_obstacles_give_two_tracks():
    las = laser()
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    segs = np.concatenate([square(2.5, 0.0), square(-1.0, 3.0)])
    per = Perception(PerceptionConfig(), PROTECTED)
    out = per.update(state, (las.scan((0, 0, 0), segs, 0),))
    assert len({o.track for o in out}) == 2
    assert len(out) == 2 * len(PROTECTED)


# -- tracking ----------------------------------------------------------------------------------
def test_tracks_keep_ids_across_small_motions_and_renew_after_leaving_view():
    las = laser(range_max=4.0)
    a, b = square(2.5, 0.0), square(-1.0, 2.5)
    per = Perception(PerceptionConfig(track_gate_m=0.5), PROTECTED)

    def ids_at(x: float, segs: np.ndarray) -> dict[str, int]:
        state = LoadState(x, 0.0, 0.0, 0.0, 0.0, 0.0)
        out = per.update(state, (las.scan((x, 0.0, 0.0), segs, 0),))
        ids: dict[str, int] = {}
        for o in out:
            name = "a" if o.position[0] > 1.5 else "b"
            assert ids.setdefault(name, o.track) == o.track
        return ids

    both = np.concatenate([a, b])
    first = ids_at(0.0, both)
    assert set(first) == {"a", "b"} and first["a"] != first["b"]
    for k in range(1, 6):  # the load moves 5 cm per step: same obstacles, same ids
        assert ids_at(0.05 * k, both) == first
    gone = ids_at(0.3, b)  # obstacle a leaves view ...
    assert gone == {"b": first["b"]}
    back = ids_at(0.3, both)  # ... and comes back: a new id, b keeps its own
    assert back["b"] == first["b"]
    assert back["a"] not in (first["a"], first["b"])
    # out of range (beyond range_max) is out of view too
    far = ids_at(-3.0, both)  # a is now 5.5 m away
    assert "a" not in far


def test_tracker_moves_a_track_with_its_obstacle():
    tr = ObstacleTracker(PerceptionConfig(track_gate_m=0.5))
    c1 = [np.array([[0.0, 0.0], [0.1, 0.0]]), np.array([[5.0, 5.0]])]
    t1 = tr.update(c1)
    assert [t.id for t in t1] == [0, 1]
    c2 = [np.array([[5.2, 5.1]]), np.array([[0.3, 0.0], [0.4, 0.0]])]  # order swapped
    t2 = tr.update(c2)
    assert [t.id for t in t2] == [1, 0]
    t3 = tr.update([np.array([[9.0, 9.0]])])  # beyond the gate of every track: a new one
    assert [t.id for t in t3] == [2]


# -- nearest points per track and protected point ----------------------------------------------
def scan_world_points(las: Laser, pose, segs) -> np.ndarray:
    """Brute force: every finite beam's world point, from the noise-free ranges."""
    r = las.true_ranges(pose, segs)
    lx, ly, lth = las.world_pose(pose)
    a = lth + las.angles
    ok = np.isfinite(r)
    return np.stack([lx + r[ok] * np.cos(a[ok]), ly + r[ok] * np.sin(a[ok])], axis=1)


@settings(max_examples=20, deadline=None)
@given(
    pose=st.tuples(fl(-1, 1), fl(-1, 1), fl(-math.pi, math.pi)),
    base=fl(-math.pi, math.pi),
    obstacles=st.lists(st.tuples(fl(-0.3, 0.3), fl(1.8, 6.0)), min_size=1, max_size=4),
)
@example(  # two beams on the far obstacle's face tie for nearest
    pose=(0.0, 0.0, 2.14491007200781),
    base=0.0,
    obstacles=[(0.0, 2.0), (0.0, 2.0), (-0.027061834038625776, 5.104293890577877), (0.0, 2.0)],
)
def test_nearest_points_match_brute_force(pose, base, obstacles):
    """Up to 4 round obstacles around the load at bearings >= pi/2 - 0.6 apart: separated,
    none overlapping the load, none hiding another."""
    k = len(obstacles)
    cs = np.array(
        [
            (
                pose[0] + r * math.cos(base + i * 2 * math.pi / k + j),
                pose[1] + r * math.sin(base + i * 2 * math.pi / k + j),
            )
            for i, (j, r) in enumerate(obstacles)
        ]
    )
    las = laser(mount=(0.1, 0.0, 0.3))
    segs = np.concatenate([disc(*c) for c in cs])
    state = LoadState(pose[0], pose[1], pose[2], 0.0, 0.0, 0.0)
    per = Perception(
        PerceptionConfig(max_obstacles=12, nearest="points", point_smoothing=1.0), PROTECTED
    )
    out = per.update(state, (las.scan(pose, segs, 0),))
    pts = scan_world_points(las, pose, segs)
    owner = np.argmin(np.hypot(*(pts[:, None] - cs[None]).transpose(2, 0, 1)), axis=1)
    prot = world_protected(state)
    visible = sorted(set(owner.tolist()))
    assert len({o.track for o in out}) == len(visible)
    assert len(out) == len(visible) * len(PROTECTED)
    for o in out:
        which = int(np.argmin(np.hypot(*(cs - o.position).T)))
        mine = pts[owner == which]
        dist = np.hypot(*(mine - prot[o.point]).T)
        assert o.distance == pytest.approx(dist.min(), abs=1e-5)
        # the nearest point, or one as near within the tolerance (the scan's float32 ranges
        # may break a tie between two beams on a face differently from the float64 ones here)
        tied = mine[dist <= dist.min() + 1e-5]
        assert np.hypot(*(tied - o.position).T).min() <= 1e-5
        assert o.distance == pytest.approx(float(np.hypot(*(o.position - prot[o.point]))))
    # nearest tracks first
    track_min = []
    for o in out:
        if not track_min or track_min[-1][0] != o.track:
            track_min.append([o.track, o.distance])
        track_min[-1][1] = min(track_min[-1][1], o.distance)
    mins = [m for _, m in track_min]
    assert mins == sorted(mins)


def test_max_obstacles_keeps_the_nearest_tracks():
    las = laser()
    centers = [(4.0, 0.0), (0.0, 2.0), (-3.0, 0.0), (0.0, -5.0)]  # nearest: 2nd, 3rd
    segs = np.concatenate([square(*c) for c in centers])
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    per = Perception(PerceptionConfig(max_obstacles=2), PROTECTED)
    out = per.update(state, (las.scan((0, 0, 0), segs, 0),))
    kept = {int(np.argmin([math.dist(o.position, c) for c in centers])) for o in out}
    assert kept == {1, 2}
    assert len(out) == 2 * len(PROTECTED)


def test_activation_range_ignores_distant_points():
    las = laser()
    segs = np.concatenate([square(2.0, 0.0), square(-4.5, 0.0)])
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    per = Perception(PerceptionConfig(activation_range_m=2.0), PROTECTED)
    out = per.update(state, (las.scan((0, 0, 0), segs, 0),))
    assert out and all(o.position[0] > 1.0 for o in out)


def test_no_scans_no_obstacles():
    per = Perception(PerceptionConfig(), PROTECTED)
    assert per.update(LoadState(0, 0, 0, 0, 0, 0), ()) == []


# -- the scanned surface and the per-barrier smoothing (beyond the paper) -------------------------
def test_nearest_on_polyline_hand_worked():
    from cotransport_agent.perception import nearest_on_polyline

    pts = np.array([[0.0, 1.0], [2.0, 1.0], [2.0, 3.0]])
    seg = np.array([[0, 1], [1, 2]])
    q = np.array([[1.0, 0.0], [3.0, 2.0], [-1.0, 1.0], [2.5, 0.5]])
    best, dist = nearest_on_polyline(q, pts, seg)
    np.testing.assert_allclose(best, [[1.0, 1.0], [2.0, 2.0], [0.0, 1.0], [2.0, 1.0]])
    np.testing.assert_allclose(dist, [1.0, 1.0, 1.0, math.hypot(0.5, 0.5)])
    # without segments only the points count
    best, dist = nearest_on_polyline(q[:1], pts, np.zeros((0, 2), dtype=int))
    assert dist[0] == pytest.approx(math.sqrt(2.0))


def test_surface_distance_to_a_wall_is_continuous_and_exact():
    """A load sliding along a long wall: the surface distance equals the true distance to the
    wall within the laser's rounding (float32), while the nearest return is off by up to half
    a beam spacing squared; and it changes smoothly from step to step."""
    wall = np.array([[[-5.0, 1.0], [5.0, 1.0]]])
    las = laser(mount=(0.0, 0.0, math.pi / 2), beams=73, range_max=4.0)
    protected = np.array([[0.0, 0.0]])
    surf = Perception(PerceptionConfig(point_smoothing=1.0), protected)
    pts_mode = Perception(PerceptionConfig(nearest="points", point_smoothing=1.0), protected)
    prev = None
    for k in range(40):
        x = 0.01 * k
        state = LoadState(x, 0.0, 0.0, 0.0, 0.0, 0.0)
        scan = las.scan((x, 0.0, 0.0), wall, 0)
        d_surf = surf.update(state, (scan,))[0].distance
        d_pts = pts_mode.update(state, (scan,))[0].distance
        assert d_surf == pytest.approx(1.0, abs=1e-5)
        assert d_pts >= d_surf - 1e-9
        if prev is not None:
            assert abs(d_surf - prev) < 1e-5
        prev = d_surf


def test_point_smoothing_low_passes_a_fixed_feature():
    """gain g: the obstacle point moves g of the way to each new measurement."""
    protected = np.array([[0.0, 0.0]])
    per = Perception(PerceptionConfig(point_smoothing=0.25), protected)
    las = laser(mount=(0.0, 0.0, 0.0), beams=361, range_max=4.0)
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    first = per.update(state, (las.scan((0, 0, 0), square(2.0, 0.0, 0.2), 0),))
    x0 = first[0].position[0]
    moved = per.update(state, (las.scan((0, 0, 0), square(2.1, 0.0, 0.2), 0),))
    assert moved[0].track == first[0].track
    assert moved[0].position[0] == pytest.approx(x0 + 0.25 * 0.1, abs=1e-4)
    assert moved[0].distance == pytest.approx(np.hypot(*moved[0].position))


@pytest.mark.parametrize("hold", [0, 3])
def test_an_empty_scan_is_a_dropout_held_for_dropout_hold_steps(hold):
    """An empty scan (no beams: a dropout) keeps that laser's last scan, in the world frame, for
    ``dropout_hold_steps`` steps; then, or with 0, it means no obstacles."""
    import dataclasses

    las = laser()
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    scan = las.scan((0, 0, 0), square(2.0, 0.0), 0)
    empty = dataclasses.replace(scan, ranges=np.zeros(0, dtype=np.float32))
    per = Perception(PerceptionConfig(dropout_hold_steps=hold, point_smoothing=1.0), PROTECTED)
    first = per.update(state, (scan,))
    assert first
    for _ in range(hold):
        held = per.update(state, (empty,))
        assert [(o.track, o.point) for o in held] == [(o.track, o.point) for o in first]
        np.testing.assert_array_equal([o.position for o in held], [o.position for o in first])
    assert per.update(state, (empty,)) == []


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 40),
    st.integers(1, 4),
    st.floats(0.0, 3.0),
    st.integers(0, 2**31 - 1),
)
def test_near_returns_equals_the_masked_selection(n, q, reach, seed) -> None:
    """The compiled activation filter keeps exactly the returns within ``reach`` of a
    protected point, and exactly the surface links with both ends kept, renumbered."""
    from cotransport_agent.perception import _near_returns

    rng = np.random.default_rng(seed)
    pts = rng.uniform(-3, 3, (n, 2))
    prot = rng.uniform(-1, 1, (q, 2))
    seg = np.array([(i, i + 1) for i in range(n - 1) if rng.random() < 0.7], np.int64)
    seg = seg.reshape(-1, 2)
    dmin = np.sqrt(np.min(np.sum((pts[:, None] - prot[None]) ** 2, axis=-1), axis=1))
    near = dmin <= reach
    index = np.cumsum(near) - 1
    want_seg = index[seg[near[seg].all(axis=1)]] if seg.size else seg
    got_pts, got_seg = _near_returns(pts, seg, prot, reach)
    np.testing.assert_array_equal(got_pts, pts[near])
    np.testing.assert_array_equal(got_seg, want_seg.reshape(-1, 2))
