"""ROS 2 simulator node: owns the world, publishes every agent's own sensors, applies wrenches.

    python -m cotransport_sim.sim_node --ros-args --params-file cotransport_sim.yaml

Publishes ``/clock`` (simulation time), per agent ``/<agent>/odom`` (the load as that agent
senses it, frame ``world``, child ``load``) and ``/<agent>/scan`` (frame ``<agent>/laser_<k>``),
the ground truth ``/load/odom`` and the obstacles ``/obstacles`` (RViz markers). Subscribes to
``/<agent>/wrench`` and, to record them, ``/<agent>/diagnostics``. Services (``std_srvs/Trigger``):
``~/pause``, ``~/resume``, ``~/step`` (one control step while paused; it answers once the step
is taken) and ``~/reset``. With ``start_paused`` the simulator holds at t = 0 once the agents
are connected, before it publishes anything of the run (meanwhile only ``/clock``, at 0, every
0.5 s, and its statuses on ``/diagnostics``): a tool attached meanwhile (RViz, Foxglove, a bag,
a test's probe) gets every message from the first; ``~/resume`` or ``~/step`` goes on, and
lockstep gives the run it gives unpaused, bit for bit. Run in a namespace
(``-r __ns:=/team_a``), the node puts every topic under it (``/team_a/follower_1/odom``,
``/team_a/load/odom``) except the global ``/clock``, ``/tf``, ``/tf_static`` and ``/diagnostics``
(:data:`~cotransport_msgs_py.topics.GLOBAL_TOPICS`).

Timing (``mode``): ``lockstep`` publishes the sensors of step k, waits until every agent's wrench
stamped t_k has arrived, then steps (deterministic; after ``lockstep_timeout_s`` a missing agent
is reported, counted in ``missed_commands`` and applies zero; halfway through the wait the step's
sensors are sent once more to the agents that have not answered). ``realtime`` steps on a
wall-clock timer at ``control_hz`` and holds each agent's latest wrench. The step loop is
:class:`~cotransport_sim.episode.Episode`, the same as the in-process runner's, so lockstep over
ROS reproduces ``cotransport_sim.run`` exactly.

Commands are screened, whoever publishes them: a wrench stamped with no step's time is
refused; a non-finite one, or one beyond the agent's actuator bound, answers its step with zero.
Both are counted per agent in ``rejected_commands`` and logged once per agent; the physics never
sees them.

At the end (duration reached, divergence, Ctrl-C/SIGTERM) the node writes the run's record to
``record_file`` (a pickled :class:`~cotransport_sim.recording.RunRecord`, which the launcher
turns into ``metrics.json``, ``trajectory.csv`` and ``report.png``) and, if ``out_dir`` is set,
those outputs itself. Exit code 0 for a finished run, 1 when the agents never connected, 2 for a
bad configuration.
"""

from __future__ import annotations

import contextlib
import math
import os
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from cotransport_agent.cli import print_help_if_asked
from cotransport_agent.heap import freeze_start_up
from cotransport_agent.params import ParameterError, unknown_overrides
from cotransport_agent.stop import StopSignals, exit_now
from cotransport_msgs_py.convert import (
    parameter_descriptor,
    range_text,
    statuses_msg,
    tf_message_type,
)
from cotransport_msgs_py.diagnostics_cdr import TYPE_NAME as DIAGNOSTICS_TYPE
from cotransport_msgs_py.diagnostics_cdr import steps_from_cdr
from cotransport_msgs_py.diagnostics_wire import INACTIVE
from cotransport_msgs_py.lean import LeanExecutor, LeanNode
from cotransport_msgs_py.qos import (
    BUS_QOS,
    CLOCK_KEEPALIVE_S,
    CLOCK_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    MODES,
    SENSOR_PUBLISHER_QOS,
    TF_QOS,
    command_qos,
    liveliness_watch_qos,
)
from cotransport_msgs_py.step_cdr import (
    WRENCH_STAMPED,
    Serialized,
    clock_bytes,
    read_wrench_stamped,
)
from cotransport_msgs_py.topics import (
    CLOCK_TOPIC,
    DIAGNOSTICS_BUS,
    LOAD_ALIGNED_FRAME,
    LOAD_ODOM_TOPIC,
    OBSTACLES_TOPIC,
    SCENE_TOPIC,
    SIM_NODE,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    diagnostics_topic,
    in_namespace,
    odom_topic,
    scan_topic,
    wrench_topic,
)
from cotransport_msgs_py.types import Wrench
from cotransport_sim.bag import BagRecorder, StepMessages, open_bag
from cotransport_sim.episode import Episode
from cotransport_sim.health import SimHealth
from cotransport_sim.recording import RunRecord, write_outputs
from cotransport_sim.scenario import ConfigError, load_scenario
from cotransport_sim.sim_control import (
    TRIGGER_SERVICES,
    offer_simulate_steps,
    offer_simulation_interfaces,
)

