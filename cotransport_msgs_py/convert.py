"""Converters between ROS messages and the plain types of :mod:`cotransport_msgs_py.types`.

No node code here. All numbers go through the pure encoders (:mod:`.wire`, :mod:`.odom_wire`,
:mod:`.scan_wire`, :mod:`.obstacle_wire`), so the in-process path that calls those encoders
directly produces bit-identical values.
"""

from __future__ import annotations

import array
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, TransformStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from cotransport_msgs_py.diagnostics_cdr import batch_steps
from cotransport_msgs_py.diagnostics_wire import status_fields
from cotransport_msgs_py.obstacle_wire import (
    COLOR_MOVING,
    COLOR_STATIC,
    LINE_WIDTH,
    ObstacleShape,
    shape_to_strip,
    strip_to_shape,
)
from cotransport_msgs_py.odom_wire import (
    decode_state,
    diagonal_covariance,
    encode_pose,
    encode_twist,
)
from cotransport_msgs_py.scan_wire import angle_max, to_float32
from cotransport_msgs_py.topics import LOAD_ALIGNED_FRAME, LOAD_FRAME, WORLD_FRAME
from cotransport_msgs_py.types import LoadState, Scan, Wrench
from cotransport_msgs_py.wire import stamp_to_ns, time_fields, yaw_to_quaternion


def time_msg(t_ns: int) -> Time:
    """``builtin_interfaces/Time`` of ``t_ns`` integer nanoseconds (0 <= t < 2**31 s)."""
    sec, nanosec = time_fields(t_ns)
    return Time(sec=sec, nanosec=nanosec)


def time_ns(msg: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp_to_ns(msg.sec, msg.nanosec)


def clock_msg(t_ns: int) -> Clock:
    """``rosgraph_msgs/Clock`` of ``t_ns`` integer nanoseconds."""
    return Clock(clock=time_msg(t_ns))


def _header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=time_msg(stamp_ns), frame_id=frame_id)


def load_state_to_odometry(
    state: LoadState,
    stamp_ns: int,
    frame_id: str = WORLD_FRAME,
    child_frame_id: str = LOAD_FRAME,
    pose_variance: Sequence[float] | None = None,
    twist_variance: Sequence[float] | None = None,
) -> Odometry:
    """``nav_msgs/Odometry`` of ``state``: pose in ``frame_id``, twist in ``child_frame_id``.

    The twist is body-frame (REP-105), see :mod:`.odom_wire`. Covariances are zero unless a
    diagonal ``pose_variance`` / ``twist_variance`` (x, y, z, roll, pitch, yaw) is given.
    """
    msg = Odometry(header=_header(stamp_ns, frame_id), child_frame_id=child_frame_id)
    msg.pose.covariance = np.array(diagonal_covariance(pose_variance))
    msg.twist.covariance = np.array(diagonal_covariance(twist_variance))
    x, y, qx, qy, qz, qw = encode_pose(state)
    bx, by, wz = encode_twist(state)
    pose = msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = x, y, 0.0
    o = pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    twist = msg.twist.twist
    twist.linear.x, twist.linear.y, twist.angular.z = bx, by, wz
    return msg


def odometry_to_load_state(msg: Odometry) -> tuple[LoadState, int]:
    """``(state, stamp_ns)`` of an odometry message (world-frame velocities, yaw in [-pi, pi])."""
    p = msg.pose.pose.position
    o = msg.pose.pose.orientation
    lin = msg.twist.twist.linear
    state = decode_state(p.x, p.y, o.x, o.y, o.z, o.w, lin.x, lin.y, msg.twist.twist.angular.z)
    return state, time_ns(msg.header.stamp)


def scan_to_laser_scan(scan: Scan, scan_time: float = 0.0) -> LaserScan:
    """``sensor_msgs/LaserScan`` of ``scan``; float32 fields are stored already rounded.

    ``time_increment`` is 0 (all beams at ``stamp``), intensities are empty. ``scan_time`` [s]
    is the period between scans, 0 if unknown.
    """
    amin = to_float32(scan.angle_min)
    inc = to_float32(scan.angle_increment)
    msg = LaserScan(
        header=_header(scan.stamp_ns, scan.frame_id),
        angle_min=amin,
        angle_max=angle_max(amin, inc, scan.ranges.size),
        angle_increment=inc,
        time_increment=0.0,
        scan_time=to_float32(scan_time),
        range_min=to_float32(scan.range_min),
        range_max=to_float32(scan.range_max),
    )
    # array.array from raw bytes: ~1 us for 1000 beams; assigning a numpy array or a list is
    # 40-120x slower (element-wise conversion in the generated setter).
    msg.ranges = array.array("f", np.ascontiguousarray(scan.ranges, dtype=np.float32).tobytes())
    return msg


