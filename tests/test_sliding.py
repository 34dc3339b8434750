"""The sliding and moving terms of h_d (cotransport_agent.barrier, docs/method.md "Barriers").

Each closed form is checked against finite differences of the *true* barrier along the
trajectory z(t) the model predicts: the load's centre and heading under the constant linear and
angular accelerations a = (F_others + B_F u)/m, alpha = (M_others + b_M u)/I of the
PredictiveDynamics at t = 0 (h_ddot at t = 0 depends on the accelerations at t = 0 only), and
the obstacle (a wall, a corner, a point) translating at its velocity. The truths are the
distance between the bodies, not the distance between a fixed pair of points:

- a load vertex next to an infinite straight wall: the distance from the vertex to the wall's
  line (the obstacle point is the foot of the perpendicular, sliding along the wall);
- a load edge sliding past an obstacle corner: the distance from the corner to the edge
  segment (the load's point slides along its edge);
- a moving obstacle point: |p(t) - o(t)|.

Second derivatives use central differences with one Richardson step (error O(tau^4)); with
tau = 2e-3 that is far below the tolerance, which is far below the sliding term the fixed-pair
formula misses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.barrier import (
    approaching_velocities,
    distance_barrier,
    distance_barriers,
    omega_barrier,
    step_barriers,
    velocity_barrier,
)
from cotransport_agent.prediction import PredictiveDynamics
from tests.test_robust import dynamics, fl, rot

TAU = 2e-3
RTOL = 1e-7


def perp(v) -> np.ndarray:
    """J v: v turned by +90 degrees."""
    return np.array([-v[1], v[0]])


@st.composite
def motions(draw):
    """A load state z, team wrench, load model, attachments (body frame) and input u."""
    z = np.array(
        [
            draw(fl(-3, 3)),
            draw(fl(-2, 2)),
            draw(fl(-3, 3)),
            draw(fl(-2, 2)),
            draw(fl(-math.pi, math.pi)),
            draw(fl(-2, 2)),
        ]
    )
    others = np.array([draw(fl(-20, 20)), draw(fl(-20, 20)), draw(fl(-5, 5))])
    mass, inertia = draw(fl(1.0, 50.0)), draw(fl(0.3, 20.0))
    a1 = np.array([draw(fl(-0.6, 0.6)), draw(fl(-0.6, 0.6))])
    a2 = np.array([draw(fl(-0.6, 0.6)), draw(fl(-0.6, 0.6))])
    assume(np.hypot(*(a1 - a2)) > 0.05)
    u = np.array([draw(fl(-10, 10)) for _ in range(4)])
    return z, others, mass, inertia, a1, a2, u


class Path:
    """The load's pose along the predicted trajectory from z under the accelerations of
    ``pd`` and input ``u`` at t = 0."""

    def __init__(self, pd: PredictiveDynamics, u: np.ndarray) -> None:
        z = pd.z
        self.c0, self.v0 = z[[0, 2]], z[[1, 3]]
        self.th0, self.w0 = z[4], z[5]
        self.a = (pd.others[:2] + pd.b_force @ u) / pd.mass
        self.alpha = (pd.others[2] + pd.b_moment @ u) / pd.inertia

    def pose(self, t: float) -> tuple[np.ndarray, float]:
        c = self.c0 + self.v0 * t + 0.5 * self.a * t * t
        return c, self.th0 + self.w0 * t + 0.5 * self.alpha * t * t

    def point(self, body, t: float) -> np.ndarray:
        c, th = self.pose(t)
        return c + rot(th, body)


def derivatives(h) -> tuple[float, float]:
    """h'(0) and h''(0) of a smooth function by central differences, Richardson-extrapolated."""

    def d1(s):
        return (h(s) - h(-s)) / (2 * s)

    def d2(s):
        return (h(s) - 2 * h(0.0) + h(-s)) / (s * s)

    return (4 * d1(TAU / 2) - d1(TAU)) / 3, (4 * d2(TAU / 2) - d2(TAU)) / 3


