"""Tests of the pure wire modules; they run without rclpy or any ROS message package."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from cotransport_msgs_py.obstacle_wire import (
    NS_MOVING,
    NS_STATIC,
    ObstacleShape,
    shape_to_strip,
    strip_to_shape,
    through_markers,
)
from cotransport_msgs_py.odom_wire import (
    body_to_world,
    decode_state,
    encode_pose,
    encode_twist,
    through_odometry,
    world_to_body,
)
from cotransport_msgs_py.scan_wire import angle_max, through_laser_scan, to_float32
from cotransport_msgs_py.types import LoadState, Scan
from cotransport_msgs_py.wire import (
    ns_to_stamp,
    quaternion_to_yaw,
    stamp_to_ns,
    wire_yaw,
    yaw_to_quaternion,
)

REPO = Path(__file__).resolve().parents[1]
PURE_MODULES = (
    "cotransport_msgs_py",
    "cotransport_msgs_py.types",
    "cotransport_msgs_py.topics",
    "cotransport_msgs_py.wire",
    "cotransport_msgs_py.odom_wire",
    "cotransport_msgs_py.scan_wire",
    "cotransport_msgs_py.obstacle_wire",
    "cotransport_msgs_py.diagnostics_wire",
    "cotransport_msgs_py.diagnostics_cdr",
    "cotransport_msgs_py.cdr",
    "cotransport_msgs_py.step_cdr",
)
_ROS_PROBE = """
import json, sys
for name in sys.argv[1:]:
    __import__(name)
def is_ros(mod):
    top = mod.split(".")[0]
    return (
        top in ("rclpy", "rpyutils")
        or top.startswith("rosidl")
        or top.endswith(("_msgs", "_interfaces"))
    )
