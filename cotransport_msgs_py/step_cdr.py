"""A lockstep step's messages as CDR bytes, written and read without ROS message objects (pure,
no ROS): ``nav_msgs/Odometry``, ``sensor_msgs/LaserScan``, ``geometry_msgs/WrenchStamped`` and
``rosgraph_msgs/Clock``.

Every step the simulator sends each agent its odometry and scans and takes back its wrench.
Building the nested Python objects of a message and converting them to and from C cost more
than the fields themselves (an ``Odometry`` with its two 36-double covariances takes about
40 µs to deserialize): a bare skeleton of the lockstep fan-out ran 0.3-0.7 ms per step faster
on 2 cores with the bytes written and read directly (docs/performance.md). So the simulator
publishes these bytes (``Publisher.publish(bytes)``) and takes the wrenches with a raw
subscription, and an agent does the same the other way round.

The bytes are those that rclpy's ``serialize_message`` makes of the same message (XCDR1, little
endian: :mod:`.cdr`), with the alignment padding zeroed; tests/test_step_cdr.py checks that rclpy
reads them as that message and that these readers read rclpy's bytes. Any ROS 2 tool sees
ordinary messages, and any publisher's messages (a typed one included) are read here.

The numbers go through the same encoders as :mod:`.convert` (:mod:`.odom_wire`,
:mod:`.scan_wire`), so the bytes path and the message path give bit-identical values.

Layouts, after the header's ``stamp`` (int32 sec, uint32 nanosec) and ``frame_id``:

- Odometry: ``child_frame_id``; 8-aligned, 85 doubles: ``pose.pose`` (position x, y, z,
  orientation x, y, z, w), ``pose.covariance`` (36), ``twist.twist`` (linear x, y, z, angular
  x, y, z), ``twist.covariance`` (36).
- LaserScan: 7 float32 (``angle_min``, ``angle_max``, ``angle_increment``, ``time_increment``,
  ``scan_time``, ``range_min``, ``range_max``), ``ranges`` and ``intensities`` (each a uint32
  count and its float32 values).
- WrenchStamped: 8-aligned, 6 doubles: force x, y, z, torque x, y, z.
- Clock: the stamp only (``/clock``, sent every step and taken by every agent's time source).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from cotransport_msgs_py.cdr import (
    ENCAPSULATION,
    HEADER,
    PAD,
    STAMP,
    U32,
    align8,
    check_encapsulation,
    name_chunk,
    pad8,
    read_string,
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
from cotransport_msgs_py.wire import stamp_to_ns, time_fields

ODOMETRY = "nav_msgs/msg/Odometry"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
CLOCK = "rosgraph_msgs/msg/Clock"

_ODOM_DOUBLES = struct.Struct("<85d")
_POSE = struct.Struct("<7d")
_TWIST = struct.Struct("<6d")
_TWIST_AT = 8 * (7 + 36)
"""Offset of ``twist.twist`` from ``pose.pose``."""
_SCAN_FIELDS = struct.Struct("<7f")
_F32 = np.dtype("<f4")


class Serialized(NamedTuple):
    """A message as its CDR bytes, with its type (``pkg/msg/Type``): what the simulator
    publishes as it is and what a bag records as it is."""

    type_name: str
    data: bytes


class OdometryFields(NamedTuple):
    """The fields of a ``nav_msgs/Odometry``."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    pose: tuple[float, ...]
    """position x, y, z, orientation x, y, z, w"""
    pose_covariance: tuple[float, ...]
    twist: tuple[float, ...]
    """linear x, y, z, angular x, y, z (in ``child_frame_id``)"""
    twist_covariance: tuple[float, ...]

    def load_state(self) -> LoadState:
        """The :class:`LoadState`, as ``convert.odometry_to_load_state`` decodes it."""
        x, y, _, qx, qy, qz, qw = self.pose
        bx, by, _, _, _, wz = self.twist
        return decode_state(x, y, qx, qy, qz, qw, bx, by, wz)


class LaserScanFields(NamedTuple):
    """The fields of a ``sensor_msgs/LaserScan`` (the float32 ones as Python floats)."""

    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    """float32, a copy of its own"""
    intensities: np.ndarray

    def scan(self, mount: tuple[float, float, float]) -> Scan:
        """The :class:`Scan`, as ``convert.laser_scan_to_scan`` decodes it; ``mount`` comes
        from the receiver's configuration."""
        return Scan(
            frame_id=self.frame_id,
            stamp_ns=self.stamp_ns,
            ranges=self.ranges,
            angle_min=self.angle_min,
            angle_increment=self.angle_increment,
            range_min=self.range_min,
            range_max=self.range_max,
            mount=tuple(float(v) for v in mount),
        )