def scale_of(bar, path: Path, body, d: np.ndarray, vo) -> float:
    """The size of the terms of h_dot and h_ddot (for a relative tolerance)."""
    r = rot(path.th0, body)
    speed = np.hypot(*path.v0) + abs(path.w0) * np.hypot(*r) + np.hypot(*vo)
    acc = np.hypot(*path.a) + abs(path.alpha) * np.hypot(*r) + path.w0**2 * np.hypot(*r)
    dist = float(np.hypot(*d))
    return 1.0 + abs(bar.h) + 2 * dist * speed + 2 * speed**2 + 2 * dist * acc


# -- (a) a load vertex next to an infinite straight wall ------------------------------------------
@settings(max_examples=80, deadline=None)
@given(
    motion=motions(),
    vertex=st.tuples(fl(-0.6, 0.6), fl(-0.6, 0.6)),
    wall_angle=fl(-math.pi, math.pi),
    height=fl(0.1, 2.0),
    wall_speed=st.tuples(fl(0.0, 1.0), fl(-1.0, 1.0)),
    delta_p=fl(0.05, 0.5),
)
def test_vertex_sliding_along_a_wall_is_the_true_distance(
    motion, vertex, wall_angle, height, wall_speed, delta_p
):
    """The wall is the line through w0 with unit tangent t (normal n = J t towards the load),
    moving at v_o with n . v_o >= 0 (approaching, so the row uses it whole). The obstacle point
    is the foot of the perpendicular from the vertex, the row's tangent t."""
    z, others, mass, inertia, a1, a2, u = motion
    pd = dynamics(z, others, mass, inertia, a1, a2)
    body = np.array(vertex)
    t_o = np.array([math.cos(wall_angle), math.sin(wall_angle)])
    n = perp(t_o)
    p0 = z[[0, 2]] + rot(z[4], body)
    foot = p0 - height * n
    w0 = foot + 3.7 * t_o  # any point on the wall's line
    v_o = wall_speed[0] * n + wall_speed[1] * t_o
    path = Path(pd, u)

    def truth(t):
        return float(n @ (path.point(body, t) - w0 - v_o * t)) ** 2 - delta_p**2

    slide = distance_barriers(pd, body[None], foot[None], delta_p, ["d"], v_o[None], t_o[None])[0]
    fixed = distance_barriers(pd, body[None], foot[None], delta_p, ["d"], v_o[None])[0]
    h_dot, h_ddot = derivatives(truth)
    scale = scale_of(slide, path, body, p0 - foot, v_o)
    assert slide.h == pytest.approx(truth(0.0), rel=1e-12, abs=1e-12)
    assert slide.lf == pytest.approx(h_dot, rel=RTOL, abs=RTOL * scale)
    assert slide.top_derivative(u) == pytest.approx(h_ddot, rel=RTOL, abs=RTOL * scale)
    # the first derivative and the input's row are the fixed pair's (envelope theorem) ...
    assert fixed.lf == slide.lf
    np.testing.assert_array_equal(fixed.lg, slide.lg)
    # ... the second is not: the fixed point is off by 2 (d_dot . t)^2
    d_dot = z[[1, 3]] + z[5] * perp(rot(z[4], body)) - v_o
    missed = 2.0 * float(d_dot @ t_o) ** 2
    assert fixed.top_derivative(u) - slide.top_derivative(u) == pytest.approx(
        missed, rel=1e-9, abs=1e-9 * scale
    )
    assert fixed.top_derivative(u) == pytest.approx(h_ddot + missed, rel=RTOL, abs=RTOL * scale)


