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


def paper_points(**kw) -> PerceptionConfig:
    """The paper's reading (section IV-D): one row per protected point, its obstacle point
    the nearest return, unfiltered, static within a step."""
    base = dict(
        geometry="points",
        nearest="points",
        point_filter_s=0.0,
        fusion_s=0.0,
        obstacle_motion="static",
        memory_s=0.0,
    )
    return PerceptionConfig(**{**base, **kw})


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
    # geometry: outline (the default) of the 5 protected points in order: 5 vertex rows, then
    # 5 edge rows (the closed polygon's edges) per track
    assert per.rows_per_track == 5 + 5
    out = per.update(state, (las.scan((0, 0, 0), segs, 0),))
    assert len({o.track for o in out}) == 2
    assert len(out) == 2 * 10
    for t in {o.track for o in out}:
        assert [o.point for o in out if o.track == t] == list(range(10))
    # geometry: points, one row per protected point
    per = Perception(paper_points(), PROTECTED)
    assert per.rows_per_track == len(PROTECTED)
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
    per = Perception(paper_points(max_obstacles=12), PROTECTED)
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
    assert len(out) == 2 * per.rows_per_track == 2 * (5 + 5)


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
    surf = Perception(paper_points(nearest="surface"), protected)
    pts_mode = Perception(paper_points(), protected)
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


def test_point_filter_low_passes_a_fixed_feature():
    """``point_filter_s`` = tau: each row's obstacle point goes through an alpha-beta filter,
    alpha = 1 - exp(-dt / tau), beta = alpha^2 / (2 - alpha): with q = p + dt c the
    prediction (a static obstacle: no velocity; a nearest return slides on no face), r = m - q
    the residual of the measurement m, p <- q + alpha r and c <- c + beta r / dt; but a
    measurement nearer to the load than q by more than 3 range_std is taken as it is
    (p <- m, c <- 0). Here: the nearest return of a square's face at x = 1.8 or 1.9, seen by
    the beam at angle 0, from a protected point at the origin."""
    dt, tau, jump = 0.01, 0.05, 3 * 0.02
    protected = np.array([[0.0, 0.0]])
    per = Perception(paper_points(point_filter_s=tau, range_std=0.02), protected, dt=dt)
    las = laser(beams=360, range_max=4.0)  # beam 180 at angle 0
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    tracks = set()

    def step(face: float) -> float:
        (row,) = per.update(state, (las.scan((0, 0, 0), square(face + 0.2, 0.0, 0.2), 0),))
        tracks.add(row.track)
        assert row.position[1] == pytest.approx(0.0, abs=1e-9)
        assert row.distance == pytest.approx(float(np.hypot(*row.position)), abs=1e-12)
        return float(row.position[0])

    # hand-worked: alpha = 1 - exp(-0.2) = 0.1812692, beta = alpha^2 / (2 - alpha) = 0.0180667
    assert per.gain == pytest.approx(0.18126925, abs=1e-8)
    assert per.beta == pytest.approx(0.01806674, abs=1e-8)
    assert step(1.8) == pytest.approx(1.8, abs=1e-6)  # a new track: its nearest return
    # the face recedes by 0.1 m: p1 = 1.8 + alpha 0.1, c1 = beta 0.1 / dt = 0.1806674 m/s;
    # q2 = p1 + dt c1 = 1.8199336, p2 = q2 + alpha (1.9 - q2) = 1.8344472 (c2 = 0.3253213)
    assert step(1.9) == pytest.approx(1.8181269, abs=1e-6)
    assert step(1.9) == pytest.approx(1.8344472, abs=1e-6)
    # it comes back, but only 1.8377004 - 1.8 = 0.037 < 3 range_std nearer than the
    # prediction q3 = 1.8344472 + dt 0.3253213: filtered, p3 = q3 + alpha (1.8 - q3)
    assert step(1.8) == pytest.approx(1.8308665, abs=1e-6)

    # the same law, re-implemented here, over a longer run
    alpha = 1.0 - math.exp(-dt / tau)
    beta = alpha**2 / (2.0 - alpha)
    p, c = 1.8, 0.0
    for m in (1.9, 1.9, 1.8):
        q = p + dt * c
        p, c = q + alpha * (m - q), c + beta * (m - q) / dt
    assert p == pytest.approx(1.8308665, abs=1e-6)
    faces = [1.9] * 10 + [1.8, 1.8] + [1.9] * 100 + [1.88]
    got, want, taken = [], [], []
    for k, m in enumerate(faces):
        got.append(step(m))
        q = p + dt * c
        if m > q - jump:
            p, c = q + alpha * (m - q), c + beta * (m - q) / dt
        else:
            p, c = m, 0.0
            taken.append(k)
        want.append(p)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert tracks == {0}
    # the one measurement taken at once: the face back at 1.8 after ten steps at 1.9 (the
    # prediction then near 1.918, 0.118 farther); its correction velocity (0.55 m/s) is
    # dropped, so the next step with the same face stays at 1.8 (kept, it would be 1.8045)
    assert taken == [10]
    assert got[9] > 1.8 + jump
    assert got[10] == pytest.approx(1.8, abs=1e-6)
    assert got[11] == pytest.approx(1.8, abs=1e-6)
    # after 1 s (20 tau) of the fixed face at 1.9 the point has converged to it ...
    assert got[-2] == pytest.approx(1.9, abs=1e-5)
    # ... and a 2 cm approach, within 3 range_std, is low-passed: 1.9 - alpha 0.02
    assert got[-1] == pytest.approx(1.9 - alpha * 0.02, abs=1e-5)
    # tau = 0: no filter, every step its nearest return as it is
    raw = Perception(paper_points(point_filter_s=0.0), protected, dt=dt)
    assert raw.gain == 1.0 and raw.beta == 0.0
    for face in (1.8, 1.9, 1.8, 1.85):
        scan = las.scan((0, 0, 0), square(face + 0.2, 0.0, 0.2), 0)
        assert raw.update(state, (scan,))[0].position[0] == pytest.approx(face, abs=1e-6)


