"""Numeric encoding of :class:`Scan` as ``sensor_msgs/LaserScan`` carries it (pure, no ROS).

The message stores ``angle_min``, ``angle_increment``, ``range_min`` and ``range_max`` as
float32, so a receiver sees them rounded. :func:`through_laser_scan` applies the same rounding,
letting the in-process path hand controllers the scan a DDS subscriber would decode. The
ranges are float32 already and travel bit-exactly (``+inf`` misses, ``-inf`` too close, NaN).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from cotransport_msgs_py.types import Scan


def to_float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (overflow -> ``±inf``), as a Python float."""
    return _to_float32(value, math.copysign(1.0, value))


@functools.lru_cache(maxsize=4096)
def _to_float32(value: float, sign: float) -> float:
    """Cached by value and sign (so that -0.0 is not served 0.0's entry)."""
    with np.errstate(over="ignore"):
        return float(np.float32(value))


def angle_max(angle_min: float, angle_increment: float, n: int) -> float:
    """``angle_max`` field: angle of the last beam (``angle_min`` for an empty scan), float32."""
    return to_float32(angle_min + max(n - 1, 0) * angle_increment)


def through_laser_scan(scan: Scan) -> Scan:
    """``scan`` exactly as a receiver decodes it after the ``sensor_msgs/LaserScan`` encoding."""
    return Scan(
        frame_id=scan.frame_id,
        stamp_ns=int(scan.stamp_ns),
        ranges=np.array(scan.ranges, dtype=np.float32, copy=True),
        angle_min=to_float32(scan.angle_min),
        angle_increment=to_float32(scan.angle_increment),
        range_min=to_float32(scan.range_min),
        range_max=to_float32(scan.range_max),
        mount=tuple(float(v) for v in scan.mount),
    )