class WrenchStampedFields(NamedTuple):
    """The fields of a ``geometry_msgs/WrenchStamped``."""

    stamp_ns: int
    frame_id: str
    force: tuple[float, float, float]
    torque: tuple[float, float, float]

    def wrench(self) -> Wrench:
        """The planar :class:`Wrench` (force x, y, torque z), as ``convert.msg_to_wrench``."""
        return Wrench(self.force[0], self.force[1], self.torque[2], self.stamp_ns)


@functools.lru_cache(maxsize=256)
def _head(*frame_ids: str) -> tuple[bytes, int]:
    """``(bytes after the stamp, body length)`` of a header whose frame id is ``frame_ids[0]``
    and of any strings that follow it (``child_frame_id``), each 4-aligned."""
    body = bytearray()
    n = STAMP.size
    for f in frame_ids:
        body += PAD[(n + len(body)) & 3]
        body += name_chunk(f)
    return bytes(body), n + len(body)


def _stamp(stamp_ns: int) -> bytes:
    return STAMP.pack(*time_fields(stamp_ns))


@functools.lru_cache(maxsize=256)
def _odometry_template(
    frame_id: str,
    child_frame_id: str,
    pose_variance: tuple[float, ...] | None,
    twist_variance: tuple[float, ...] | None,
) -> tuple[bytes, int]:
    """``(the message at stamp 0, zero pose and twist; offset of pose.pose)``."""
    strings, n = _head(frame_id, child_frame_id)
    pose_cov = diagonal_covariance(pose_variance)
    twist_cov = diagonal_covariance(twist_variance)
    prefix = ENCAPSULATION + STAMP.pack(0, 0) + strings + pad8(n)
    doubles = _ODOM_DOUBLES.pack(*[0.0] * 7, *pose_cov, *[0.0] * 6, *twist_cov)
    return prefix + doubles, len(prefix)


def odometry_bytes(
    state: LoadState,
    stamp_ns: int,
    frame_id: str = WORLD_FRAME,
    child_frame_id: str = LOAD_FRAME,
    pose_variance: Sequence[float] | None = None,
    twist_variance: Sequence[float] | None = None,
) -> bytes:
    """The bytes of ``convert.load_state_to_odometry`` of the same arguments: pose in
    ``frame_id``, body-frame twist (REP-105), diagonal covariances (x, y, z, roll, pitch, yaw)
    or zero."""
    template, at = _odometry_template(
        frame_id,
        child_frame_id,
        None if pose_variance is None else tuple(map(float, pose_variance)),
        None if twist_variance is None else tuple(map(float, twist_variance)),
    )
    x, y, qx, qy, qz, qw = encode_pose(state)
    bx, by, wz = encode_twist(state)
    out = bytearray(template)
    STAMP.pack_into(out, HEADER, *time_fields(stamp_ns))
    _POSE.pack_into(out, at, x, y, 0.0, qx, qy, qz, qw)
    _TWIST.pack_into(out, at + _TWIST_AT, bx, by, 0.0, 0.0, 0.0, wz)
    return bytes(out)


def laser_scan_bytes(scan: Scan, scan_time: float = 0.0) -> bytes:
    """The bytes of ``convert.scan_to_laser_scan`` of the same arguments (float32 fields
    rounded, ``time_increment`` 0, no intensities)."""
    strings, n = _head(scan.frame_id)
    amin = to_float32(scan.angle_min)
    inc = to_float32(scan.angle_increment)
    ranges = np.ascontiguousarray(scan.ranges, dtype=_F32)
    fields = _SCAN_FIELDS.pack(
        amin,
        angle_max(amin, inc, ranges.size),
        inc,
        0.0,
        to_float32(scan_time),
        to_float32(scan.range_min),
        to_float32(scan.range_max),
    )
    return b"".join(
        (
            ENCAPSULATION,
            _stamp(scan.stamp_ns),
            strings,
            PAD[n & 3],
            fields,
            U32.pack(ranges.size),
            ranges.tobytes(),
            U32.pack(0),
        )
    )


@functools.lru_cache(maxsize=64)
def _wrench_head(frame_id: str) -> bytes:
    """The header's bytes after the stamp, padded to the 8-aligned forces."""
    strings, n = _head(frame_id)
    return strings + pad8(n)