@pytest.mark.parametrize("hold", [0, 3])
def test_an_empty_scan_is_a_dropout_held_for_dropout_hold_steps(hold):
    """An empty scan (no beams: a dropout) keeps that laser's last scan, in the world frame, for
    ``dropout_hold_steps`` steps; then, or with 0, it means no obstacles."""
    import dataclasses

    las = laser()
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    scan = las.scan((0, 0, 0), square(2.0, 0.0), 0)
    empty = dataclasses.replace(scan, ranges=np.zeros(0, dtype=np.float32))

    def rows(out):
        return [(o.track, o.point) for o in out], np.array([o.position for o in out])

    # the default pipeline (outline rows, faces, filter, tracked motion): a held step is the
    # step the last scan itself would give, to the bit
    # (memory_s: 0; a dropout carries no beam, so the memory of static returns would keep
    # the obstacle beyond the hold, for memory_s: tested below)
    per = Perception(PerceptionConfig(dropout_hold_steps=hold, memory_s=0.0), PROTECTED)
    twin = Perception(PerceptionConfig(dropout_hold_steps=hold, memory_s=0.0), PROTECTED)
    first = per.update(state, (scan,))
    assert first and len(first) == per.rows_per_track
    twin.update(state, (scan,))
    for _ in range(hold):
        held, again = rows(per.update(state, (empty,))), rows(twin.update(state, (scan,)))
        assert held[0] == again[0] == rows(first)[0]
        np.testing.assert_array_equal(held[1], again[1])
        np.testing.assert_allclose(held[1], rows(first)[1], rtol=0, atol=1e-9)
    assert per.update(state, (empty,)) == []
    # the paper's reading, the load moving on during the dropout: the held returns stay where
    # the last scan saw them in the world; each row is the nearest of them (brute force)
    paper = Perception(paper_points(dropout_hold_steps=hold), PROTECTED)
    assert paper.update(state, (scan,))
    seen = scan_points(scan, (0.0, 0.0, 0.0))
    for k in range(1, hold + 1):
        moved = LoadState(0.05 * k, 0.02 * k, 0.03 * k, 0.0, 0.0, 0.0)
        out = paper.update(moved, (empty,))
        assert [o.point for o in out] == list(range(len(PROTECTED)))
        for o, q in zip(out, world_protected(moved), strict=True):
            d = np.hypot(*(seen - q).T)
            np.testing.assert_array_equal(o.position, seen[int(np.argmin(d))])
            assert o.distance == pytest.approx(d.min(), abs=1e-12)
    moved = LoadState(0.05 * (hold + 1), 0.0, 0.0, 0.0, 0.0, 0.0)
    assert paper.update(moved, (empty,)) == []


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