def laser_scan_to_scan(msg: LaserScan, mount: tuple[float, float, float]) -> Scan:
    """:class:`Scan` of a LaserScan message; ``mount`` (x, y, yaw) in the load frame is not in
    the message and comes from the receiver's configuration."""
    return Scan(
        frame_id=msg.header.frame_id,
        stamp_ns=time_ns(msg.header.stamp),
        ranges=np.array(msg.ranges, dtype=np.float32, copy=True),
        angle_min=to_float32(msg.angle_min),
        angle_increment=to_float32(msg.angle_increment),
        range_min=to_float32(msg.range_min),
        range_max=to_float32(msg.range_max),
        mount=tuple(float(v) for v in mount),
    )


def wrench_to_msg(w: Wrench, frame_id: str = LOAD_ALIGNED_FRAME) -> WrenchStamped:
    """``geometry_msgs/WrenchStamped`` of a planar wrench (force.x, force.y, torque.z), in
    ``load_aligned`` (world axes, torque about the COM) unless told otherwise."""
    msg = WrenchStamped(header=_header(w.stamp_ns, frame_id))
    msg.wrench.force.x = float(w.fx)
    msg.wrench.force.y = float(w.fy)
    msg.wrench.torque.z = float(w.mz)
    return msg


def msg_to_wrench(msg: WrenchStamped) -> Wrench:
    """Planar :class:`Wrench` of a WrenchStamped (the frame id is not checked)."""
    f = msg.wrench.force
    return Wrench(float(f.x), float(f.y), float(msg.wrench.torque.z), time_ns(msg.header.stamp))


def obstacles_to_markers(
    obstacles: Sequence[ObstacleShape], stamp_ns: int, frame_id: str = WORLD_FRAME
) -> MarkerArray:
    """One LINE_STRIP marker per obstacle (no DELETEALL, so ids stay stable in RViz)."""
    ids = [o.id for o in obstacles]
    if len(set(ids)) != len(ids):
        raise ValueError("obstacle ids must be unique")
    markers = []
    for o in obstacles:
        ns, pts = shape_to_strip(o)
        m = Marker(
            header=_header(stamp_ns, frame_id),
            ns=ns,
            id=o.id,
            type=Marker.LINE_STRIP,
            action=Marker.ADD,
        )
        m.pose.orientation.w = 1.0
        m.scale.x = LINE_WIDTH
        m.color.r, m.color.g, m.color.b, m.color.a = COLOR_MOVING if o.moving else COLOR_STATIC
        m.points = [Point(x=float(px), y=float(py), z=0.0) for px, py in pts.tolist()]
        markers.append(m)
    return MarkerArray(markers=markers)


def markers_to_obstacles(msg: MarkerArray) -> list[ObstacleShape]:
    """Inverse of :func:`obstacles_to_markers`: geometry only, velocities decode as (0, 0)."""
    out = []
    for m in msg.markers:
        if m.type != Marker.LINE_STRIP or m.action != Marker.ADD:
            raise ValueError(f"marker {m.ns}/{m.id} is not an ADD LINE_STRIP")
        pts = np.array([(p.x, p.y) for p in m.points], dtype=np.float64).reshape(-1, 2)
        out.append(strip_to_shape(m.id, m.ns, pts))
    return out


def diagnostics_status(
    agent: str, diagnostics: Mapping[str, Any], stamp_ns: int | None = None
) -> DiagnosticStatus:
    """One step's ``DiagnosticStatus`` of :func:`~.diagnostics_wire.status_fields` (each key a
    KeyValue holding JSON, see :mod:`.diagnostics_wire`; with ``stamp_ns``, its last KeyValue)."""
    level, name, message, hardware_id, values = status_fields(agent, diagnostics, stamp_ns)
    return DiagnosticStatus(
        level=bytes([level]),
        name=name,
        hardware_id=hardware_id,
        message=message,
        values=[KeyValue(key=k, value=v) for k, v in values],
    )


def diagnostics_to_msg(
    agent: str, stamp_ns: int, diagnostics: Mapping[str, Any]
) -> DiagnosticArray:
    """One step's diagnostics as a message: a batch of one (:func:`diagnostics_batch_to_msg`),
    stamped with the sensor time the command answered."""
    return diagnostics_batch_to_msg(agent, [(stamp_ns, diagnostics)])


