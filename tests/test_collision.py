"""Load-obstacle contacts and clearance: collision events, no tunnelling, analytic distances."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_msgs_py.types import Wrench
from cotransport_sim.geometry import polygon_segments_distance
from cotransport_sim.scenario import scenario_from_dict
from cotransport_sim.world import Truth, World

HALF_W, HALF_H = 0.5, 0.4  # the 1.0 x 0.8 load


def world_with(
    obstacles: list[dict[str, Any]] | None = None,
    moving: list[dict[str, Any]] | None = None,
    **initial: float,
) -> World:
    data = {
        "load": {
            "shape": {"type": "rectangle", "width": 2 * HALF_W, "height": 2 * HALF_H},
            "mass": 20.0,
            "initial": initial,
        },
        "world": {"obstacles": obstacles or [], "moving_obstacles": moving or []},
        "agents": [{"role": "follower", "attachments": [[0.5, 0.1], [0.5, -0.1]]}],
    }
    return World(scenario_from_dict(data))


WALL_X = 1.5
WALL = {"type": "segment", "points": [[WALL_X, -2.0], [WALL_X, 2.0]]}


def push(world: World, force: float, steps: int) -> list[Truth]:
    out = []
    for _ in range(steps):
        world.step({"follower_1": Wrench(force, 0.0, 0.0)})
        out.append(world.truth())
    return out


# -- pushing into a wall ---------------------------------------------------------------------------
def test_push_into_wall_is_one_collision_and_no_pass_through():
    world = world_with([WALL])
    first = world.truth()
    assert first.collisions == 0 and not first.in_contact
    assert first.min_clearance == pytest.approx(WALL_X - HALF_W, abs=1e-12)
    truths = push(world, 200.0, 200)  # a = 10 m/s^2: reaches the wall at t ~ 0.45 s

    # Before contact the clearance is the analytic gap 1.0 - x(t).
    for k, tr in enumerate(truths[:40]):
        t = (k + 1) / 100
        assert tr.min_clearance == pytest.approx(1.0 - 5.0 * t * t, abs=1e-9)
        assert not tr.in_contact and tr.collisions == 0

    touching = [tr for tr in truths if tr.in_contact]
    assert touching, "the load never touched the wall"
    assert truths[-1].in_contact  # still pushed against it
    assert truths[-1].collisions == 1  # one contact that began once
    assert min(tr.min_clearance for tr in truths) <= 1e-9
    # The load stops at the wall instead of passing through it.
    outline_max_x = max(tr.state.x + HALF_W for tr in truths)
    assert outline_max_x < WALL_X + 0.05
    assert all(tr.state.x < WALL_X for tr in truths)
    assert abs(truths[-1].state.vx) < 1e-6
    assert truths[-1].state.y == pytest.approx(0.0, abs=1e-9)
    assert truths[-1].state.theta == pytest.approx(0.0, abs=1e-9)


def test_separation_ends_contact_and_a_new_contact_counts_again():
    world = world_with([WALL])
    push(world, 200.0, 70)
    assert world.truth().in_contact and world.truth().collisions == 1
    push(world, -200.0, 20)  # pull 0.2 m back off the wall (then moving away at 2 m/s)
    assert not world.truth().in_contact
    assert world.truth().min_clearance > 0.1
    assert world.truth().collisions == 1
    truths = push(world, 200.0, 80)  # turns round and hits it again at t ~ 0.4 s
    assert truths[-1].in_contact
    assert truths[-1].collisions == 2


def test_load_resting_against_wall_under_constant_push_stays_put():
    world = world_with([WALL])
    truths = push(world, 200.0, 300)
    assert all(tr.in_contact for tr in truths[100:])
    x_1s, x_3s = truths[99].state.x, truths[-1].state.x
    assert abs(x_3s - x_1s) < 1e-4  # at rest against the wall, not creeping into it


def test_face_contact_with_a_box_counts_once():
    box = {"type": "polygon", "points": [[1.5, -0.3], [2.5, -0.3], [2.5, 0.3], [1.5, 0.3]]}
    world = world_with([box])
    truths = push(world, 100.0, 200)
    assert truths[-1].in_contact
    assert truths[-1].collisions == 1


# -- parallel motion never touches -----------------------------------------------------------------
@pytest.mark.parametrize(("gap", "theta"), [(0.05, 0.0), (0.6, 0.0), (0.3, 0.4), (1.0, -1.2)])
def test_moving_parallel_to_wall_keeps_analytic_clearance(gap, theta):
    # Top of the rotated outline: max over vertices of y = +-0.5 sin(th) +- 0.4 cos(th).
    top = HALF_W * abs(math.sin(theta)) + HALF_H * abs(math.cos(theta))
    wall_y = top + gap
    wall = {"type": "segment", "points": [[-20.0, wall_y], [20.0, wall_y]]}
    world = world_with([wall], theta=theta, vx=1.5)
    for _ in range(150):
        world.step({})
        tr = world.truth()
        assert tr.min_clearance == pytest.approx(gap, abs=1e-9)
        assert tr.collisions == 0 and not tr.in_contact
    assert world.state().x == pytest.approx(1.5 * 1.5, abs=1e-9)


# -- a moving obstacle -----------------------------------------------------------------------------
SQUARE = {"type": "polygon", "points": [[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]]}


def test_clearance_to_approaching_obstacle_then_contact():
    mo = {
        "shape": SQUARE,
        "start": [3.0, 0.0],
        "motion": {"type": "constant_velocity", "velocity": [-1.0, 0.0]},
    }
    world = world_with(moving=[mo])
    for k in range(1, 221):  # until t = 2.2 s
        world.step({})
        t = k / 100
        tr = world.truth()
        assert tr.min_clearance == pytest.approx(3.0 - 0.25 - HALF_W - t, abs=1e-9)
        assert tr.collisions == 0
    truths = []
    for _ in range(30):  # it reaches the load at t = 2.25 s and pushes it
        world.step({})
        truths.append(world.truth())
    assert any(tr.in_contact for tr in truths)
    tr = truths[-1]
    assert tr.collisions >= 1
    assert tr.min_clearance <= 1e-9  # the obstacle carries the load along, touching it
    assert tr.state.vx == pytest.approx(-1.0, abs=1e-3)  # carried along (inelastic load)
    assert tr.state.x < -0.2


def test_clearance_to_obstacle_passing_by():
    mo = {
        "shape": SQUARE,
        "start": [2.0, -5.0],
        "motion": {"type": "constant_velocity", "velocity": [0.0, 1.0]},
    }
    world = world_with(moving=[mo])
    dx = 2.0 - 0.25 - HALF_W  # gap between the facing edges
    for k in range(1, 1001):
        world.step({})
        if k % 50:
            continue
        t = k / 100
        centre_y = -5.0 + t
        dy = max(0.0, abs(centre_y) - 0.25 - HALF_H)  # vertical gap between the boxes
        tr = world.truth()
        assert tr.min_clearance == pytest.approx(math.hypot(dx, dy), abs=1e-9), f"t={t}"
        assert tr.collisions == 0


# -- geometry.polygon_segments_distance ------------------------------------------------------------
UNIT = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@pytest.mark.parametrize(
    ("segments", "expected"),
    [
        ([[[2.0, 0.5], [3.0, 0.5]]], 1.0),  # facing an edge, endpoint nearest
        ([[[2.0, 2.0], [3.0, 3.0]]], math.sqrt(2.0)),  # corner to endpoint
        ([[[1.5, -1.0], [1.5, 2.0]]], 0.5),  # polygon vertex/edge to segment interior
        ([[[-1.0, 2.0], [2.0, -1.0]]], 0.0),  # crosses the corner region
        ([[[-1.0, 0.5], [2.0, 0.5]]], 0.0),  # crosses the square
        ([[[0.2, 0.2], [0.8, 0.7]]], 0.0),  # entirely inside
        ([[[1.0, 0.2], [2.0, 0.2]]], 0.0),  # touches an edge
        ([[[0.5, 1.5], [0.5, 3.0]]], 0.5),  # endpoint above the top edge
        # line y = 1.9 + 0.2 x passing above: nearest polygon point is the corner (0, 1)
        ([[[-2.0, 1.5], [3.0, 2.5]]], 0.9 / math.hypot(0.2, 1.0)),
        ([[[2.0, 0.5], [3.0, 0.5]], [[0.5, -0.25], [0.7, -0.9]]], 0.25),  # nearest of several
    ],
)
def test_polygon_segments_distance_hand_cases(segments, expected):
    segs = np.asarray(segments, dtype=float)
    assert polygon_segments_distance(UNIT, segs) == pytest.approx(expected, abs=1e-12)


def test_polygon_segments_distance_special_cases():
    assert polygon_segments_distance(UNIT, np.zeros((0, 2, 2))) == math.inf
    # A polygon enclosed by a ring of walls is clear of them.
    c = np.array([[-3.0, -3.0], [4.0, -3.0], [4.0, 4.0], [-3.0, 4.0]])
    ring = np.stack([c, np.roll(c, -1, axis=0)], axis=1)
    assert polygon_segments_distance(UNIT, ring) == pytest.approx(3.0, abs=1e-12)
    # A rotated square (diamond of circumradius 1 at the origin) against x = 2.
    diamond = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    wall = np.array([[[2.0, -5.0], [2.0, 5.0]]])
    assert polygon_segments_distance(diamond, wall) == pytest.approx(1.0, abs=1e-12)
    # Segment along the diamond's edge direction, offset outward by 0.5.
    n = np.array([1.0, 1.0]) / math.sqrt(2.0)
    edge = np.array([[1.0, 0.0], [0.0, 1.0]]) + 0.5 * n
    assert polygon_segments_distance(diamond, edge[None]) == pytest.approx(0.5, abs=1e-12)


def _points_polygon_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Reference: distances from points ``(P, 2)`` to a convex CCW polygon's area (0 inside)."""
    edges = (np.roll(poly, -1, axis=0) - poly)[None]  # (1, V, 2)
    rel = p[:, None, :] - poly[None]  # (P, V, 2)
    inside = np.all(edges[..., 0] * rel[..., 1] - edges[..., 1] * rel[..., 0] >= 0, axis=1)
    s = np.clip(np.sum(rel * edges, axis=-1) / np.sum(edges * edges, axis=-1), 0.0, 1.0)
    d = np.linalg.norm(rel - s[..., None] * edges, axis=-1).min(axis=1)
    return np.where(inside, 0.0, d)


@settings(max_examples=60, deadline=None)
@given(
    centre=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    angle=st.floats(-math.pi, math.pi),
    size=st.tuples(st.floats(0.2, 2.0), st.floats(0.2, 2.0)),
    seg=st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(-4, 4), st.floats(-4, 4)),
)
def test_polygon_segments_distance_matches_sampling(centre, angle, size, seg):
    w, h = size
    local = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    c, s = math.cos(angle), math.sin(angle)
    poly = local @ np.array([[c, -s], [s, c]]).T + np.array(centre)
    a, b = np.array(seg[:2]), np.array(seg[2:])
    n = 4001
    samples = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    sampled = float(_points_polygon_distance(samples, poly).min())
    got = polygon_segments_distance(poly, np.array([[a, b]]))
    assert got <= sampled + 1e-9  # the sampled minimum is an upper bound
    assert got >= sampled - np.hypot(*(b - a)) / (n - 1) - 1e-9