# -- memory of static obstacles out of view (memory_s) -------------------------------------------
def test_in_view_hand_worked():
    """A point is forgotten where a beam of the scan points at it within range (a return or
    +inf there); out of the field of view, beyond range or on a beam with no valid reading it
    is kept."""
    from cotransport_agent.perception import _in_view

    # a laser at the load's centre facing +x, 5 beams over [-pi/4, pi/4], range 2 m
    inc = math.pi / 8
    ranges = np.array([1.0, np.inf, np.nan, -np.inf, 0.5])
    pts = np.array(
        [
            [1.5 * math.cos(-math.pi / 4), 1.5 * math.sin(-math.pi / 4)],  # beam 0, behind
            [1.0 * math.cos(-math.pi / 8), 1.0 * math.sin(-math.pi / 8)],  # beam 1: free (+inf)
            [1.0, 0.0],  # beam 2: NaN, no reading
            [1.0 * math.cos(math.pi / 8), 1.0 * math.sin(math.pi / 8)],  # beam 3: -inf
            [-1.0, 0.0],  # behind the laser: out of the field of view
            [2.5, 0.0],  # beyond range_max
            [0.4 * math.cos(math.pi / 4), 0.4 * math.sin(math.pi / 4)],  # beam 4, before
            [math.cos(math.pi / 4 + 0.6 * inc), math.sin(math.pi / 4 + 0.6 * inc)],  # past beam 4
        ]
    )
    keep = np.ones(len(pts), dtype=bool)
    _in_view(pts, keep, ranges, 2.0, -math.pi / 4, inc, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert keep.tolist() == [False, False, True, True, True, True, False, True]
    # the same seen from a moved, turned load through a mounted laser: the same answer
    x, y, th, mount = 1.0, -2.0, 0.7, (0.3, 0.1, -0.4)
    c, s = math.cos(th), math.sin(th)
    lx, ly = x + c * mount[0] - s * mount[1], y + s * mount[0] + c * mount[1]
    yaw = th + mount[2]
    moved = np.stack(
        [
            lx + math.cos(yaw) * pts[:, 0] - math.sin(yaw) * pts[:, 1],
            ly + math.sin(yaw) * pts[:, 0] + math.cos(yaw) * pts[:, 1],
        ],
        axis=1,
    )
    keep = np.ones(len(pts), dtype=bool)
    _in_view(moved, keep, ranges, 2.0, -math.pi / 4, inc, x, y, th, *mount)
    assert keep.tolist() == [False, False, True, True, True, True, False, True]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 60), st.integers(0, 20), fl(0.01, 0.5), st.integers(0, 2**31 - 1))
def test_spaced_keeps_points_apart_and_covers_the_rest(n, m, spacing, seed):
    """The points added to the memory are at least ``spacing`` from it and from each other,
    and every point left out lies within ``spacing`` of a kept or remembered one."""
    from cotransport_agent.perception import _spaced

    rng = np.random.default_rng(seed)
    pts, mem = rng.uniform(0, 1, (n, 2)), rng.uniform(0, 1, (m, 2))
    new = _spaced(pts, mem, spacing)
    both = np.concatenate([mem, new])
    for i, p in enumerate(new):
        d = np.hypot(*(both - p).T)
        d[m + i] = np.inf
        assert d.min() >= spacing
    for p in pts:
        assert np.hypot(*(both - p).T).min() < spacing or any((new == p).all(axis=1))


def half_view_laser() -> Laser:
    """A laser at the load's centre with a 180-degree field of view facing +x."""
    spec = LaserSpec(mount=(0.0, 0.0, 0.0), fov_deg=180, beams=181, range_min=0.05, range_max=4.0)
    return Laser(spec, FRAME, 0.0, np.random.default_rng(0))


def turned(per: Perception, las: Laser, theta: float, segs) -> list:
    state = LoadState(0.0, 0.0, theta, 0.0, 0.0, 0.0)
    return per.update(state, (las.scan((0.0, 0.0, theta), segs, 0),))


def test_a_static_obstacle_out_of_view_is_remembered_for_memory_s():
    """A post that leaves the field of view as the load turns keeps its track and its
    barrier rows, where it was, for ``memory_s``; then it is forgotten. With ``memory_s: 0``
    (the paper) it is gone as soon as it leaves view."""
    las = half_view_laser()
    segs = square(0.0, 1.2, 0.1)  # a post to the load's left, 1 m from its side
    dt = 0.01
    per = Perception(PerceptionConfig(memory_s=0.5), PROTECTED, dt=dt)
    paper = Perception(PerceptionConfig(memory_s=0.0), PROTECTED, dt=dt)
    seen = [turned(per, las, 0.0, segs) for _ in range(20)]
    assert {o.track for o in seen[-1]} == {seen[0][0].track}
    before = min(o.distance for o in seen[-1])
    assert turned(paper, las, 0.0, segs)
    # the load turns by 50 degrees: the post is now behind the laser's field of view
    out = turned(per, las, -0.9, segs)
    assert (
        las.scan((0.0, 0.0, -0.9), segs, 0).ranges.size
        and not np.isfinite(las.scan((0.0, 0.0, -0.9), segs, 0).ranges).any()
    )
    assert turned(paper, las, -0.9, segs) == []
    assert {o.track for o in out} == {seen[0][0].track}
    # the post is where it was: its nearest point is as far from the (turned) outline as the
    # outline's geometry says (within the laser's 1 cm spacing of remembered returns)
    c, s = math.cos(-0.9), math.sin(-0.9)
    outline = np.array(PROTECTED) @ np.array([[c, s], [-s, c]])
    post = np.array([[x, y] for x in np.linspace(-0.1, 0.1, 21) for y in (1.1,)])
    true = min(np.hypot(*(outline - p).T).min() for p in post)
    assert min(o.distance for o in out) == pytest.approx(true, abs=0.03)
    assert before > 0
    steps = round(0.5 / dt)
    for _ in range(steps - 2):
        assert turned(per, las, -0.9, segs)
    for _ in range(3):
        last = turned(per, las, -0.9, segs)
    assert last == []


