"""QoS profiles of the cotransport topics.

``mode`` is the run mode: ``"lockstep"`` (the simulator waits for every agent's wrench before it
steps, so no observation may be lost) or ``"realtime"`` (sensor streams where the newest sample
matters more than every sample).
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

LOCKSTEP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Odom/scan/wrench/clock in lockstep: reliable, keep-last 10, volatile (nothing is lost while
at most 10 messages are in flight, which lockstep guarantees)."""

SENSOR_QOS = QoSProfile(
    history=qos_profile_sensor_data.history,
    depth=qos_profile_sensor_data.depth,
    reliability=qos_profile_sensor_data.reliability,
    durability=qos_profile_sensor_data.durability,
)
"""Sensors in realtime mode: a copy of ``rclpy.qos.qos_profile_sensor_data`` (best effort,
keep-last 5, volatile)."""

LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""``/obstacles`` markers: reliable, transient-local, depth 1, so a late RViz still gets them."""

CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""``/clock`` as the simulator publishes it: reliable, keep-last 10, volatile. rclpy's own
time source subscribes best effort, depth 1, which a reliable publisher serves."""

COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Wrench commands, both modes: reliable, keep-last 10, volatile. A command is small and each
one matters (lockstep blocks on it; in realtime a dropped command holds a stale wrench)."""

DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""``/<agent>/diagnostics``: reliable, keep-last 100 (a recorder wants every step)."""

MODES = ("lockstep", "realtime")


def _check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}: expected one of {MODES}")
    return mode


def sensor_qos(mode: str) -> QoSProfile:
    """QoS of an agent's *subscriptions* to its odom and scan: :data:`LOCKSTEP_QOS` (nothing
    may be lost) or, in realtime, :data:`SENSOR_QOS` (best effort: the newest sample)."""
    return LOCKSTEP_QOS if _check_mode(mode) == "lockstep" else SENSOR_QOS


SENSOR_PUBLISHER_QOS = LOCKSTEP_QOS
"""QoS of the simulator's sensor *publishers* (odom, scan, ``/load/odom``) in both modes:
reliable, keep-last 10 (REP-2003: publish sensor data reliable, let subscribers choose). A
reliable publisher serves reliable subscribers (RViz's default) and best-effort ones alike;
a best-effort publisher would serve no reliable subscriber at all."""


def command_qos(mode: str) -> QoSProfile:
    """QoS of wrench topics: :data:`COMMAND_QOS` (reliable, depth 10) in both modes."""
    _check_mode(mode)
    return COMMAND_QOS


CLOCK_KEEPALIVE_S = 0.5
"""The simulator publishes /clock at least this often while it runs (paused and waiting
included); an agent that hears none for a few of these periods knows the simulator is gone."""
