"""Round trips of the ROS message converters (no nodes, no DDS: messages and serialization only)."""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import pytest

from tests.extras import why

# Skip (not error) when ROS is absent or unusable, naming the extra: a wheel without its native
# libraries raises a plain ImportError, which importorskip only catches when asked to. With the
# extra declared (.ci/run), such a skip fails the run (tests/extras.py).
for _pkg in (
    "rclpy",
    "rclpy.serialization",
    "nav_msgs.msg",
    "sensor_msgs.msg",
    "geometry_msgs.msg",
    "visualization_msgs.msg",
    "rosgraph_msgs.msg",
    "builtin_interfaces.msg",
):
    pytest.importorskip(_pkg, reason=why("ros"), exc_type=ImportError)

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from test_wire import (  # noqa: E402
    angle_diff,
    bits,
    obstacle_lists,
    ros_modules_after_import,
    scans,
    states,
)

from cotransport_msgs_py import qos  # noqa: E402
from cotransport_msgs_py.convert import (  # noqa: E402
    clock_msg,
    laser_scan_to_scan,
    load_state_to_odometry,
    markers_to_obstacles,
    msg_to_wrench,
    obstacles_to_markers,
    odometry_to_load_state,
    scan_to_laser_scan,
    time_msg,
    time_ns,
    wrench_to_msg,
)
from cotransport_msgs_py.obstacle_wire import (  # noqa: E402
    NS_MOVING,
    NS_STATIC,
    ObstacleShape,
    through_markers,
)
from cotransport_msgs_py.odom_wire import through_odometry  # noqa: E402
from cotransport_msgs_py.scan_wire import through_laser_scan  # noqa: E402
from cotransport_msgs_py.topics import LOAD_FRAME, WORLD_FRAME  # noqa: E402
from cotransport_msgs_py.types import LoadState, Scan, Wrench  # noqa: E402

M = TypeVar("M")


def wire(msg: M) -> M:
    """``msg`` after CDR serialization, as a DDS subscriber receives it."""
    return deserialize_message(serialize_message(msg), type(msg))


stamps = st.integers(0, 2**40)
finite = st.floats(allow_nan=False, allow_infinity=False)


def test_probe_detects_ros_imports() -> None:
    # guards test_wire.test_pure_modules_import_no_ros against a probe that never fires
    assert "rclpy" in ros_modules_after_import("cotransport_msgs_py.convert", "rclpy")


# --- QoS ---------------------------------------------------------------------------------------


def test_qos_profiles() -> None:
    assert qos.sensor_qos("lockstep") is qos.LOCKSTEP_QOS
    assert qos.sensor_qos("realtime") is qos.SENSOR_QOS
    for mode in qos.MODES:
        assert qos.command_qos(mode).reliability == ReliabilityPolicy.RELIABLE
        assert qos.command_qos(mode).depth == 10
    for bad in ("", "Lockstep", "sim"):
        with pytest.raises(ValueError):
            qos.sensor_qos(bad)
        with pytest.raises(ValueError):
            qos.command_qos(bad)
    p = qos.LOCKSTEP_QOS
    assert (p.reliability, p.history, p.depth, p.durability) == (
        ReliabilityPolicy.RELIABLE,
        HistoryPolicy.KEEP_LAST,
        10,
        DurabilityPolicy.VOLATILE,
    )
    s, d = qos.SENSOR_QOS, qos_profile_sensor_data
    assert (s.reliability, s.history, s.depth, s.durability) == (
        d.reliability,
        d.history,
        d.depth,
        d.durability,
    )
    assert s.reliability == ReliabilityPolicy.BEST_EFFORT and s.depth == 5
    latched = qos.LATCHED_QOS
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.reliability == ReliabilityPolicy.RELIABLE and latched.depth == 1
    assert qos.CLOCK_QOS.reliability == ReliabilityPolicy.RELIABLE and qos.CLOCK_QOS.depth == 10


# --- time --------------------------------------------------------------------------------------


@given(stamps)
def test_time_and_clock_exact(t_ns: int) -> None:
    assert time_ns(time_msg(t_ns)) == t_ns
    assert time_ns(wire(time_msg(t_ns))) == t_ns
    assert time_ns(wire(clock_msg(t_ns)).clock) == t_ns