def diagnostics_array(stamp_ns: int, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
    """A batch of :func:`diagnostics_status` statuses (each with its ``stamp_ns``, oldest first)
    as one message, the header at ``stamp_ns``, the newest step's time."""
    if not statuses:
        raise ValueError("a batch needs at least one step")
    return DiagnosticArray(header=_header(stamp_ns, ""), status=list(statuses))


def diagnostics_batch_to_msg(
    agent: str, steps: Sequence[tuple[int, Mapping[str, Any]]]
) -> DiagnosticArray:
    """Consecutive steps' diagnostics of ``agent`` in one message, as an agent node publishes
    them (``diagnostics_batch`` steps per message: fewer messages per step, docs/ros.md): one
    status per step, oldest first, each as in :func:`diagnostics_to_msg` plus a last KeyValue
    ``stamp_ns`` (the step's sensor time, in ns); the header has the newest step's time."""
    if not steps:
        raise ValueError("a batch needs at least one step")
    return diagnostics_array(
        steps[-1][0], [diagnostics_status(agent, diag, stamp) for stamp, diag in steps]
    )


def statuses_msg(stamp_ns: int, statuses: Sequence[Any]) -> DiagnosticArray:
    """Plain statuses (``level``, ``name``, ``message``, ``hardware_id``, ``values`` as
    ``(key, text)``: :class:`cotransport_sim.health.Status`) as one ``DiagnosticArray`` for the
    ``/diagnostics`` bus, the header at ``stamp_ns`` (simulation time)."""
    return DiagnosticArray(
        header=_header(stamp_ns, ""),
        status=[
            DiagnosticStatus(
                level=bytes([s.level]),
                name=s.name,
                message=s.message,
                hardware_id=s.hardware_id,
                values=[KeyValue(key=k, value=v) for k, v in s.values],
            )
            for s in statuses
        ],
    )


def safety_summary_msg(agent: str, stamp_ns: int, window: Mapping[str, Any]) -> DiagnosticArray:
    """The 1 Hz ``/diagnostics`` summary of ``agent``'s last second of steps: one status named
    ``<agent>/controller: safety`` with plain-text values (the convention of the diagnostics
    tools). ``window`` holds ``steps``, ``level`` (the worst of the second), ``message``,
    ``psi``, ``min_h_d`` with its ``worst_barrier``, the counts ``relaxed``, ``failed``,
    ``rejected_inputs``, and whether it is ``active`` (``~/activate``) with the steps it
    answered with zero while inactive, ``inactive_steps``, when the window has them."""
    keys = ["steps", "psi", "min_h_d", "worst_barrier", "relaxed", "failed", "rejected_inputs"]
    keys += [k for k in ("active", "inactive_steps") if k in window]
    values = [KeyValue(key=k, value=_plain(window.get(k))) for k in keys]
    status = DiagnosticStatus(
        level=bytes([int(window.get("level", 0))]),
        name=f"{agent}/controller: safety",
        hardware_id=agent,
        message=str(window.get("message", "")),
        values=values,
    )
    return DiagnosticArray(header=_header(stamp_ns, ""), status=[status])


def transform_msg(
    parent: str, child: str, pose: tuple[float, float, float], stamp_ns: int
) -> TransformStamped:
    """``geometry_msgs/TransformStamped`` of a planar pose ``(x, y, yaw)`` of ``child`` in
    ``parent``."""
    msg = TransformStamped(header=_header(stamp_ns, parent), child_frame_id=child)
    x, y, yaw = pose
    msg.transform.translation.x, msg.transform.translation.y = float(x), float(y)
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = yaw_to_quaternion(float(yaw))
    return msg


def tf_message_type():
    """``tf2_msgs/TFMessage``, or ``None`` where tf2_msgs is not installed (the pip wheels have
    no tf2_msgs; a system ROS install and the Docker image do)."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


def serialize(msg: Any) -> bytes:
    """The CDR bytes of a message, as it travels over DDS (what a rosbag2 bag stores)."""
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def _plain(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return "" if v is None else str(v)


def msg_to_diagnostics(msg: DiagnosticArray) -> tuple[str, int, dict[str, Any]]:
    """``(agent, stamp_ns, diagnostics)`` of :func:`diagnostics_to_msg`'s message (a batch of
    exactly one step)."""
    if len(msg.status) != 1:
        raise ValueError("expected exactly one DiagnosticStatus")
    return msg_to_diagnostics_batch(msg)[0]


def msg_to_diagnostics_batch(msg: DiagnosticArray) -> list[tuple[str, int, dict[str, Any]]]:
    """``[(agent, stamp_ns, diagnostics)]``, oldest first, of a message of
    :func:`diagnostics_batch_to_msg` (or of another node: one status whose last KeyValue is not
    ``stamp_ns`` takes the header's time). Raises ``ValueError`` for an empty message, a
    status of several without its ``stamp_ns``, or one that is not a non-negative integer
    (:func:`~cotransport_msgs_py.diagnostics_cdr.batch_steps`, which the simulator applies to
    the serialized message)."""
    return batch_steps(
        time_ns(msg.header.stamp),
        [(st.name, [(kv.key, kv.value) for kv in st.values]) for st in msg.status],
    )


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


def parameter_descriptor(
    description: str,
    *,
    integer: bool = False,
    low: float | None = None,
    high: float | None = None,
    read_only: bool = True,
) -> ParameterDescriptor:
    """A read-only parameter's descriptor; a number with a bound gets the range (``ros2 param
    describe`` shows it, and rclpy refuses a value outside it): ``integer_range`` or
    ``floating_point_range``, from ``low`` to ``high`` inclusive, unbounded side at the type's
    limit (``inf`` for doubles), step 0 (any value)."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if low is None and high is None:
        return desc
    if integer:
        lo = INT64_MIN if low is None else math.ceil(low)
        hi = INT64_MAX if high is None else math.floor(high)
        desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
    else:
        lo = -math.inf if low is None else float(low)
        hi = math.inf if high is None else float(high)
        desc.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return desc