def wrench_bytes(w: Wrench, frame_id: str = LOAD_ALIGNED_FRAME) -> bytes:
    """The bytes of ``convert.wrench_to_msg`` of the same arguments (force.x, force.y,
    torque.z; the rest zero)."""
    forces = _TWIST.pack(float(w.fx), float(w.fy), 0.0, 0.0, 0.0, float(w.mz))
    return b"".join((ENCAPSULATION, _stamp(w.stamp_ns), _wrench_head(frame_id), forces))


def _truncated(type_name: str, e: Exception) -> ValueError:
    return ValueError(f"a truncated {type_name}: {e}")


def _header(data: bytes) -> tuple[int, str, int]:
    """``(stamp_ns, frame_id, offset after it)`` of a message that starts with a header."""
    sec, nanosec = STAMP.unpack_from(data, HEADER)
    frame_id, off = read_string(data, HEADER + STAMP.size)
    return stamp_to_ns(sec, nanosec), frame_id, off


def read_odometry(data: bytes) -> OdometryFields:
    """The fields of a serialized ``nav_msgs/Odometry``; ``ValueError`` for bytes that are
    not one."""
    data = bytes(data)
    check_encapsulation(data, "Odometry")
    try:
        stamp_ns, frame_id, off = _header(data)
        child_frame_id, off = read_string(data, off)
        v = _ODOM_DOUBLES.unpack_from(data, align8(off))
    except (struct.error, IndexError) as e:
        raise _truncated("Odometry", e) from None
    return OdometryFields(stamp_ns, frame_id, child_frame_id, v[:7], v[7:43], v[43:49], v[49:])


def _floats(data: bytes, off: int, what: str) -> tuple[np.ndarray, int]:
    (n,) = U32.unpack_from(data, off)
    end = off + 4 + 4 * n
    if end > len(data):
        raise ValueError(f"{n} {what} cannot fit in {len(data)} bytes")
    return np.frombuffer(data, _F32, n, off + 4).astype(np.float32), end


def read_laser_scan(data: bytes) -> LaserScanFields:
    """The fields of a serialized ``sensor_msgs/LaserScan``; ``ValueError`` for bytes that are
    not one."""
    data = bytes(data)
    check_encapsulation(data, "LaserScan")
    try:
        stamp_ns, frame_id, off = _header(data)
        off += -off & 3
        fields = _SCAN_FIELDS.unpack_from(data, off)
        ranges, off = _floats(data, off + _SCAN_FIELDS.size, "ranges")
        intensities, _ = _floats(data, off, "intensities")
    except (struct.error, IndexError) as e:
        raise _truncated("LaserScan", e) from None
    return LaserScanFields(stamp_ns, frame_id, *fields, ranges, intensities)


def read_wrench_stamped(data: bytes) -> WrenchStampedFields:
    """The fields of a serialized ``geometry_msgs/WrenchStamped``; ``ValueError`` for bytes
    that are not one."""
    data = bytes(data)
    check_encapsulation(data, "WrenchStamped")
    try:
        stamp_ns, frame_id, off = _header(data)
        v = _TWIST.unpack_from(data, align8(off))
    except (struct.error, IndexError) as e:
        raise _truncated("WrenchStamped", e) from None
    return WrenchStampedFields(stamp_ns, frame_id, v[:3], v[3:])


def clock_bytes(t_ns: int) -> bytes:
    """A serialized ``rosgraph_msgs/Clock`` of ``t_ns``: the header and the stamp only."""
    return ENCAPSULATION + _stamp(t_ns)


def read_clock(data: bytes) -> int:
    """The time [ns] of a serialized ``rosgraph_msgs/Clock``; ``ValueError`` for bytes that
    are not one."""
    data = bytes(data)
    check_encapsulation(data, "Clock")
    if len(data) < HEADER + STAMP.size:
        raise ValueError(f"a truncated Clock: {len(data)} bytes")
    return stamp_to_ns(*STAMP.unpack_from(data, HEADER))


def stamp_of(data: bytes) -> int | None:
    """The header stamp [ns] of a serialized stamped message, ``None`` if it has none (too
    short, or not little-endian CDR): what a receiver may still answer a malformed one with."""
    if len(data) < HEADER + STAMP.size or bytes(data[:2]) != ENCAPSULATION[:2]:
        return None
    sec, nanosec = STAMP.unpack_from(data, HEADER)
    return stamp_to_ns(sec, nanosec) if sec >= 0 else None