def test_gliding_along_a_wall_hand_worked():
    """A load gliding along y = 0 at 1 m/s with its vertex 0.3 m above it, no rotation, no
    force: the true h_d stays 0.09 - delta_p^2, h_dot = h_ddot = 0. The fixed point believes
    the wall curves away at 2 v_t^2 = 2."""
    pd = dynamics(
        np.array([0.0, 1.0, 0.7, 0.0, 0.0, 0.0]),
        np.zeros(3),
        20.0,
        2.7,
        np.array([0.5, 0.15]),
        np.array([0.5, -0.15]),
    )
    body, obstacle = np.array([[0.2, -0.4]]), np.array([[0.2, 0.0]])
    slide = distance_barriers(pd, body, obstacle, 0.3, ["d"], None, np.array([[1.0, 0.0]]))[0]
    fixed = distance_barriers(pd, body, obstacle, 0.3, ["d"])[0]
    assert slide.h == pytest.approx(0.0, abs=1e-15)
    assert slide.lf == 0.0 and slide.top_derivative(np.zeros(4)) == pytest.approx(0.0)
    assert fixed.top_derivative(np.zeros(4)) == pytest.approx(2.0)
    # the one-pair helper is the same row without the sliding term
    one = distance_barrier(pd, body[0], obstacle[0], 0.3)
    assert (one.h, one.lf, one.lf2) == (fixed.h, fixed.lf, fixed.lf2)


# -- (b) a load edge sliding past an obstacle corner ----------------------------------------------
EDGES = [  # body-frame edges of the default 1 m x 0.8 m load, counter-clockwise, outward normals
    ((0.5, -0.4), (0.5, 0.4)),
    ((0.5, 0.4), (-0.5, 0.4)),
    ((-0.5, 0.4), (-0.5, -0.4)),
    ((-0.5, -0.4), (0.5, -0.4)),
]


def point_segment_distance(p, a, b) -> float:
    ab = b - a
    t = min(max(float((p - a) @ ab) / float(ab @ ab), 0.0), 1.0)
    return float(np.hypot(*(p - (a + t * ab))))


@settings(max_examples=80, deadline=None)
@given(
    motion=motions(),
    edge=st.sampled_from(EDGES),
    along=fl(0.2, 0.8),
    gap=fl(0.1, 2.0),
    corner_speed=st.tuples(fl(0.0, 1.0), fl(-1.0, 1.0)),
    delta_p=fl(0.05, 0.5),
)
def test_edge_sliding_past_a_corner_is_the_true_distance(
    motion, edge, along, gap, corner_speed, delta_p
):
    """The obstacle corner o(t) = o + v_o t (approaching) faces the edge A -> B at ``gap``
    along its outward normal; the load's point is the edge's point nearest to it, with the
    edge's body-frame tangent."""
    z, others, mass, inertia, a1, a2, u = motion
    pd = dynamics(z, others, mass, inertia, a1, a2)
    a, b = np.array(edge[0]), np.array(edge[1])
    t_b = (b - a) / np.hypot(*(b - a))
    n_b = -perp(t_b)  # counter-clockwise outline: the outward normal is -J t
    body = a + along * (b - a)
    p0 = z[[0, 2]] + rot(z[4], body)
    n = rot(z[4], n_b)
    corner = p0 + gap * n
    v_o = -corner_speed[0] * n + corner_speed[1] * rot(z[4], t_b)  # d = -gap n: d . v_o >= 0
    path = Path(pd, u)

    def truth(t):
        c, th = path.pose(t)
        dist = point_segment_distance(corner + v_o * t, c + rot(th, a), c + rot(th, b))
        return dist * dist - delta_p**2

    slide = distance_barriers(
        pd, body[None], corner[None], delta_p, ["d"], v_o[None], None, t_b[None]
    )[0]
    fixed = distance_barriers(pd, body[None], corner[None], delta_p, ["d"], v_o[None])[0]
    h_dot, h_ddot = derivatives(truth)
    scale = scale_of(slide, path, body, p0 - corner, v_o)
    assert slide.h == pytest.approx(truth(0.0), rel=1e-12, abs=1e-12)
    assert slide.lf == pytest.approx(h_dot, rel=RTOL, abs=RTOL * scale)
    assert slide.top_derivative(u) == pytest.approx(h_ddot, rel=RTOL, abs=RTOL * scale)
    assert fixed.lf == slide.lf
    # the fixed pair misses 2 (d_dot . T + omega d . J T)^2, T = R t_b
    d = p0 - corner
    big_t = rot(z[4], t_b)
    d_dot = z[[1, 3]] + z[5] * perp(rot(z[4], body)) - v_o
    missed = 2.0 * (float(d_dot @ big_t) + z[5] * float(d @ perp(big_t))) ** 2
    assert fixed.top_derivative(u) - slide.top_derivative(u) == pytest.approx(
        missed, rel=1e-9, abs=1e-9 * scale
    )