WATCHDOG_S = 0.02
GRAPH_CHECK_S = 0.25
"""How often the simulator checks that every agent still publishes its wrench."""
SETTLE_S = 0.3
"""Wait after every agent is matched before the first step (discovery of the other side)."""
DRAIN_S = 1.0
"""Lockstep: at the end, how long to wait at most for the last diagnostics to arrive."""
REALTIME_DRAIN_S = 0.3
"""Realtime: the same wait (an agent sends a partial batch of diagnostics within 0.1 s)."""
MAX_LAG_S = 0.1
"""Realtime: how far the simulation may fall behind the wall clock before it is re-anchored."""
HEALTH_S = 1.0
"""Period (wall clock) of the simulator's statuses on ``/diagnostics`` (:mod:`~cotransport_sim.
health`); an agent lost is reported at once."""
SLOWDOWN_VAR = "COTRANSPORT_TEST_LOCKSTEP_SLOWDOWN"
"""For tests only: a factor F > 1 in this environment variable makes each lockstep step take F
times as long (before it steps, the simulator waits F - 1 times what the step took so far, from
the previous step, a resume or a step request), so that a test suite can be run against a
lockstep loop slower than this machine's."""
_DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


def _slowdown() -> float:
    """The factor of :data:`SLOWDOWN_VAR` (1: none; a bad value is an error)."""
    text = os.environ.get(SLOWDOWN_VAR, "").strip()
    if not text:
        return 1.0
    try:
        factor = float(text)
    except ValueError:
        factor = math.nan
    if not factor >= 1.0 or math.isinf(factor):
        raise ConfigError(SLOWDOWN_VAR, f"must be a number >= 1, not {text!r}")
    return factor


def _ignore(_data: bytes) -> None:
    """The liveliness watch's messages are never taken (``LeanExecutor.ignore``)."""


def _payload(msg: Any) -> Any:
    """What a publisher sends: a message object, or the bytes of a :class:`Serialized` one."""
    return msg.data if isinstance(msg, Serialized) else msg