def test_time_out_of_range() -> None:
    assert time_ns(time_msg((2**31 - 1) * 10**9 + 999_999_999)) == (2**31 - 1) * 10**9 + 999_999_999
    with pytest.raises(ValueError):
        time_msg(2**31 * 10**9)
    with pytest.raises(ValueError):
        time_msg(-1)


# --- odometry ----------------------------------------------------------------------------------


@given(states, stamps)
def test_odometry_round_trip(state: LoadState, t_ns: int) -> None:
    msg = load_state_to_odometry(state, t_ns)
    assert (msg.header.frame_id, msg.child_frame_id) == (WORLD_FRAME, LOAD_FRAME)
    assert msg.pose.pose.position.z == 0.0
    assert not np.any(msg.pose.covariance) and not np.any(msg.twist.covariance)
    out, out_ns = odometry_to_load_state(msg)
    assert out_ns == t_ns
    assert (out.x, out.y, out.omega) == (state.x, state.y, state.omega)
    assert -math.pi <= out.theta <= math.pi
    assert abs(angle_diff(out.theta, state.theta)) <= 1e-12
    tol = 1e-9 * math.hypot(state.vx, state.vy)
    assert abs(out.vx - state.vx) <= tol
    assert abs(out.vy - state.vy) <= tol
    # the in-process path is bit-identical, in memory and over the wire
    assert bits(out) == bits(through_odometry(state))
    out_wire, out_wire_ns = odometry_to_load_state(wire(msg))
    assert bits(out_wire) == bits(out) and out_wire_ns == t_ns


def test_odometry_twist_is_body_frame() -> None:
    msg = load_state_to_odometry(LoadState(1.0, 2.0, 0.5 * math.pi, 1.0, 0.0, 0.3), 0)
    assert msg.twist.twist.linear.x == pytest.approx(0.0, abs=1e-15)
    assert msg.twist.twist.linear.y == pytest.approx(-1.0, abs=1e-15)
    assert msg.twist.twist.angular.z == 0.3
    o = msg.pose.pose.orientation
    assert (o.x, o.y) == (0.0, 0.0)
    assert (o.z, o.w) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)))


def test_odometry_frames_and_covariance() -> None:
    state = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    msg = load_state_to_odometry(
        state,
        5,
        frame_id="map",
        child_frame_id="base",
        pose_variance=(1, 2, 3, 4, 5, 6),
        twist_variance=(0.1,) * 6,
    )
    assert (msg.header.frame_id, msg.child_frame_id) == ("map", "base")
    pose_cov = np.asarray(wire(msg).pose.covariance).reshape(6, 6)
    assert np.array_equal(pose_cov, np.diag([1.0, 2, 3, 4, 5, 6]))
    assert np.array_equal(np.asarray(msg.twist.covariance).reshape(6, 6), np.diag([0.1] * 6))
    with pytest.raises(ValueError):
        load_state_to_odometry(state, 0, pose_variance=(1.0, 2.0))


# --- laser scan --------------------------------------------------------------------------------


@given(scans, st.floats(0.0, 1.0))
def test_laser_scan_round_trip(scan: Scan, scan_time: float) -> None:
    msg = scan_to_laser_scan(scan, scan_time=scan_time)
    assert msg.header.frame_id == scan.frame_id
    assert msg.time_increment == 0.0 and len(msg.intensities) == 0
    assert msg.scan_time == float(np.float32(scan_time))
    n = scan.ranges.size
    assert msg.angle_max == float(np.float32(msg.angle_min + max(n - 1, 0) * msg.angle_increment))
    out = laser_scan_to_scan(msg, scan.mount)
    assert out == through_laser_scan(scan)
    assert out.ranges.tobytes() == scan.ranges.tobytes()
    assert out.ranges.flags.writeable and not np.shares_memory(out.ranges, scan.ranges)
    # over the wire the float32 fields are rounded by CDR; they were stored pre-rounded
    received = wire(msg)
    assert laser_scan_to_scan(received, scan.mount) == out
    assert received.angle_max == msg.angle_max