print(json.dumps(sorted(m for m in sys.modules if is_ros(m))))
"""


def ros_modules_after_import(*modules: str) -> list[str]:
    """ROS modules in ``sys.modules`` of a fresh interpreter after importing ``modules``."""
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    )
    out = subprocess.run(
        [sys.executable, "-c", _ROS_PROBE, *modules],
        capture_output=True,
        text=True,
        check=True,
        env=env,
        cwd=REPO,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_pure_modules_import_no_ros() -> None:
    assert ros_modules_after_import(*PURE_MODULES) == []


def bits(state: LoadState) -> tuple[str, ...]:
    return tuple(float(v).hex() for v in state.as_array())


def angle_diff(a: float, b: float) -> float:
    return math.remainder(a - b, math.tau)


SPECIAL_YAWS = [
    0.0,
    -0.0,
    math.pi,
    -math.pi,
    math.nextafter(math.pi, 0.0),
    math.nextafter(math.pi, 4.0),
    math.nextafter(-math.pi, 0.0),
    math.nextafter(-math.pi, -4.0),
    math.tau,
    -math.tau,
    3 * math.pi,
    -3 * math.pi,
    0.5 * math.pi,
    -0.5 * math.pi,
]
yaws = st.sampled_from(SPECIAL_YAWS) | st.floats(-1000.0, 1000.0)
speeds = st.floats(-100.0, 100.0, allow_subnormal=False)
states = st.builds(
    LoadState,
    x=st.floats(-1e6, 1e6),
    y=st.floats(-1e6, 1e6),
    theta=yaws,
    vx=speeds,
    vy=speeds,
    omega=st.floats(-1e3, 1e3),
)


# --- wire.py -----------------------------------------------------------------------------------


@given(st.integers(0, 2**40) | st.integers(0, 2**62))
def test_stamp_round_trip_exact(t_ns: int) -> None:
    sec, nanosec = ns_to_stamp(t_ns)
    assert 0 <= nanosec < 1_000_000_000
    assert stamp_to_ns(sec, nanosec) == t_ns


def test_negative_stamp_rejected() -> None:
    with pytest.raises(ValueError):
        ns_to_stamp(-1)


@given(yaws)
def test_quaternion_yaw_wraps(yaw: float) -> None:
    q = yaw_to_quaternion(yaw)
    assert math.isclose(math.hypot(*q), 1.0, abs_tol=1e-15)
    decoded = quaternion_to_yaw(*q)
    assert -math.pi <= decoded <= math.pi
    assert abs(angle_diff(decoded, yaw)) <= 1e-12
    assert wire_yaw(yaw) == decoded


def test_quaternion_to_yaw_any_norm() -> None:
    q = yaw_to_quaternion(0.5 * math.pi)
    assert quaternion_to_yaw(*(3.0 * c for c in q)) == pytest.approx(0.5 * math.pi)


# --- odom_wire.py ------------------------------------------------------------------------------


@given(st.floats(-10.0, 10.0), speeds, speeds)
def test_body_world_rotations_invert(theta: float, vx: float, vy: float) -> None:
    wx, wy = body_to_world(theta, *world_to_body(theta, vx, vy))
    tol = 1e-12 * math.hypot(vx, vy)
    assert abs(wx - vx) <= tol
    assert abs(wy - vy) <= tol


def test_twist_is_body_frame() -> None:
    # REP-105: facing +y (theta = pi/2) and moving along world +x means moving to the right (-y).
    bx, by, wz = encode_twist(LoadState(0.0, 0.0, 0.5 * math.pi, 1.0, 0.0, 0.25))
    assert bx == pytest.approx(0.0, abs=1e-15)
    assert by == pytest.approx(-1.0, abs=1e-15)
    assert wz == 0.25


@given(states)
def test_through_odometry(state: LoadState) -> None:
    out = through_odometry(state)
    assert (out.x, out.y, out.omega) == (state.x, state.y, state.omega)
    assert -math.pi <= out.theta <= math.pi
    assert abs(angle_diff(out.theta, state.theta)) <= 1e-12
    tol = 1e-9 * math.hypot(state.vx, state.vy)
    assert abs(out.vx - state.vx) <= tol
    assert abs(out.vy - state.vy) <= tol
    assert bits(out) == bits(decode_state(*encode_pose(state), *encode_twist(state)))


# --- scan_wire.py ------------------------------------------------------------------------------

frames = st.text("abcdefghijklmnopqrstuvwxyz0123456789_/", min_size=1, max_size=20)
ranges = hnp.arrays(
    np.float32, st.integers(0, 300), elements=st.floats(width=32, allow_nan=False)
) | hnp.arrays(
    np.float32,
    st.integers(1, 50),
    elements=st.sampled_from([np.inf, -np.inf, 0.0, 1.5, np.finfo(np.float32).max]),
)
scans = st.builds(
    Scan,
    frame_id=frames,
    stamp_ns=st.integers(0, 2**40),
    ranges=ranges,
    angle_min=st.floats(-2 * math.pi, 2 * math.pi),
    angle_increment=st.floats(1e-6, 1.0),
    range_min=st.floats(0.0, 1.0),
    range_max=st.floats(1.0, 1e4) | st.just(math.inf),
    mount=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-math.pi, math.pi)),
)


@given(st.floats(allow_nan=False))
def test_to_float32(value: float) -> None:
    f = to_float32(value)
    assert isinstance(f, float)
    assert f == float(np.float32(f))
    assert to_float32(f) == f


def test_to_float32_overflow_is_inf_without_warning() -> None:
    with np.errstate(all="raise"):
        assert to_float32(1e40) == math.inf
        assert to_float32(-1e40) == -math.inf


@given(scans)
def test_through_laser_scan(scan: Scan) -> None:
    out = through_laser_scan(scan)
    assert out.ranges is not scan.ranges
    assert out.ranges.tobytes() == scan.ranges.tobytes()
    for name in ("angle_min", "angle_increment", "range_min", "range_max"):
        assert getattr(out, name) == to_float32(getattr(scan, name))
    assert (out.frame_id, out.stamp_ns, out.mount) == (scan.frame_id, scan.stamp_ns, scan.mount)
    assert through_laser_scan(out) == out


def test_angle_max() -> None:
    assert angle_max(-1.0, 0.5, 5) == 1.0
    assert angle_max(-1.0, 0.5, 1) == -1.0
    assert angle_max(-1.0, 0.5, 0) == -1.0


# --- obstacle_wire.py --------------------------------------------------------------------------

coords = st.floats(-1e3, 1e3)


@st.composite
def obstacles(draw: st.DrawFn, oid: int | None = None) -> ObstacleShape:
    kind = draw(st.sampled_from(["segment", "polygon"]))
    k = 2 if kind == "segment" else draw(st.integers(3, 8))
    pts = draw(hnp.arrays(np.float64, (k, 2), elements=coords))
    if kind == "polygon" and np.array_equal(pts[0], pts[-1]):
        pts[-1, 0] += 1.0
    return ObstacleShape(
        id=draw(st.integers(-(2**31), 2**31 - 1)) if oid is None else oid,
        kind=kind,
        points=pts,
        moving=draw(st.booleans()),
        velocity=(draw(coords), draw(coords)),
    )


obstacle_lists = st.integers(0, 6).flatmap(
    lambda n: st.tuples(*(obstacles(oid=i) for i in range(n))).map(list)
)


@given(obstacles())
def test_obstacle_strip_round_trip(shape: ObstacleShape) -> None:
    ns, strip = shape_to_strip(shape)
    assert ns == (NS_MOVING if shape.moving else NS_STATIC)
    if shape.kind == "polygon":
        assert strip.shape[0] == shape.points.shape[0] + 1
        assert np.array_equal(strip[0], strip[-1])
    back = strip_to_shape(shape.id, ns, strip)
    assert back.velocity == (0.0, 0.0)
    assert back.kind == shape.kind and back.moving == shape.moving and back.id == shape.id
    assert back.points.tobytes() == shape.points.tobytes()


@given(obstacle_lists)
def test_through_markers(shapes: list[ObstacleShape]) -> None:
    out = through_markers(shapes)
    assert out == [ObstacleShape(o.id, o.kind, o.points, o.moving, (0.0, 0.0)) for o in shapes]


def test_obstacle_shape_validation_and_immutability() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    shape = ObstacleShape(1, "polygon", square)
    square[0, 0] = 5.0
    assert shape.points[0, 0] == 0.0
    with pytest.raises(ValueError):
        shape.points[0, 0] = 1.0
    assert shape == ObstacleShape(1, "polygon", shape.points)
    assert shape != ObstacleShape(1, "polygon", shape.points, moving=True)
    bad = [
        dict(kind="segment", points=square),
        dict(kind="polygon", points=square[:2]),
        dict(kind="polygon", points=np.vstack([square, square[:1]])),
        dict(kind="circle", points=square),
        dict(kind="segment", points=np.zeros((2, 3))),
    ]
    for kwargs in bad:
        with pytest.raises(ValueError):
            ObstacleShape(id=1, **kwargs)
    with pytest.raises(ValueError):
        ObstacleShape(2**31, "segment", square[:2])
    with pytest.raises(ValueError):
        strip_to_shape(1, "obstacles", square[:2])
