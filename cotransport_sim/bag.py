"""The messages of a control step, and a rosbag2 (MCAP) record of them.

:class:`StepMessages` builds, from the episode, every message the simulator node publishes in a
step (each agent's ``odom`` and ``scan``, ``/load/odom``, ``/obstacles`` while obstacles move,
``/scene_markers`` at :data:`SCENE_HZ`, ``/clock``) with the wire contract's converters; the
node publishes them and the in-process runner records the very same messages. The odometry and
scans, sent every step, are built as their CDR bytes (:class:`~cotransport_msgs_py.step_cdr.
Serialized`, :mod:`cotransport_msgs_py.step_cdr`), the rest as message objects.
:class:`BagRecorder` writes a rosbag2 bag with MCAP storage and the message definitions of ROS 2
Jazzy (``rosbags``), so that ``ros2 bag info``, ``ros2 bag play`` and Foxglove read it. A bag
holds one message per step on each sensor and wrench topic, and each step's status once on each
diagnostics topic (an agent node sends them in batches, ``diagnostics_batch`` steps per message;
the in-process runner one per message); re-sent sensors and second answers are not recorded.
Messages are stamped with the simulation time.

Each topic's connection carries the QoS its publisher offers (rosbag2's
``offered_qos_profiles``, :func:`cotransport_msgs_py.qos.offered_qos`), so that ``ros2 bag
play`` offers it again: ``/obstacles`` and ``/tf_static`` transient local (a late RViz display
still gets them), the rest volatile. The bag holds ``/tf`` (every step: ``world -> load``,
``world -> load_aligned``) and ``/tf_static`` (``world -> <agent>/odom``, ``load -> <agent>/
laser_<k>``) whether or not this install publishes them (the pip wheels have no tf2_msgs;
``rosbags`` writes the TFMessage), so a replay into RViz places the scans; over ROS it also
holds ``/diagnostics`` as the simulator and the agents publish it.

Needs the ``ros`` extra (the message classes) and ``rosbags`` (the ``record`` extra).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from cotransport_msgs_py.convert import (
    obstacles_to_markers,
    scene_to_markers,
    serialize,
    transform_msg,
)
from cotransport_msgs_py.step_cdr import (
    CLOCK,
    LASER_SCAN,
    ODOMETRY,
    Serialized,
    clock_bytes,
    laser_scan_bytes,
    odometry_bytes,
)
from cotransport_msgs_py.topics import (
    CLOCK_TOPIC,
    LOAD_ALIGNED_FRAME,
    LOAD_FRAME,
    LOAD_ODOM_TOPIC,
    OBSTACLES_TOPIC,
    SCENE_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    WORLD_FRAME,
    agent_load_frame,
    agent_odom_frame,
    laser_frame,
    odom_topic,
    scan_topic,
)
from cotransport_msgs_py.wire import yaw_to_quaternion
from cotransport_sim.episode import Episode
from cotransport_sim.scenario import ConfigError
from cotransport_sim.scene import SceneBuilder

Transform = tuple[str, str, tuple[float, float, float], int]
"""``(parent, child, (x, y, yaw), stamp_ns)``: a planar transform of ``child`` in ``parent``."""
MARKER_HZ = 10.0
"""How often ``/obstacles`` is re-published while obstacles move."""
SCENE_HZ = 5.0
"""How often ``/scene_markers`` is published (simulation time)."""


class StepMessages:
    """The messages of each step of ``episode``, as ``(topic, message)`` pairs."""

    def __init__(self, episode: Episode, duration_s: float | None = None) -> None:
        self.episode = episode
        sc = episode.scenario
        self.scene_builder = SceneBuilder(sc, duration_s or sc.timing.duration_s)
        self.scene_every = max(1, round(sc.timing.control_hz / SCENE_HZ))
        n = sc.noise.odom
        floor = n.covariance_floor
        self.pose_var = [
            max(v, floor) for v in (n.position_std**2, n.position_std**2, 0, 0, 0, n.yaw_std**2)
        ]
        self.twist_var = [
            max(v, floor) for v in (n.velocity_std**2, n.velocity_std**2, 0, 0, 0, n.omega_std**2)
        ]
        self.truth_var = [floor] * 6
        """Ground truth is exact; its covariance still carries the floor, never zero."""
        self.scan_time = 1.0 / sc.timing.control_hz
        self.marker_every = max(1, round(sc.timing.control_hz / MARKER_HZ))
        self.has_lasers = {
            name: bool(a.lasers) for name, a in zip(sc.agent_names(), sc.agents, strict=True)
        }

    def sensors(self, agent: str) -> list[tuple[str, Serialized]]:
        """``agent``'s own scans and odometry of the current step, the odometry last: an agent
        in lockstep waits on it and takes the scans that came before it lazily (one wake-up
        per step, docs/ros.md)."""
        r = self.episode.readings[agent]
        out = []
        if self.has_lasers[agent]:
            out = [
                (scan_topic(agent), Serialized(LASER_SCAN, laser_scan_bytes(s, self.scan_time)))
                for s in r.scans
            ]
        odom = odometry_bytes(
            r.odom,
            r.stamp_ns,
            agent_odom_frame(agent),
            agent_load_frame(agent),
            pose_variance=self.pose_var,
            twist_variance=self.twist_var,
        )
        out.append((odom_topic(agent), Serialized(ODOMETRY, odom)))
        return out

    def truth(self) -> tuple[str, Serialized]:
        ep = self.episode
        odom = odometry_bytes(
            ep.world.state(), ep.t_ns, pose_variance=self.truth_var, twist_variance=self.truth_var
        )
        return LOAD_ODOM_TOPIC, Serialized(ODOMETRY, odom)

    def obstacles(self) -> tuple[str, Any]:
        ep = self.episode
        return OBSTACLES_TOPIC, obstacles_to_markers(ep.world.obstacles.shapes(ep.world.t), ep.t_ns)

    def obstacles_due(self) -> bool:
        """Moving obstacles are re-published every ``marker_every`` steps."""
        ep = self.episode
        return bool(ep.world.kinematic) and len(ep.steps) % self.marker_every == 0

    def scene(self) -> tuple[str, Any]:
        """The RViz scene of this step (:mod:`cotransport_sim.scene`)."""
        ep = self.episode
        view = self.scene_builder.view(ep.world, ep.readings)
        return SCENE_TOPIC, scene_to_markers(view, ep.t_ns)

    def transform_poses(self) -> list[Transform]:
        """``world -> load`` (the true pose) and ``world -> load_aligned`` (at the COM, world
        axes: the frame of the wrenches) now."""
        ep = self.episode
        s = ep.world.state()
        return [
            (WORLD_FRAME, LOAD_FRAME, (s.x, s.y, s.theta), ep.t_ns),
            (WORLD_FRAME, LOAD_ALIGNED_FRAME, (s.x, s.y, 0.0), ep.t_ns),
        ]

    def static_transform_poses(self) -> list[Transform]:
        """``world -> <agent>/odom`` (the identity: each agent's odometry frame, REP-105,
        coincides with the world; what it senses drifts inside it) and ``load ->
        <agent>/laser_<k>`` from every laser's mount (REP-105: sensors below the body
        frame)."""
        sc = self.episode.scenario
        names = sc.agent_names()
        return [(WORLD_FRAME, agent_odom_frame(n), (0.0, 0.0, 0.0), 0) for n in names] + [
            (LOAD_FRAME, laser_frame(name, k), tuple(las.mount), 0)
            for name, agent in zip(names, sc.agents, strict=True)
            for k, las in enumerate(agent.lasers)
        ]

    def transforms(self) -> list[Any]:
        """:meth:`transform_poses` as ``geometry_msgs/TransformStamped``."""
        return [transform_msg(*t) for t in self.transform_poses()]

    def static_transforms(self) -> list[Any]:
        """:meth:`static_transform_poses` as ``geometry_msgs/TransformStamped``."""
        return [transform_msg(*t) for t in self.static_transform_poses()]

    def clock(self) -> tuple[str, Any]:
        return CLOCK_TOPIC, Serialized(CLOCK, clock_bytes(self.episode.t_ns))

    def step(self, agents: list[str], scene: bool = True) -> Iterator[tuple[str, Any]]:
        """Everything published at the start of the current step, in the simulator node's
        order: every agent's :meth:`sensors` in turn, then :meth:`for_tools`, ``/clock``
        last."""
        for a in agents:
            yield from self.sensors(a)
        yield from self.for_tools(scene)

    def for_tools(self, scene: bool = True) -> list[tuple[str, Any]]:
        """The step's ground truth, the obstacles (while they move, when due), the RViz scene
        (when due, and only with ``scene``: someone reads it, or a bag records it), and
        ``/clock``, last."""
        out = [self.truth()]
        if self.obstacles_due():
            out.append(self.obstacles())
        if scene and len(self.episode.steps) % self.scene_every == 0:
            out.append(self.scene())
        out.append(self.clock())
        return out


def _type_name(msg: Any) -> str:
    """``pkg/msg/Type`` of a rclpy message instance."""
    package = type(msg).__module__.split(".")[0]
    return f"{package}/msg/{type(msg).__name__}"


class BagRecorder:
    """A rosbag2 bag (MCAP storage, message definitions included) being written at ``path``
    (a folder that must not exist yet)."""

    def __init__(self, path: str | Path, mode: str = "lockstep", lease_s: float | None = None):
        """``mode`` and ``lease_s`` (the wrench publishers' liveliness lease) decide the QoS
        recorded for each topic (:func:`~cotransport_msgs_py.qos.offered_qos`)."""
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        from cotransport_msgs_py.qos import LIVELINESS_LEASE_S

        self.path = Path(path)
        self.mode = mode
        self.lease_s = LIVELINESS_LEASE_S if lease_s is None else lease_s
        self._serialize = serialize
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()
        self.closed = False

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """A message object, or a :class:`~cotransport_msgs_py.step_cdr.Serialized` one."""
        if isinstance(msg, Serialized):
            self.write_serialized(topic, msg.type_name, msg.data, t_ns)
        else:
            self.write_serialized(topic, _type_name(msg), self._serialize(msg), t_ns)

    def write_serialized(self, topic: str, type_name: str, data: bytes, t_ns: int) -> None:
        """A message already serialized (CDR, as taken from DDS) of type ``type_name``
        (``pkg/msg/Type``)."""
        conn = self._connections.get(topic)
        if conn is None:
            from cotransport_msgs_py.qos import offered_qos

            qos = offered_qos(topic, self.mode, self.lease_s)
            conn = self._writer.add_connection(
                topic,
                type_name,
                typestore=self._typestore,
                offered_qos_profiles=[] if qos is None else [bag_qos(qos)],
            )
            self._connections[topic] = conn
        self._writer.write(conn, int(t_ns), bytes(data))
        self.counts[topic] += 1

    def write_all(self, messages: Iterable[tuple[str, Any]], t_ns: int) -> None:
        for topic, msg in messages:
            self.write(topic, msg, t_ns)

    def write_tf(self, transforms: list[Transform], t_ns: int, static: bool = False) -> None:
        """``transforms`` as one ``tf2_msgs/TFMessage`` on ``/tf`` (``/tf_static``), written by
        rosbags (the pip wheels have no tf2_msgs)."""
        self.write_serialized(
            TF_STATIC_TOPIC if static else TF_TOPIC,
            TF_MESSAGE,
            tf_message_bytes(self._typestore, transforms),
            t_ns,
        )

    def close(self) -> None:
        """Finish the bag (its metadata); once."""
        if not self.closed:
            self._writer.close()
            self.closed = True


TF_MESSAGE = "tf2_msgs/msg/TFMessage"
INFINITE = (9223372036, 854775807)
"""How rosbag2 writes an infinite (default) QoS duration (RMW_DURATION_INFINITE)."""


def bag_qos(qos: Any) -> Any:
    """An rclpy ``QoSProfile`` as rosbags' ``Qos`` (what ``offered_qos_profiles`` holds), the
    defaults resolved as DDS resolves them (and ``ros2 bag record`` writes them): a zero
    duration infinite, the default liveliness automatic."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    def duration(d: Any) -> Any:
        ns = d.nanoseconds
        return QosTime(*INFINITE) if ns <= 0 else QosTime(*divmod(ns, 1_000_000_000))

    liveliness = QosLiveliness(int(qos.liveliness)) if int(qos.liveliness) else QosLiveliness(1)
    return Qos(
        history=QosHistory(int(qos.history)),
        depth=int(qos.depth),
        reliability=QosReliability(int(qos.reliability)),
        durability=QosDurability(int(qos.durability)),
        deadline=duration(qos.deadline),
        lifespan=duration(qos.lifespan),
        liveliness=liveliness,
        liveliness_lease_duration=duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def tf_message_bytes(typestore: Any, transforms: list[Transform]) -> bytes:
    """The CDR bytes of a ``tf2_msgs/TFMessage`` of planar ``transforms``, by rosbags."""
    t = typestore.types
    header, stamp = t["std_msgs/msg/Header"], t["builtin_interfaces/msg/Time"]
    msgs = []
    for parent, child, (x, y, yaw), stamp_ns in transforms:
        qx, qy, qz, qw = yaw_to_quaternion(float(yaw))
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        msgs.append(
            t["geometry_msgs/msg/TransformStamped"](
                header=header(stamp=stamp(sec=sec, nanosec=nanosec), frame_id=parent),
                child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=0.0),
                    rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    return bytes(typestore.serialize_cdr(t[TF_MESSAGE](transforms=msgs), TF_MESSAGE))


def open_bag(
    path: str | Path, key: str = "bag_dir", mode: str = "lockstep", lease_s: float | None = None
) -> BagRecorder:
    """A :class:`BagRecorder` at ``path``, or a :class:`ConfigError` naming ``key`` (the folder
    exists, or ``rosbags`` / the ROS message classes are not installed)."""
    if Path(path).exists():
        raise ConfigError(key, f"{path} exists already: a bag goes into a new folder")
    try:
        return BagRecorder(path, mode, lease_s)
    except ImportError as e:
        raise ConfigError(
            key, f"recording needs the ros and record extras ({e.name} is missing)"
        ) from None