# -- (c) a moving obstacle point -------------------------------------------------------------------
@settings(max_examples=80, deadline=None)
@given(
    motion=motions(),
    body=st.tuples(fl(-0.6, 0.6), fl(-0.6, 0.6)),
    offset=st.tuples(fl(-3, 3), fl(-3, 3)),
    speed=st.tuples(fl(0.0, 1.5), fl(-1.5, 1.5)),
    delta_p=fl(0.05, 0.5),
)
def test_moving_point_is_the_true_distance(motion, body, offset, speed, delta_p):
    """o(t) = o0 + v_o t with v_o approaching (along d by speed[0] >= 0, across it by
    speed[1]): h_dot and h_ddot are those of |p(t) - o(t)|^2 - delta_p^2."""
    z, others, mass, inertia, a1, a2, u = motion
    pd = dynamics(z, others, mass, inertia, a1, a2)
    body = np.array(body)
    p0 = z[[0, 2]] + rot(z[4], body)
    o0 = p0 + np.array(offset)
    d = p0 - o0
    dist = float(np.hypot(*d))
    assume(dist > 0.1)
    e = d / dist
    v_o = speed[0] * e + speed[1] * perp(e)
    path = Path(pd, u)

    def truth(t):
        g = path.point(body, t) - (o0 + v_o * t)
        return float(g @ g) - delta_p**2

    bar = distance_barriers(pd, body[None], o0[None], delta_p, ["d"], v_o[None])[0]
    h_dot, h_ddot = derivatives(truth)
    scale = scale_of(bar, path, body, d, v_o)
    assert bar.lf == pytest.approx(h_dot, rel=RTOL, abs=RTOL * scale)
    assert bar.top_derivative(u) == pytest.approx(h_ddot, rel=RTOL, abs=RTOL * scale)
    # the obstacle's velocity enters h_dot as -2 d . v_o: it makes the row more careful
    static = distance_barriers(pd, body[None], o0[None], delta_p, ["d"])[0]
    assert bar.lf == pytest.approx(static.lf - 2.0 * float(d @ v_o), rel=1e-12, abs=1e-12)


# -- (d) the approaching rule ----------------------------------------------------------------------
def test_approaching_velocities_hand_worked():
    """Load at the origin, theta = pi/2, body points (1, 0) and (0, 1) -> world (0, 1) and
    (-1, 0). Row 0: obstacle at (0, -1), d = (0, 2): v = (3, -4) recedes along -d, its -4 is
    dropped, (3, 0) kept. Row 1: obstacle at (-3, 0), d = (2, 0): v = (1, 5) approaches, kept
    whole. Row 2: obstacle on the point itself (d = 0): kept as it is."""
    z = np.array([0.0, 0.3, 0.0, -0.2, math.pi / 2, 0.7])
    points = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    obstacles = np.array([[0.0, -1.0], [-3.0, 0.0], [0.0, 1.0]])
    velocity = np.array([[3.0, -4.0], [1.0, 5.0], [-2.0, -2.0]])
    got = approaching_velocities(z, points, obstacles, velocity)
    np.testing.assert_allclose(got, [[3.0, 0.0], [1.0, 5.0], [-2.0, -2.0]], atol=1e-12)
    np.testing.assert_array_equal(approaching_velocities(z, points, obstacles, None), 0.0)


