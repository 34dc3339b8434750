"""Numeric encoding of :class:`LoadState` as ``nav_msgs/Odometry`` carries it (pure, no ROS).

REP-105: the odometry twist is expressed in ``child_frame_id`` (the body frame ``load``), while
:class:`LoadState` holds world-frame ``vx, vy``. The sender rotates the world velocity into the
body frame, the receiver rotates it back. Both rotations use the yaw *as decoded from the
quaternion* (:func:`cotransport_msgs_py.wire.wire_yaw`), so sender and receiver agree on the
body frame exactly. :mod:`cotransport_msgs_py.convert` calls these functions, hence
:func:`through_odometry` is bit-identical to the ROS path by construction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from cotransport_msgs_py.types import LoadState
from cotransport_msgs_py.wire import quaternion_to_yaw, wire_yaw, yaw_to_quaternion


def world_to_body(theta: float, vx: float, vy: float) -> tuple[float, float]:
    """World-frame vector ``(vx, vy)`` in a body frame rotated by ``theta``: ``R(theta)^T v``."""
    c = math.cos(theta)
    s = math.sin(theta)
    return (c * vx + s * vy, -s * vx + c * vy)


def body_to_world(theta: float, bx: float, by: float) -> tuple[float, float]:
    """Body-frame vector ``(bx, by)`` in the world frame: ``R(theta) b``."""
    c = math.cos(theta)
    s = math.sin(theta)
    return (c * bx - s * by, s * bx + c * by)


def encode_pose(state: LoadState) -> tuple[float, float, float, float, float, float]:
    """Pose fields ``(x, y, qx, qy, qz, qw)`` of the odometry message (z is 0)."""
    return (float(state.x), float(state.y), *yaw_to_quaternion(float(state.theta)))


def encode_twist(state: LoadState) -> tuple[float, float, float]:
    """Body-frame twist ``(bx, by, wz)`` [m/s, m/s, rad/s] of the odometry message."""
    bx, by = world_to_body(wire_yaw(float(state.theta)), float(state.vx), float(state.vy))
    return (bx, by, float(state.omega))


def decode_state(
    x: float, y: float, qx: float, qy: float, qz: float, qw: float, bx: float, by: float, wz: float
) -> LoadState:
    """:class:`LoadState` (world-frame velocities, yaw in [-pi, pi]) from odometry fields."""
    theta = quaternion_to_yaw(qx, qy, qz, qw)
    vx, vy = body_to_world(theta, bx, by)
    return LoadState(float(x), float(y), theta, vx, vy, float(wz))


def diagonal_covariance(variance: Sequence[float] | None) -> tuple[float, ...]:
    """The 36 row-major entries of a covariance with diagonal ``variance`` (x, y, z, roll,
    pitch, yaw), all zero for ``None``."""
    cov = [0.0] * 36
    if variance is not None:
        if len(variance) != 6:
            raise ValueError("variance needs 6 values (x, y, z, roll, pitch, yaw)")
        for i, v in enumerate(variance):
            cov[7 * i] = float(v)
    return tuple(cov)


def through_odometry(state: LoadState) -> LoadState:
    """``state`` exactly as a receiver decodes it after the ``nav_msgs/Odometry`` encoding."""
    return decode_state(*encode_pose(state), *encode_twist(state))