class SimNode(LeanNode):
    """The simulator. Raises :class:`ConfigError` for a bad scenario or parameter."""

    def __init__(self, argv: list[str] | None = None, **kwargs: Any) -> None:
        """``argv``: the command line given to ``rclpy.init`` (default ``sys.argv``), read for
        the parameters it names (unknown ones are an error); ``kwargs`` go to
        :class:`rclpy.node.Node`."""
        super().__init__(SIM_NODE, **kwargs)
        overrides = [p.name for p in kwargs.get("parameter_overrides") or ()]
        p = self._params(sys.argv if argv is None else argv, overrides)
        scenario = load_scenario(p["scenario_file"])
        self.mode = p["mode"] or scenario.sim.mode
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {', '.join(MODES)}")
        seed = None if p["seed"] < 0 else p["seed"]
        self.episode = Episode(scenario, seed, self.mode)
        self.episode.on_rejection = self.get_logger().warning
        sc = self.episode.scenario
        self.names = sc.agent_names()
        duration = p["duration_s"] if p["duration_s"] > 0 else sc.timing.duration_s
        self.total_steps = round(duration * sc.timing.control_hz)
        self.timeout_s = p["lockstep_timeout_s"] or sc.sim.lockstep_timeout_s
        self.startup_timeout_s = p["startup_timeout_s"]
        self.record_file = p["record_file"]
        self.out_dir = p["out_dir"]
        self.report = p["report"]
        self.progress_file = p["progress_file"]
        self.period_s = 1.0 / sc.timing.control_hz
        self.slowdown = _slowdown() if self.mode == "lockstep" else 1.0
        self.messages = StepMessages(self.episode, duration)
        self.lease_s = sc.sim.liveliness_lease_s
        self.bag: BagRecorder | None = None
        if p["bag_dir"]:
            self.bag = open_bag(p["bag_dir"], mode=self.mode, lease_s=self.lease_s)
        self.view = None
        if p["view_port"]:
            from cotransport_sim.view import LiveView

            self.view = LiveView(
                sc, port=p["view_port"], rate_hz=p["view_rate_hz"], duration_s=duration
            ).start()

        sq = SENSOR_PUBLISHER_QOS
        self.clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self.truth_pub = self.create_publisher(Odometry, self._ns(LOAD_ODOM_TOPIC), sq)
        self.obstacles_pub = self.create_publisher(
            MarkerArray, self._ns(OBSTACLES_TOPIC), LATCHED_QOS
        )
        self.scene_pub = self.create_publisher(MarkerArray, self._ns(SCENE_TOPIC), sq)
        self.odom_pubs = {
            a: self.create_publisher(Odometry, self._ns(odom_topic(a)), sq) for a in self.names
        }
        self.scan_pubs = {
            a: self.create_publisher(LaserScan, self._ns(scan_topic(a)), sq)
            for a in self.names
            if self.messages.has_lasers[a]
        }
        self.tf_type = tf_message_type()
        self.tf_pub = self.tf_static_pub = None
        if self.tf_type is not None:
            self.tf_pub = self.create_publisher(self.tf_type, TF_TOPIC, TF_QOS)
            self.tf_static_pub = self.create_publisher(self.tf_type, TF_STATIC_TOPIC, LATCHED_QOS)
        else:
            self.get_logger().info(
                "tf2_msgs is not installed (the pip ROS wheels have none): /tf and /tf_static "
                "are not published; a system ROS 2 Jazzy install or the Docker image has it"
            )
        self.publishers_by_topic = {
            CLOCK_TOPIC: self.clock_pub,
            LOAD_ODOM_TOPIC: self.truth_pub,
            OBSTACLES_TOPIC: self.obstacles_pub,
            SCENE_TOPIC: self.scene_pub,
            **{odom_topic(a): pub for a, pub in self.odom_pubs.items()},
            **{scan_topic(a): pub for a, pub in self.scan_pubs.items()},
        }
        self.wrench_subs = {
            a: self.create_subscription(
                WrenchStamped,
                self._ns(wrench_topic(a)),
                lambda data, a=a: self._on_wrench(a, data),
                command_qos(self.mode),
                raw=True,
            )
            for a in self.names
        }
        diagnostics_subs = [
            self.create_subscription(
                DiagnosticArray,
                self._ns(diagnostics_topic(a)),
                lambda msg, a=a: self._on_diagnostics(a, msg),
                DIAGNOSTICS_QOS,
                raw=True,
            )
            for a in self.names
        ]
        self.watch_subs = []
        if self.lease_s > 0:  # see qos.liveliness_watch_qos; main() has the executor ignore them
            self.watch_subs = [
                self.create_subscription(
                    WrenchStamped,
                    self._ns(wrench_topic(a)),
                    _ignore,
                    liveliness_watch_qos(self.lease_s),
                    raw=True,
                    event_callbacks=SubscriptionEventCallbacks(
                        liveliness=lambda event, a=a: self._on_liveliness(a, event),
                        use_default_callbacks=False,
                    ),
                )
                for a in self.names
            ]
        self._answer_subs = [*self.wrench_subs.values(), *diagnostics_subs]
        self.bus_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_BUS, BUS_QOS)
        self.bus_sub = None
        if self.bag is not None:  # the bus as every node publishes it (this one's too)
            self.bus_sub = self.create_subscription(
                DiagnosticArray, DIAGNOSTICS_BUS, self._on_bus, BUS_QOS, raw=True
            )
        self.health = SimHealth(self.episode, self.mode)
        self.inactive_steps = dict.fromkeys(self.names, 0)
        self.agent_active = dict.fromkeys(self.names, True)
        self.answered: dict[str, int] = {}
        """Each agent's newest answered sensor time (lockstep): an older one is a duplicate."""
        self._health_at = 0.0
        # a step service waits (async) for its step: in a group of its own, reentrant, so that
        # the wrenches and timers that take the step can run meanwhile
        waiting = ReentrantCallbackGroup()
        serve = {
            "pause": self._trigger(self.pause),
            "resume": self._trigger(self.resume),
            "step": self._srv_step,
            "reset": self._trigger(self.reset),
        }
        for name in TRIGGER_SERVICES:
            group = waiting if name == "step" else None
            self.create_service(Trigger, f"~/{name}", serve[name], callback_group=group)
        self.sim_control = offer_simulation_interfaces(self, waiting)
        self.steps_action = offer_simulate_steps(self, self.sim_control)
        if self.sim_control is None:
            self.get_logger().info(
                "simulation_interfaces is not installed: only the std_srvs/Trigger services "
                "(~/pause, ~/resume, ~/step, ~/reset) are offered"
            )

        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.paused = p["start_paused"]
        self.held = False
        """Held at t = 0 before step 0 is published (``start_paused``), until resumed or
        stepped."""
        self.step_budget = 0
        self.step_waiters: list[tuple[int, Future]] = []
        self.started = False
        self.finished = False
        self._saved = False
        self.exit_code = 0
        self.matched_at: float | None = None
        self.created_at = time.monotonic()
        self.t_start = 0.0
        self.t_end: float | None = None
        self.wall_origin = 0.0
        self.drain_until: float | None = None
        self._reset_wait()
        self.latest: dict[str, Wrench] = {}
        self.consecutive_missed: dict[str, int] = {}
        self._graph_checked = 0.0
        self._clock_sent_at = 0.0
        self.create_timer(WATCHDOG_S, self._watchdog, clock=self.steady)
        self._due = False
        self._due_gc = self.create_guard_condition(self._on_due)
        if self.mode == "realtime":
            self.create_timer(0.5 / sc.timing.control_hz, self._on_tick, clock=self.steady)
        self.get_logger().info(
            f"{sc.name}: {len(self.names)} agents, {self.mode}, {self.total_steps} steps; "
            "waiting for the agents"
        )

    def _params(self, argv: list[str], overrides: list[str]) -> dict[str, Any]:
        specs = {  # name: (default, description, lower bound)
            "scenario_file": ("", "The scenario YAML (the simulator knows the whole world).", None),
            "seed": (-1, "Random seed; -1 takes the scenario's.", -1),
            "duration_s": (0.0, "Simulated seconds; 0 takes the scenario's timing.duration_s.", 0),
            "mode": ("", "lockstep or realtime; empty takes the scenario's sim.mode.", None),
            "lockstep_timeout_s": (0.0, "Wait for a missing wrench; 0: sim.lockstep_timeout_s.", 0),
            "startup_timeout_s": (60.0, "Wait this long for every agent to connect (> 0).", 0),
            "start_paused": (
                False,
                "Hold at t = 0, before anything of step 0 is published, until ~/resume or "
                "~/step (attach RViz, Foxglove or a bag first).",
                None,
            ),
            "record_file": ("", "Where to pickle the RunRecord at the end; empty: nowhere.", None),
            "out_dir": ("", "Write metrics.json, trajectory.csv (and report.png) here.", None),
            "report": (True, "With out_dir: also render report.png.", None),
            "progress_file": (
                "",
                "Keep '<steps taken> <steps in the run>' in this file, rewritten about every "
                "0.25 s (the launcher's progress bar); empty: none.",
                None,
            ),
            "bag_dir": (
                "",
                "Record every topic, one message per step (diagnostics: as the agents batch "
                "them), into this new rosbag2 (MCAP) folder; empty: no bag.",
                None,
            ),
            "view_port": (0, "Serve the live Foxglove view on this localhost port; 0: off.", 0),
            "view_rate_hz": (20.0, "Live view frames per simulated second (> 0).", 0),
        }
        out = {}
        for name, (default, text, low) in specs.items():
            numeric = isinstance(default, int | float) and not isinstance(default, bool)
            desc = parameter_descriptor(
                text, integer=isinstance(default, int), low=low if numeric else None
            )
            try:
                out[name] = self.declare_parameter(name, default, desc).value
            except InvalidParameterTypeException:
                raise ConfigError(name, f"must be of type {type(default).__name__}") from None
            except InvalidParameterValueException:
                raise ConfigError(name, f"must be {range_text(low, None)}") from None
        unknown = unknown_overrides(self, argv, overrides)
        if unknown:
            raise ParameterError(unknown[0], "unknown parameter (a typo?)")
        if not out["scenario_file"]:
            raise ConfigError("scenario_file", "the simulator needs a scenario file")
        if out["startup_timeout_s"] <= 0:
            raise ConfigError("startup_timeout_s", "must be > 0")
        return out

    # -- publishing one step -------------------------------------------------------------------
    def _send_sensors(self, agent: str, sent: list[tuple[str, Any]]) -> None:
        """``agent``'s own sensor readings of this step, sent at once (the TF first, with the
        first agent's); appended to ``sent``."""
        if not sent and self.tf_pub is not None:
            self.tf_pub.publish(self.tf_type(transforms=self.messages.transforms()))
        sent += self._publish_sensors([agent])

    def _publish_step(self, sent: list[tuple[str, Any]] | None = None) -> None:
        """Step k: every agent's own sensor readings (``sent``: those already sent as each
        agent's reading was made, see :meth:`_advance`), then ground truth, markers (while
        obstacles move) and the clock, last (a realtime agent's timer fires on it); recorded
        once, in that order."""
        if sent is None:
            sent = []
            for a in self.names:
                self._send_sensors(a, sent)
        watched = self.bag is not None or self.scene_pub.get_subscription_count() > 0
        tools = self.messages.for_tools(scene=watched)
        for topic, msg in tools:
            self.publishers_by_topic[topic].publish(_payload(msg))
        self._clock_sent_at = self.sent_at = time.monotonic()
        if self.bag is not None:
            self.bag.write_tf(self.messages.transform_poses(), self.episode.t_ns)
        self._record(sent + tools, self.episode.t_ns)

    def _publish_clock(self, t_ns: int) -> None:
        self.clock_pub.publish(clock_bytes(t_ns))
        self._clock_sent_at = time.monotonic()

    def _publish_sensors(self, agents: list[str]) -> list[tuple[str, Any]]:
        """Publish ``agents``' sensors of this step (a re-send too: the caller records them or
        not); returns them as ``(topic, message)``."""
        out = []
        for a in agents:
            for topic, msg in self.messages.sensors(a):
                self.publishers_by_topic[topic].publish(msg.data)
                out.append((topic, msg))
        return out

    def _publish_obstacles(self) -> None:
        topic, msg = self.messages.obstacles()
        self.obstacles_pub.publish(msg)
        self._record([(topic, msg)], self.episode.t_ns)

    def _record(self, messages, t_ns: int) -> None:
        if self.bag is not None:
            self.bag.write_all([(self._ns(topic), msg) for topic, msg in messages], t_ns)

    def _ns(self, topic: str) -> str:
        """A contract topic as named under this node's namespace (the team's)."""
        return in_namespace(self.get_namespace(), topic)

    @property
    def steps(self) -> int:
        return len(self.episode.steps)

    @property
    def over(self) -> bool:
        """The last step is taken (draining the last diagnostics, or finished)."""
        return self.drain_until is not None or self.finished

    @property
    def running(self) -> bool:
        return self.started and not self.over

    def _may_step(self) -> bool:
        """Whether a step may be taken now: always while running unpaused; while paused, once
        per ``~/step`` request."""
        if not self.paused:
            return True
        if self.step_budget > 0:
            self.step_budget -= 1
            return True
        return False

    # -- the step loop ---------------------------------------------------------------------------
    def _reset_wait(self) -> None:
        self.pending: dict[str, Wrench] = {}
        self.resent = False
        self.sent_at = self._step_began = time.monotonic()

    def _matched(self) -> list[str]:
        """Agents not yet connected (their sensor topics unsubscribed or wrench unpublished)."""
        missing = []
        for a in self.names:
            ok = self.odom_pubs[a].get_subscription_count() > 0
            ok = ok and (a not in self.scan_pubs or self.scan_pubs[a].get_subscription_count() > 0)
            ok = ok and self.wrench_subs[a].get_publisher_count() > 0
            if not ok:
                missing.append(a)
        return missing

    def _start(self) -> None:
        self.started = True
        if self.paused and self.step_budget <= 0:
            self.held = True
            self.get_logger().info(
                f"all agents connected: holding at t = 0 until {self.get_fully_qualified_name()}"
                "/resume (or ~/step)"
            )
            return
        self.get_logger().info("all agents connected: starting")
        self._begin()

    def _release(self) -> None:
        """Leave the hold of ``start_paused``: publish step 0 (``~/resume``, ``~/step``)."""
        if self.held:
            self.held = False
            self.get_logger().info("released: starting")
            self._begin()

    def _begin(self) -> None:
        """Publish step 0 of a run (at the start and after ``~/reset``)."""
        if self.tf_static_pub is not None:
            self.tf_static_pub.publish(self.tf_type(transforms=self.messages.static_transforms()))
        if self.bag is not None:
            self.bag.write_tf(self.messages.static_transform_poses(), self.episode.t_ns, True)
        self.t_start = time.monotonic()
        self._anchor()
        if not self.episode.world.kinematic:
            self._publish_obstacles()  # moving ones are published with each step's sensors
        self._reset_wait()
        if self.total_steps <= 0:
            self._end()
            return
        self._publish_step()

    def _watchdog(self) -> None:
        now = time.monotonic()
        if self.finished:
            return
        if now - self._health_at >= HEALTH_S:
            self.publish_health()
        if self.started:
            self._keepalive(now)
        if self.drain_until is not None:
            if now > self.drain_until or self._diagnostics_complete():
                self._finish()
            return
        if not self.started:
            missing = self._matched()
            if missing:
                self.matched_at = None
                if now - self.created_at > self.startup_timeout_s:
                    self.get_logger().error(f"agents never connected: {', '.join(missing)}")
                    self.exit_code = 1
                    self.episode.abort(f"agents never connected: {', '.join(missing)}")
                    self._finish()
            elif self.matched_at is None:
                self.matched_at = now
            elif now - self.matched_at > SETTLE_S:
                self._start()
            return
        if now - self._graph_checked > GRAPH_CHECK_S:
            self._graph_checked = now
            self._write_progress()
            for a in self._answering():
                if self.wrench_subs[a].get_publisher_count() == 0:
                    self._lose(a, f"nothing publishes {self._ns(wrench_topic(a))} any more")
            if self.over:
                return
        if self.mode != "lockstep" or all(a in self.pending for a in self._answering()):
            return
        if self.paused and self.step_budget <= 0:
            self.sent_at = now  # a pause is not a missing agent: the wait starts on resume
            return
        waited = now - self.sent_at
        if waited > self.timeout_s:
            missing = [a for a in self._answering() if a not in self.pending]
            self.get_logger().warning(
                f"lockstep: no wrench for t={self.episode.t_ns * 1e-9:.3f} s from "
                f"{', '.join(missing)} within {self.timeout_s:g} s: they apply zero"
            )
            for a in missing:
                self.episode.note_missed(a)
                self.consecutive_missed[a] = self.consecutive_missed.get(a, 0) + 1
                if self.consecutive_missed[a] >= self.episode.scenario.sim.lost_after_missed_steps:
                    self._lose(a, f"no wrench for {self.consecutive_missed[a]} steps in a row")
            if not self.over:
                if self.paused:
                    self.step_budget -= 1  # this is the requested step, taken without them
                self._advance()
        elif waited > 0.5 * self.timeout_s and not self.resent:
            self.resent = True
            self._publish_sensors([a for a in self.names if a not in self.pending])

    def _on_wrench(self, agent: str, data: bytes) -> None:
        """A command from ``/<agent>/wrench`` (from whichever publisher), taken serialized and
        read without a message object (:mod:`~cotransport_msgs_py.step_cdr`): one that is not
        a WrenchStamped, or is stamped with no step's time, is refused and counted; a
        non-finite one, or one beyond the agent's bound, answers its step with zero
        (``Episode.screen``)."""
        ep = self.episode
        if agent in ep.lost:
            return  # a lost agent stays lost (zero) for the rest of the run
        try:
            fields = read_wrench_stamped(data)
        except ValueError as e:
            ep.note_rejected(agent, str(e), "malformed", "a geometry_msgs/WrenchStamped (XCDR1)")
            return
        if fields.frame_id != LOAD_ALIGNED_FRAME:
            ep.note_rejected(
                agent,
                f"frame_id {fields.frame_id!r}",
                "frame",
                f"{LOAD_ALIGNED_FRAME!r} (world axes, torque about the load's centre of mass)",
            )
            return
        w = fields.wrench()
        msg = Serialized(WRENCH_STAMPED, data)
        period = ep.world.control_period_ns
        if w.stamp_ns < 0 or w.stamp_ns % period or w.stamp_ns > ep.t_ns:
            ep.note_rejected(
                agent, f"stamped {w.stamp_ns * 1e-9:.9g} s", "stamp", self._expected_stamp()
            )
            return
        w = ep.screen(agent, w)
        if self.mode == "realtime":
            self.latest[agent] = w
            self._record([(wrench_topic(agent), msg)], w.stamp_ns)
            return
        if not self.running or agent in self.pending:
            return  # a second answer to this step
        if w.stamp_ns != ep.t_ns:
            if w.stamp_ns > self.answered.get(agent, -1) and self.running:
                # an earlier step's time it had not answered: its step was taken without it
                ep.note_rejected(
                    agent, f"stamped {w.stamp_ns * 1e-9:.9g} s", "stale", self._expected_stamp()
                )
            return  # else a late duplicate of an earlier step's answer (a re-send's)
        self.pending[agent] = w
        self.answered[agent] = w.stamp_ns
        self.consecutive_missed[agent] = 0
        self._record([(wrench_topic(agent), msg)], w.stamp_ns)
        self._advance_if_answered()

    def _expected_stamp(self) -> str:
        t = self.episode.t_ns * 1e-9
        if self.mode == "lockstep":
            return f"the sensor time of the step it answers, now {t:.9g} s"
        return f"the sensor time of a step at or before {t:.9g} s (a multiple of the period)"

    def _on_liveliness(self, agent: str, event: Any) -> None:
        """The liveliness watch on ``agent``'s wrench: a publisher with a lease went silent
        (killed, stopped, crashed) and none is left alive: lost, at once (not after DDS drops
        its participant, 20 s)."""
        if event.not_alive_count_change > 0 and event.alive_count == 0 and self.started:
            self._lose(
                agent,
                f"its wrench publisher's liveliness lapsed (lease {self.lease_s:g} s): its "
                "process is gone or stopped",
            )

    def _on_bus(self, data: bytes) -> None:
        """A ``/diagnostics`` message (an agent's summary, this node's own statuses): recorded."""
        self._record([(DIAGNOSTICS_BUS, Serialized(_DIAGNOSTIC_ARRAY, data))], self.episode.t_ns)

    def publish_health(self) -> None:
        """This node's statuses on ``/diagnostics`` (:mod:`cotransport_sim.health`)."""
        if not self.started:
            state = "waiting"
        else:
            state = self.control_state()
        statuses = self.health.statuses(
            time.monotonic(), state, self.inactive_steps, self.agent_active
        )
        self.bus_pub.publish(statuses_msg(self.episode.t_ns, statuses))
        self._health_at = time.monotonic()

    def lazily_taken(self) -> list[Subscription]:
        """What :func:`main` has its executor take lazily (``LeanExecutor.take_lazily``): in
        lockstep the agents' wrenches and diagnostics (see :meth:`wake_on`) and, recording,
        the ``/diagnostics`` bus; in realtime nothing."""
        if self.mode != "lockstep":
            return []
        return [*self._answer_subs, *([self.bus_sub] if self.bus_sub is not None else [])]

    def wake_on(self) -> list[Subscription]:
        """Of :meth:`lazily_taken`, what may end the next wait. While a step waits for its
        answers, only the wrench of the agent expected last, the last in team order (the order
        in which the sensors went out) of those that have not answered: the other answers are
        taken when it wakes the simulator (or a timer does: the watchdog's, every 20 ms), one
        wake-up per step instead of one per agent. At any other time (start-up, a pause, the
        drain of the diagnostics) all of them."""
        if self.mode != "lockstep":
            return []
        if self.running and not self.paused:
            for a in reversed(self._answering()):
                if a not in self.pending:
                    return [self.wrench_subs[a]]
        return list(self._answer_subs)

    def _answering(self) -> list[str]:
        """The agents the run still waits for (not lost)."""
        return [a for a in self.names if a not in self.episode.lost]

    def _lose(self, agent: str, reason: str) -> None:
        """Declare ``agent`` lost (``Episode.note_lost``): it applies zero from now on; with
        ``sim.on_agent_lost: abort`` the run ends (exit code 1)."""
        if agent in self.episode.lost:
            return
        self.episode.note_lost(agent, reason)
        policy = self.episode.scenario.sim.on_agent_lost
        self.get_logger().error(
            f"agent {agent} lost at t={self.episode.t_ns * 1e-9:.3f} s: {reason}; "
            + ("aborting the run" if policy == "abort" else "going on with its wrench at zero")
        )
        self.latest.pop(agent, None)
        self.publish_health()  # at once: tools see it within the liveliness lease
        if policy == "abort":
            self.exit_code = 1
            self._end()
        else:
            self._advance_if_answered()

    def _advance_if_answered(self) -> None:
        """Lockstep: step once every agent has answered (and stepping is allowed)."""
        answered = all(a in self.pending for a in self._answering())
        if self.mode == "lockstep" and self.running and answered and self._may_step():
            self._advance()

    def _on_tick(self) -> None:
        """Realtime: a step is due when the wall clock has passed the next step's time; a run
        that falls more than :data:`MAX_LAG_S` behind is re-anchored (reported), not rushed.

        The step itself runs from a guard condition: the executor serves timers before the
        subscriptions of the same wake-up, so stepping here would miss wrenches that have
        already arrived."""
        if not self.running:
            return
        if self.paused:
            if self._may_step():
                self._due_gc.trigger()
            self._anchor()
            return
        # step k -> k+1 covers [t_k, t_k+1]: it is taken when the wall clock reaches t_k+1,
        # which leaves the agents one control period to answer step k's sensors
        lag = time.monotonic() - self.wall_origin - self.episode.t_ns * 1e-9 - self.period_s
        if lag < 0.0 or self._due:
            return
        if lag > MAX_LAG_S:
            self.get_logger().warning(
                f"realtime: {lag:.3f} s behind the wall clock; continuing from now",
                throttle_duration_sec=5.0,
            )
            self._anchor()
        self._due = True
        self._due_gc.trigger()

    def _on_due(self) -> None:
        self._due = False
        if self.running:
            self._advance()

    def _slow_down(self) -> None:
        """:data:`SLOWDOWN_VAR`'s wait before a step: F - 1 times what the step took so far.
        The /clock keepalive goes on meanwhile (the wait blocks this node's executor, and a
        step that waited seconds for a stopped agent would otherwise fall silent for twice
        that, which the other agents take for a dead simulator)."""
        end = time.monotonic() + (self.slowdown - 1.0) * max(
            0.0, time.monotonic() - self._step_began
        )
        while (left := end - time.monotonic()) > 0.0:
            time.sleep(min(left, CLOCK_KEEPALIVE_S / 2))
            self._keepalive(time.monotonic())

    def _keepalive(self, now: float) -> None:
        """/clock again at the same time ("still here") when nothing was sent on it for
        :data:`CLOCK_KEEPALIVE_S`: a simulator waiting on a step is not a dead one."""
        if now - self._clock_sent_at > CLOCK_KEEPALIVE_S:
            self._publish_clock(self.episode.t_ns)

    def _anchor(self) -> None:
        """Realtime: the wall-clock time that corresponds to simulation time 0."""
        self.wall_origin = time.monotonic() - self.episode.t_ns * 1e-9

    def _advance(self) -> None:
        """Take the step, sending each agent's sensors of the next as soon as its reading is
        made (its agent starts on them while the simulator makes the rest and records the
        step), unless this step ends the run."""
        ep = self.episode
        if self.slowdown > 1.0:  # tests only (SLOWDOWN_VAR): as if this machine were slower
            self._slow_down()
        held = self.pending if self.mode == "lockstep" else self.latest
        last = self.steps + 1 >= self.total_steps
        sent: list[tuple[str, Any]] = []

        def send(agent: str, _reading: Any) -> None:
            if not (last or ep.done):
                self._send_sensors(agent, sent)

        self._reset_wait()
        ep.step({a: held[a] for a in self.names if a in held}, on_reading=send)
        if self.view is not None:
            self.view.publish(ep)
        if ep.done or self.steps >= self.total_steps:
            self._end()
            return
        self._publish_step(sent)
        if self.step_waiters:
            self._answer_steps()

    def _end(self) -> None:
        """The last step is taken: publish its time and truth, then collect the last
        diagnostics (the drain) before saving."""
        ep = self.episode
        self.pending = {}
        self.t_end = time.monotonic()
        last = [self.messages.truth(), self.messages.clock()]
        self.truth_pub.publish(_payload(last[0][1]))
        self._publish_clock(ep.t_ns)
        if self.bag is not None:
            self.bag.write_tf(self.messages.transform_poses(), ep.t_ns)
        self._record(last, ep.t_ns)
        self.drain_until = self.t_end + (DRAIN_S if self.mode == "lockstep" else REALTIME_DRAIN_S)
        self._answer_steps()
        self._answer_steps("the run ended")

    # -- diagnostics ---------------------------------------------------------------------------
    def _on_diagnostics(self, topic_agent: str, data: bytes) -> None:
        """One message of ``topic_agent``'s per-step diagnostics (one or several steps), taken
        serialized and read without building message objects (:mod:`~cotransport_msgs_py.
        diagnostics_cdr`): filed by step, recorded once, at its newest step's time."""
        try:
            steps = steps_from_cdr(data)
        except ValueError:
            return
        if any(agent != topic_agent for agent, _, _ in steps):
            return
        for agent, stamp, diag in steps:
            if stamp <= self.episode.t_ns:  # later: from a run before a reset
                self.episode.note_diagnostics(agent, stamp, diag)
                inactive = diag.get("status") == INACTIVE
                self.inactive_steps[agent] += inactive
                self.agent_active[agent] = not inactive
        self._record(
            [(diagnostics_topic(topic_agent), Serialized(DIAGNOSTICS_TYPE, data))], steps[-1][1]
        )

    def _diagnostics_complete(self) -> bool:
        ep = self.episode
        answering = set(self._answering())
        return all(answering <= ep.diagnostics.get(s.stamp_ns, {}).keys() for s in ep.steps)

    # -- services --------------------------------------------------------------------------------
    # the operations behind the Trigger services and simulation_interfaces (sim_control.py)
    def control_state(self) -> str:
        """``playing``, ``paused``, or ``stopped`` (not started yet, or the run is over)."""
        if not self.started or self.over:
            return "stopped"
        return "paused" if self.paused else "playing"

    def pause(self) -> tuple[bool, str]:
        self.paused = True
        return True, f"paused at t={self.episode.t_ns * 1e-9:.3f} s"

    def resume(self) -> tuple[bool, str]:
        if self.over:
            return False, "the run is over"
        self.paused = False
        self.sent_at = self._step_began = time.monotonic()
        self._anchor()
        self.step_budget = 0
        self._release()
        self._advance_if_answered()
        return True, f"resumed at t={self.episode.t_ns * 1e-9:.3f} s"

    def request_steps(self, count: int) -> tuple[bool, str, Future | None]:
        """Take on ``count`` control steps while paused: ``(True, "", future)``, the future's
        result ``(ok, message)`` once they are taken (the world is at the new time and its
        sensors are out) or when the run ends or is reset first; ``(False, why, None)`` if
        they cannot be taken."""
        if self.over:
            return False, "the run is over", None
        if not self.paused:
            return False, "not paused: pause first", None
        taken = Future()
        self.step_waiters.append((self.steps + self.step_budget + count, taken))
        self.step_budget += count
        self.sent_at = self._step_began = time.monotonic()
        self._release()
        self._advance_if_answered()
        return True, "", taken

    def cancel_steps(self, taken: Future) -> None:
        """Give up the steps of a :meth:`request_steps` not taken yet (a cancelled
        ``SimulateSteps`` goal); its future says how far it got."""
        for i, (target, fut) in enumerate(self.step_waiters):
            if fut is taken and not fut.done():
                left = max(0, min(self.step_budget, target - self.steps))
                self.step_budget -= left
                self.step_waiters = [
                    (t - left if j > i else t, f) for j, (t, f) in enumerate(self.step_waiters)
                ]
                del self.step_waiters[i]
                t = f"t={self.episode.t_ns * 1e-9:.3f} s"
                fut.set_result((False, f"canceled at {t} with {left} steps not taken"))
                return

    async def step(self, count: int = 1) -> tuple[bool, str]:
        """``count`` control steps while paused; answers once they are taken (the world is at
        the new time and its sensors are out), or when the run ends or is reset first."""
        ok, message, taken = self.request_steps(count)
        if taken is None:
            return ok, message
        return await taken

    def reset(self) -> tuple[bool, str]:
        if self.over:
            return False, "the run is over"
        self.episode.reset()
        self.latest = {}
        self.answered = {}
        self.inactive_steps = dict.fromkeys(self.names, 0)
        self.step_budget = 0
        self._answer_steps("reset")
        if self.started and not self.held:
            self._begin()
        return True, "reset to t=0"

    def quit(self) -> tuple[bool, str]:
        """End the run now (saved, as with Ctrl-C): the node exits."""
        if not self.finished:
            self.episode.abort("quit by request")
            self._finish()
        return True, "quitting"

    def _answer_steps(self, reason: str = "") -> None:
        """Answer the step requests whose steps are taken; with ``reason`` (run over, reset),
        every one still waiting, as failed."""
        t = f"t={self.episode.t_ns * 1e-9:.3f} s"
        keep = []
        for target, fut in self.step_waiters:
            if fut.done():
                continue
            if reason:
                fut.set_result((False, f"{reason} at {t} before the step was taken"))
            elif self.steps >= target:
                fut.set_result((True, f"stepped to {t}"))
            else:
                keep.append((target, fut))
        self.step_waiters = keep

    def _trigger(self, operation):
        """A ``std_srvs/Trigger`` service callback around an operation."""

        def serve(req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
            res.success, res.message = operation()
            return res

        return serve

    async def _srv_step(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        res.success, res.message = await self.step(1)
        return res

    # -- the end -------------------------------------------------------------------------------
    def record(self) -> RunRecord:
        end = self.t_end if self.t_end is not None else time.monotonic()
        wall = end - self.t_start if self.started else 0.0
        return self.episode.record(wall)

    def _write_progress(self) -> None:
        if not self.progress_file:
            return
        path = Path(self.progress_file)
        tmp = path.with_name(path.name + ".tmp")
        with contextlib.suppress(OSError):  # progress is for the eye: never fail over it
            tmp.write_text(f"{self.steps} {self.total_steps}\n")
            tmp.replace(path)

    def _finish(self) -> None:
        self._write_progress()
        self.publish_health()
        self.finished = True
        self._answer_steps("the run ended")
        self.save()

    def save(self) -> None:
        """Write the record (and outputs, if asked) once."""
        if self._saved:
            return
        if self.bag is not None:
            self.bag.close()
        if self.view is not None:
            self.view.close()
        rec = self.record()
        if self.record_file:
            path = Path(self.record_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            with tmp.open("wb") as fh:
                pickle.dump(rec, fh, protocol=pickle.HIGHEST_PROTOCOL)
            tmp.replace(path)
        if self.out_dir:
            write_outputs(rec, Path(self.out_dir), report=self.report)
        self._saved = True
        self.get_logger().info(
            f"{rec.status}: {len(rec.t)} steps, {rec.t[-1] if rec.t else 0.0:.2f} s simulated"
        )


def main(argv: list[str] | None = None) -> int:
    """Entry point: 0 for a finished or stopped run, 1 when the agents never connected, 2 for a
    bad configuration. SIGINT/SIGTERM end the run as ``aborted`` and save it."""
    args = sys.argv if argv is None else argv
    if print_help_if_asked(args, "cotransport-sim", __doc__):
        return 0
    stop = StopSignals().install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = SimNode(argv=args)
    except ParameterError as e:
        print(f"parameter error: {e}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = LeanExecutor(node)  # rclpy's costs 4x the CPU per message (lean.py)
    for sub in node.lazily_taken():  # lockstep: one wake-up per step, the last wrench's
        executor.take_lazily(sub)
    for sub in node.watch_subs:  # for their liveliness events only
        executor.ignore(sub)
    freeze_start_up()
    try:
        while not node.finished and not stop.requested:
            executor.spin_once(timeout_sec=0.1, wake_on=node.wake_on())
        if not node.finished:
            if node.drain_until is None:
                node.episode.abort("interrupted")
            node.save()
    except Exception as e:  # a bug: keep what was recorded, then fail loudly
        node.episode.abort(f"simulator error: {type(e).__name__}: {e}")
        node.save()
        raise
    finally:
        if node.steps_action is not None:
            node.steps_action.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return node.exit_code


if __name__ == "__main__":
    exit_now(main())  # no interpreter teardown: nothing of DDS left to hang in (stop.py)
