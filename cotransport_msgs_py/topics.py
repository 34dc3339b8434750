"""Topic names and frame ids: the one place where the simulator and the agents agree on them."""

from __future__ import annotations

import re

WORLD_FRAME = "world"
LOAD_FRAME = "load"
LOAD_ALIGNED_FRAME = "load_aligned"
"""The frame of every wrench: axes of ``world``, origin at the load's centre of mass. A
WrenchStamped's frame fixes both its axes and the point its torque is taken about, and the
agents' torques are about the COM (eqs. 6-8)."""
SIM_NODE = "cotransport_sim"
"""The simulator node (global namespace): ``/cotransport_sim``."""
AGENT_NODE = "controller"
"""Every agent's node name, in the namespace ``/<agent>``: ``/follower_1/controller``."""
CLOCK_TOPIC = "/clock"
OBSTACLES_TOPIC = "/obstacles"
DIAGNOSTICS_BUS = "/diagnostics"
"""The standard diagnostics bus (rqt_robot_monitor, diagnostic_aggregator, Foxglove): each
agent's 1 Hz summary, named ``<agent>/controller: safety``."""
SCENE_TOPIC = "/scene_markers"
"""RViz markers of the load, the agents, their forces and laser hits and the desired path
(visualization_msgs/MarkerArray, a few Hz). For tools only."""
LOAD_ODOM_TOPIC = "/load/odom"
"""Ground truth for tools (recorder, viewer, metrics). No agent subscribes to it."""

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def check_agent_name(agent: str) -> str:
    """Return ``agent`` if it is a valid ROS name token (and not ``load``), else raise."""
    if not _NAME.match(agent) or agent == "load":
        raise ValueError(f"invalid agent name {agent!r}: letters, digits, '_', not 'load'")
    return agent


def odom_topic(agent: str) -> str:
    """The load odometry as ``agent`` senses it (nav_msgs/Odometry)."""
    return f"/{check_agent_name(agent)}/odom"


def scan_topic(agent: str) -> str:
    """``agent``'s laser scans (sensor_msgs/LaserScan), one topic for all its lasers."""
    return f"/{check_agent_name(agent)}/scan"


def wrench_topic(agent: str) -> str:
    """``agent``'s applied wrench (geometry_msgs/WrenchStamped)."""
    return f"/{check_agent_name(agent)}/wrench"


def diagnostics_topic(agent: str) -> str:
    """``agent``'s controller diagnostics, for tools only."""
    return f"/{check_agent_name(agent)}/diagnostics"


def cmd_vel_topic(agent: str) -> str:
    """The operator's velocity command to leader ``agent`` (geometry_msgs/Twist, the
    teleop_twist_keyboard convention); only a leader with ``input: cmd_vel`` subscribes."""
    return f"/{check_agent_name(agent)}/cmd_vel"


def agent_odom_frame(agent: str) -> str:
    """The frame of ``agent``'s odometry (REP-105 ``odom``: world-fixed, its own): the
    ``header.frame_id`` of ``/<agent>/odom``. It coincides with ``world`` (the simulator's
    static ``world -> <agent>/odom`` is the identity); what an agent senses drifts from the
    truth inside it."""
    return f"{check_agent_name(agent)}/odom"


def agent_load_frame(agent: str) -> str:
    """The load as ``agent`` senses it (REP-105 ``base_link``): the ``child_frame_id`` of
    ``/<agent>/odom``, apart from the true ``load`` and from every other agent's, so that the
    truth and several agents' estimates sit in one TF tree."""
    return f"{check_agent_name(agent)}/load"


def laser_frame(agent: str, index: int) -> str:
    """Frame id of ``agent``'s ``index``-th laser."""
    return f"{check_agent_name(agent)}/laser_{index}"


TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
GLOBAL_TOPICS = frozenset({CLOCK_TOPIC, DIAGNOSTICS_BUS, TF_TOPIC, TF_STATIC_TOPIC})
"""Topics that stay global when the team runs in a namespace: ``use_sim_time`` listens to
``/clock``, and the diagnostics and TF tools listen to ``/diagnostics``, ``/tf`` and
``/tf_static``."""


def check_namespace(namespace: str) -> str:
    """``namespace`` normalised (``/`` for none, else ``/a/b`` without a trailing slash) if
    every token is a valid ROS name token, else raise :class:`ValueError`."""
    tokens = [t for t in namespace.strip().split("/") if t]
    for t in tokens:
        if not _NAME.match(t):
            raise ValueError(f"invalid namespace {namespace!r}: tokens of letters, digits, '_'")
    return "/" + "/".join(tokens)


def in_namespace(namespace: str, topic: str) -> str:
    """A contract topic (``/follower_1/odom``) as named when the team runs under ``namespace``
    (``/team_a/follower_1/odom``); the :data:`GLOBAL_TOPICS` and the root namespace leave it
    unchanged."""
    ns = check_namespace(namespace)
    if ns == "/" or topic in GLOBAL_TOPICS:
        return topic
    return ns + topic


def agent_subscriptions(agent: str, *, cmd_vel: bool = False) -> frozenset[str]:
    """The only topics ``agent``'s node may subscribe to: its own sensors and the clock (the
    no-communication rule, checked against the live ROS graph by the tests), and with
    ``cmd_vel`` (a leader driven by an operator) its own operator's :func:`cmd_vel_topic`."""
    own = {odom_topic(agent), scan_topic(agent), CLOCK_TOPIC}
    return frozenset(own | {cmd_vel_topic(agent)} if cmd_vel else own)