def range_text(low: float | None, high: float | None) -> str:
    """``>= 0``, ``<= 1`` or ``in [0, 1]``: the rule of a bounded number."""
    if high is None:
        return f">= {low:g}"
    if low is None:
        return f"<= {high:g}"
    return f"in [{low:g}, {high:g}]"


SCENE_COLORS = {
    "load": (0.12, 0.35, 0.85, 1.0),
    "leader": (0.85, 0.15, 0.15, 1.0),
    "follower": (0.1, 0.6, 0.25, 1.0),
    "force": (0.95, 0.6, 0.1, 1.0),
    "hits": (0.9, 0.1, 0.1, 0.8),
    "desired": (0.2, 0.75, 0.3, 0.9),
}
"""RGBA of the scene markers, by part and role."""
AGENT_DIAMETER_M = 0.12


def _marker(ns: str, id_: int, kind: int, stamp_ns: int, color: tuple, frame_id: str) -> Marker:
    m = Marker(header=_header(stamp_ns, frame_id), ns=ns, id=id_, type=kind, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.color.r, m.color.g, m.color.b, m.color.a = color
    return m


def _points(xy: np.ndarray) -> list[Point]:
    return [Point(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(xy).reshape(-1, 2).tolist()]


def scene_to_markers(scene: Any, stamp_ns: int, frame_id: str = WORLD_FRAME) -> MarkerArray:
    """RViz markers of a :class:`cotransport_sim.scene.SceneView`: the load outline (ns
    ``load``, a closed LINE_STRIP), every agent (``agents/leader``, ``agents/follower``:
    a SPHERE at its attachment midpoint, and a TEXT with its name), its force (``forces``: an
    ARROW to its ``force_tip``), its laser hits (``hits``: POINTS) and the desired
    path (``desired``: LINE_STRIP). Ids are stable per agent, so RViz replaces markers in
    place."""
    out = []
    load = _marker("load", 0, Marker.LINE_STRIP, stamp_ns, SCENE_COLORS["load"], frame_id)
    load.scale.x = LINE_WIDTH
    load.points = _points(np.vstack([scene.load, scene.load[:1]]))
    out.append(load)
    for i, a in enumerate(scene.agents):
        dot = _marker(
            f"agents/{a.role}", i, Marker.SPHERE, stamp_ns, SCENE_COLORS[a.role], frame_id
        )
        dot.pose.position.x, dot.pose.position.y = float(a.position[0]), float(a.position[1])
        dot.scale.x = dot.scale.y = dot.scale.z = AGENT_DIAMETER_M
        label = _marker(
            "names", i, Marker.TEXT_VIEW_FACING, stamp_ns, (1.0, 1.0, 1.0, 1.0), frame_id
        )
        label.pose.position.x, label.pose.position.y = dot.pose.position.x, dot.pose.position.y
        label.pose.position.z = 0.15
        label.scale.z = 0.1
        label.text = a.name
        arrow = _marker("forces", i, Marker.ARROW, stamp_ns, SCENE_COLORS["force"], frame_id)
        arrow.points = _points(np.vstack([a.position, a.force_tip]))
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.02, 0.05, 0.05
        hits = _marker("hits", i, Marker.POINTS, stamp_ns, SCENE_COLORS["hits"], frame_id)
        hits.scale.x = hits.scale.y = 0.03
        hits.points = _points(scene.hits.get(a.name, np.zeros((0, 2))))
        out += [dot, label, arrow, hits]
    path = _marker("desired", 0, Marker.LINE_STRIP, stamp_ns, SCENE_COLORS["desired"], frame_id)
    path.scale.x = 0.5 * LINE_WIDTH
    path.points = _points(scene.desired)
    if not path.points:
        path.action = Marker.DELETE
    out.append(path)
    return MarkerArray(markers=out)
