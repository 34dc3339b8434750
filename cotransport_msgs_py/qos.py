"""QoS profiles of the cotransport topics.

``mode`` is the run mode: ``"lockstep"`` (the simulator waits for every agent's wrench before it
steps, so no observation may be lost) or ``"realtime"`` (sensor streams where the newest sample
matters more than every sample).
"""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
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


LIVELINESS_LEASE_S = 1.5
"""The default QoS liveliness lease of every agent's wrench publisher and of the simulator's
watch on it (``sim.liveliness_lease_s``): DDS asserts an AUTOMATIC publisher's liveliness from
its participant's own threads (every 2/3 of the lease, as rmw_fastrtps sets it), so a busy or
compiling agent stays alive, and a killed one (SIGKILL, a crash: nothing tells the graph) is
noticed by the simulator within the lease plus its 0.25 s poll, under 2 s. Without it Fast DDS
takes its participant lease, 20 s."""


def wrench_publisher_qos(mode: str, lease_s: float = LIVELINESS_LEASE_S) -> QoSProfile:
    """An agent's wrench *publisher*: :func:`command_qos` with an AUTOMATIC liveliness lease of
    ``lease_s`` seconds (0: none, the DDS default, infinite). A subscriber that requests no
    lease (every default one: the simulator's data subscription, ``ros2 topic echo``) matches
    it as any other."""
    qos = command_qos(mode)
    if lease_s <= 0:
        return qos
    return QoSProfile(
        history=qos.history,
        depth=qos.depth,
        reliability=qos.reliability,
        durability=qos.durability,
        liveliness=LivelinessPolicy.AUTOMATIC,
        liveliness_lease_duration=Duration(nanoseconds=round(lease_s * 1e9)),
    )


def liveliness_watch_qos(lease_s: float) -> QoSProfile:
    """The simulator's *watch* on an agent's wrench topic: a second subscription that requests
    the lease (DDS judges a publisher's liveliness by the lease its subscriber requests), best
    effort and depth 1, never read (its messages are the data subscription's too). It matches
    only publishers that offer a lease of at most ``lease_s`` (ours); a publisher with none
    (infinite: a stock controller, a test's node) does not match it, and its messages still
    reach the data subscription."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
        liveliness=LivelinessPolicy.AUTOMATIC,
        liveliness_lease_duration=Duration(nanoseconds=round(lease_s * 1e9)),
    )


BUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""``/diagnostics`` (the diagnostics bus), every node: reliable, keep-last 10, volatile (as
diagnostic_updater publishes)."""

TF_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""``/tf``: reliable, keep-last 100, volatile (tf2_ros's TransformBroadcaster)."""

TF_STATIC_QOS = LATCHED_QOS
"""``/tf_static``: reliable, transient local, depth 1 (tf2_ros's StaticTransformBroadcaster)."""


def offered_qos(
    topic: str, mode: str = "lockstep", lease_s: float = LIVELINESS_LEASE_S
) -> QoSProfile | None:
    """The QoS its publisher offers on a topic of the contract (with or without the team's
    namespace in front), as a bag records it (rosbag2's ``offered_qos_profiles``), so that a
    replay offers the same: ``/obstacles`` and ``/tf_static`` transient local, the rest
    volatile. ``None`` for a topic that is not the contract's."""
    tail = topic.rstrip("/").rsplit("/", 1)[-1]
    if topic.endswith("/obstacles") or topic == "/tf_static":
        return LATCHED_QOS
    if topic == "/tf":
        return TF_QOS
    if topic == "/diagnostics":
        return BUS_QOS
    if topic == "/clock":
        return CLOCK_QOS
    if tail == "wrench":
        return wrench_publisher_qos(mode, lease_s)
    if tail == "diagnostics":
        return DIAGNOSTICS_QOS
    if tail == "cmd_vel":
        return COMMAND_QOS
    if tail in ("odom", "scan", "scene_markers"):
        return SENSOR_PUBLISHER_QOS
    return None