@settings(max_examples=100, deadline=None)
@given(
    motion=motions(),
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(1, 6),
)
def test_a_receding_obstacle_is_never_credited(motion, seed, rows):
    """Whatever the estimated velocity, a row's h_dot is never larger than the static
    obstacle's (d . v_used >= 0), the receding part along -d is dropped, the part across d
    is kept, and the row is the row of the velocity approaching_velocities reports."""
    z, others, mass, inertia, a1, a2, _u = motion
    pd = dynamics(z, others, mass, inertia, a1, a2)
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.6, 0.6, (rows, 2))
    obstacles = rng.uniform(-4, 4, (rows, 2))
    velocity = rng.normal(0.0, 1.0, (rows, 2))
    keys = [f"d/{i}" for i in range(rows)]
    moving = distance_barriers(pd, points, obstacles, 0.3, keys, velocity)
    static = distance_barriers(pd, points, obstacles, 0.3, keys)
    used = approaching_velocities(z, points, obstacles, velocity)
    again = distance_barriers(pd, points, obstacles, 0.3, keys, used)
    for i in range(rows):
        d = z[[0, 2]] + rot(z[4], points[i]) - obstacles[i]
        e = d / np.hypot(*d)
        assert moving[i].lf <= static[i].lf + 1e-9 * (1 + abs(static[i].lf))
        assert float(e @ used[i]) == pytest.approx(max(float(e @ velocity[i]), 0.0), abs=1e-12)
        assert float(perp(e) @ used[i]) == pytest.approx(float(perp(e) @ velocity[i]), abs=1e-12)
        assert moving[i].lf == pytest.approx(again[i].lf, rel=1e-12, abs=1e-12)
        assert moving[i].lf2 == pytest.approx(again[i].lf2, rel=1e-12, abs=1e-12)


# -- the compiled step_barriers is the Python rows -------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    motion=motions(),
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(0, 8),
    delta=st.tuples(fl(0.05, 0.5), fl(0.1, 2.0), fl(0.1, 2.0)),
    parts=st.tuples(st.booleans(), st.booleans(), st.booleans()),
)
def test_step_barriers_equal_the_python_rows(motion, seed, rows, delta, parts):
    z, others, mass, inertia, a1, a2, u = motion
    pd = dynamics(z, others, mass, inertia, a1, a2)
    rng = np.random.default_rng(seed)
    delta_p, delta_v, delta_omega = delta
    points = rng.uniform(-0.6, 0.6, (rows, 2))
    obstacles = rng.uniform(-4, 4, (rows, 2))

    def unit_or_zero(on):
        if not on:
            return None
        a = rng.uniform(-math.pi, math.pi, rows)
        t = np.stack([np.cos(a), np.sin(a)], axis=1)
        t[rng.random(rows) < 0.3] = 0.0  # some rows do not slide
        return t

    velocity = rng.normal(0.0, 1.0, (rows, 2)) if parts[0] else None
    t_o, t_b = unit_or_zero(parts[1]), unit_or_zero(parts[2])
    keys = tuple(f"d/{i}/0" for i in range(rows))
    bs = step_barriers(
        pd, delta_v, delta_omega, points, obstacles, delta_p, keys, velocity, t_o, t_b
    )
    want = [velocity_barrier(pd, delta_v), omega_barrier(pd, delta_omega)]
    want += distance_barriers(pd, points, obstacles, delta_p, list(keys), velocity, t_o, t_b)
    assert bs.keys == ("v", "omega", *keys)
    assert bs.kinds == ("v", "omega", *("d",) * rows)
    assert len(bs) == len(want)
    for got, ref in zip(bs, want, strict=True):
        assert (got.key, got.kind, got.degree) == (ref.key, ref.kind, ref.degree)
        scale = 1.0 + abs(ref.h) + abs(ref.lf) + abs(ref.lf2)
        assert got.h == pytest.approx(ref.h, rel=1e-12, abs=1e-12 * scale)
        assert got.lf == pytest.approx(ref.lf, rel=1e-12, abs=1e-12 * scale)
        assert got.lf2 == pytest.approx(ref.lf2, rel=1e-12, abs=1e-12 * scale)
        np.testing.assert_allclose(got.lg, ref.lg, rtol=1e-12, atol=1e-12 * scale)
        assert got.top_derivative(u) == pytest.approx(
            ref.top_derivative(u), rel=1e-10, abs=1e-10 * scale
        )
