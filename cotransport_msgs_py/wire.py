"""Numeric encodings of the wire, shared by both shells so that they see identical numbers.

The ROS messages carry orientation as a quaternion and time as (sec, nanosec). The in-process
runner passes the same values through these same functions, so a controller gets bit-identical
observations whether they came over DDS or not.
"""

from __future__ import annotations

import math

NS_PER_S = 1_000_000_000
_INT32_MAX = 2**31 - 1


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` about +z."""
    half = 0.5 * yaw
    return (0.0, 0.0, math.sin(half), math.cos(half))


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw in (-pi, pi] of a quaternion (any norm; the planar part is used)."""
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def wire_yaw(yaw: float) -> float:
    """``yaw`` as a receiver decodes it after the quaternion encoding."""
    return quaternion_to_yaw(*yaw_to_quaternion(yaw))


def ns_to_stamp(t_ns: int) -> tuple[int, int]:
    """Integer nanoseconds -> ``(sec, nanosec)`` of builtin_interfaces/Time."""
    if t_ns < 0:
        raise ValueError("negative time")
    return divmod(int(t_ns), NS_PER_S)


def time_fields(t_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of ``builtin_interfaces/Time`` for ``t_ns`` integer nanoseconds
    (0 <= t < 2**31 s)."""
    sec, nanosec = ns_to_stamp(t_ns)
    if sec > _INT32_MAX:
        raise ValueError(f"time {t_ns} ns overflows builtin_interfaces/Time.sec (int32)")
    return sec, nanosec


def stamp_to_ns(sec: int, nanosec: int) -> int:
    return int(sec) * NS_PER_S + int(nanosec)


def ns_to_s(t_ns: int) -> float:
    return t_ns / NS_PER_S


def period_ns(hz: float) -> int:
    """Control or physics period in integer nanoseconds."""
    return round(NS_PER_S / hz)