def test_laser_scan_special_ranges_bit_exact() -> None:
    special = np.array([np.inf, -np.inf, np.nan, 0.0, -0.0, 1e-45, 3.4e38], dtype=np.float32)
    scan = Scan("a/laser_0", 7, special, -math.pi, 0.01, 0.05, 30.0, (0.1, 0.0, 0.0))
    for msg in (scan_to_laser_scan(scan), wire(scan_to_laser_scan(scan))):
        out = laser_scan_to_scan(msg, scan.mount)
        assert out.ranges.tobytes() == special.tobytes()
        assert out.angle_min == float(np.float32(-math.pi))


# --- wrench ------------------------------------------------------------------------------------


@given(finite, finite, finite, stamps)
def test_wrench_round_trip_exact(fx: float, fy: float, mz: float, t_ns: int) -> None:
    w = Wrench(fx, fy, mz, t_ns)
    msg = wrench_to_msg(w)
    assert msg.header.frame_id == "load_aligned"
    f, tq = msg.wrench.force, msg.wrench.torque
    assert (f.z, tq.x, tq.y) == (0.0, 0.0, 0.0)
    assert msg_to_wrench(msg) == w
    assert msg_to_wrench(wire(msg)) == w
    assert wrench_to_msg(w, frame_id="load").header.frame_id == "load"


# --- obstacle markers --------------------------------------------------------------------------


@given(obstacle_lists, stamps)
def test_markers_round_trip_exact(shapes: list[ObstacleShape], t_ns: int) -> None:
    msg = obstacles_to_markers(shapes, t_ns)
    assert len(msg.markers) == len(shapes)
    for m, o in zip(msg.markers, shapes, strict=True):
        assert m.type == m.LINE_STRIP and m.action == m.ADD
        assert m.header.frame_id == WORLD_FRAME and time_ns(m.header.stamp) == t_ns
        assert m.ns == (NS_MOVING if o.moving else NS_STATIC) and m.id == o.id
        assert m.scale.x == 0.05 and m.pose.orientation.w == 1.0
        assert (m.lifetime.sec, m.lifetime.nanosec) == (0, 0)
        assert len(m.points) == len(o.points) + (o.kind == "polygon")
    expected = through_markers(shapes)
    assert markers_to_obstacles(msg) == expected
    assert markers_to_obstacles(wire(msg)) == expected


def test_marker_colors_and_errors() -> None:
    seg = ObstacleShape(0, "segment", np.array([[0.0, 0.0], [1.0, 0.0]]))
    tri = ObstacleShape(1, "polygon", np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), True)
    static, moving = obstacles_to_markers([seg, tri], 0).markers
    assert (static.color.r, static.color.g, static.color.b, static.color.a) == (0, 0, 0, 1)
    assert (moving.color.r, moving.color.g, moving.color.b, moving.color.a) == (1, 0.5, 0, 1)
    assert (moving.points[0].x, moving.points[0].y) == (moving.points[-1].x, moving.points[-1].y)
    with pytest.raises(ValueError):
        obstacles_to_markers([seg, seg], 0)
    bad = obstacles_to_markers([seg], 0)
    bad.markers[0].action = bad.markers[0].DELETEALL
    with pytest.raises(ValueError):
        markers_to_obstacles(bad)
    bad = obstacles_to_markers([seg], 0)
    bad.markers[0].ns = "other"
    with pytest.raises(ValueError):
        markers_to_obstacles(bad)


def test_parameter_descriptor_ranges() -> None:
    from cotransport_msgs_py.convert import INT64_MAX, parameter_descriptor, range_text

    d = parameter_descriptor("gain", low=0)
    assert d.read_only and d.description == "gain" and not d.integer_range
    r = d.floating_point_range[0]
    assert (r.from_value, r.to_value, r.step) == (0.0, math.inf, 0.0)
    i = parameter_descriptor("beams", integer=True, low=1, high=4096).integer_range[0]
    assert (i.from_value, i.to_value, i.step) == (1, 4096, 0)
    assert parameter_descriptor("n", integer=True, low=0).integer_range[0].to_value == INT64_MAX
    none = parameter_descriptor("name")
    assert not none.floating_point_range and not none.integer_range
    assert [range_text(0, None), range_text(None, 1.5), range_text(0, 1)] == [
        ">= 0",
        "<= 1.5",
        "in [0, 1]",
    ]