def test_a_remembered_point_is_forgotten_once_a_beam_shows_it_gone():
    """The post leaves view, is removed, and the load turns back: the beams now pass through
    where it was, and no barrier of it is left."""
    las = half_view_laser()
    segs = square(0.0, 1.2, 0.1)
    per = Perception(PerceptionConfig(memory_s=5.0), PROTECTED)
    for _ in range(10):
        turned(per, las, 0.0, segs)
    assert turned(per, las, -0.9, segs)  # remembered
    empty = np.zeros((0, 2, 2))
    assert turned(per, las, -0.9, empty)  # still out of view, still remembered
    assert turned(per, las, 0.0, empty) == []  # in view again: the scan shows it gone


def test_moving_obstacles_are_not_remembered():
    """Only a track whose moving belief is 0 is remembered: a moving obstacle out of view
    could be anywhere."""
    las = half_view_laser()
    segs = square(0.0, 1.2, 0.1)
    per = Perception(PerceptionConfig(memory_s=5.0), PROTECTED)
    per.motion.moving = lambda track: 1.0
    for _ in range(10):
        turned(per, las, 0.0, segs)
    assert per.memory.shape[0] == 0
    assert turned(per, las, -0.9, segs) == []


def test_memory_forgets_points_beyond_memory_range():
    las = half_view_laser()
    segs = square(0.0, 1.2, 0.1)
    per = Perception(PerceptionConfig(memory_s=5.0, memory_range_m=1.0), PROTECTED)
    for _ in range(10):
        turned(per, las, 0.0, segs)
    assert turned(per, las, -0.9, segs)
    # the load moves 1.5 m away (along -y, the post now behind it and out of view)
    state = LoadState(0.0, -1.5, -0.9, 0.0, 0.0, 0.0)
    assert per.update(state, (las.scan((0.0, -1.5, -0.9), segs, 0),)) == []


def test_a_dropout_beyond_its_hold_keeps_the_remembered_obstacle():
    """An empty scan shows nothing of where the obstacle was: the memory keeps it."""
    import dataclasses

    las = laser()
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    scan = las.scan((0, 0, 0), square(1.2, 0.0), 0)  # within memory_range_m of the load
    empty = dataclasses.replace(scan, ranges=np.zeros(0, dtype=np.float32))
    per = Perception(PerceptionConfig(dropout_hold_steps=0, memory_s=1.0), PROTECTED)
    first = per.update(state, (scan,))
    again = per.update(state, (empty,))
    assert {o.track for o in again} == {o.track for o in first}
    assert min(o.distance for o in again) == pytest.approx(min(o.distance for o in first), abs=0.03)
    assert per.update(state, (scan,))  # seen again: the live track, the memory forgotten
    assert per.memory.shape[0] <= 40  # only this step's returns, spaced, until the next scan


@pytest.mark.parametrize(("hz", "scans"), [(100.0, 11), (20.0, 3), (10.0, 2)])
def test_scan_fusion_keeps_fusion_s_of_scans_at_any_rate(hz, scans):
    """``fusion_s`` = 0.1 s: a face is refitted with the returns of the scans of the last
    0.1 s, round(0.1 hz) + 1 scans with the current one; the fused memory never holds more
    (at 10 Hz it used to keep every scan since the track appeared)."""
    per = Perception(PerceptionConfig(fusion_s=0.1, memory_s=0.0), PROTECTED, dt=1.0 / hz)
    assert per.fusion_scans == scans
    las = laser()
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    scan = las.scan((0, 0, 0), square(2.0, 0.0), 0)
    per_scan = scan_points(scan, (0.0, 0.0, 0.0)).shape[0]
    for k in range(3 * scans):
        assert per.update(state, (scan,))
        ((fused, counts),) = per._fused.values()
        assert len(counts) == min(k + 1, scans - 1)
        assert fused.shape == (sum(counts), 2)
        assert set(counts) == {per_scan}
