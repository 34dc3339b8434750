"""ROS 2 node of one agent (leader or follower): its own sensors in, its own wrench out.

    python -m cotransport_agent.node --ros-args -r __ns:=/follower_1 --params-file follower_1.yaml

The node lives in the namespace ``/<agent>`` and that namespace is the agent's name. It declares
its configuration as typed, read-only parameters (:mod:`cotransport_agent.params`: role, own
attachment points and lasers, the load model, team size, its own role's gains and, for a leader,
the trajectory), subscribes only to ``odom`` and ``scan`` in its namespace (and ``/clock``
through ``use_sim_time``) and publishes ``wrench`` and, for tools, ``diagnostics``. It runs the
same :class:`~cotransport_agent.controller.Controller` as the in-process runner. It reads its
sensors and writes its wrench as CDR bytes (:mod:`cotransport_msgs_py.step_cdr`: the same
messages on the wire, without building message objects).

A leader with ``leader.input: cmd_vel`` (and only such a leader) also subscribes to ``cmd_vel``
in its namespace (``geometry_msgs/Twist``, reliable keep-last 10 as teleop_twist_keyboard
publishes): its operator's input device. The newest command, stamped with the ROS time
(simulation time) at which it arrived, goes into each :class:`Observation`; the controller
treats one older than ``cmd_vel_timeout_s`` as stop. In lockstep the leader uses whatever
command it has when the step's sensors are complete, so a run driven by a live operator is not
reproducible bit for bit (wall-clock arrival against simulation time).

Timing (parameter ``mode``): ``lockstep`` steps the controller as soon as the odometry and every
laser's scan of one sensor time have arrived and answers with a wrench stamped with that time (a
repeated sensor time, when the simulator re-sends a step, gets the same answer again);
``realtime`` steps once per period of a timer at ``control_hz`` of the ROS clock (simulation
time), on the newest complete sensor set that it has not used yet (or, if there is none at the
tick, on the next one to complete). A sensor time that goes
backwards (the simulator was reset) resets the controller.

A drop-in controller: parameter ``controller_factory`` = ``package.module:function``, a callable
taking the :class:`~cotransport_agent.config.AgentConfig` and returning a Controller.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger

from cotransport_agent.cli import print_help_if_asked
from cotransport_agent.config import AgentConfig
from cotransport_agent.controller import Controller, make_controller, warm_up
from cotransport_agent.heap import freeze_start_up
from cotransport_agent.observation import Observation, Twist2D
from cotransport_agent.params import (
    BOOL,
    DOUBLE,
    DOUBLE_ARRAY,
    INTEGER,
    RUNTIME_NOTE,
    STRING,
    ParameterError,
    ParamSpec,
    fixed_reason,
    from_parameters,
    interface_parameters,
    node_interface,
    parameter_specs,
    unknown_overrides,
)
from cotransport_agent.stop import StopSignals, exit_now
from cotransport_msgs_py.convert import parameter_descriptor, range_text, safety_summary_msg
from cotransport_msgs_py.diagnostics_cdr import BatchWriter
from cotransport_msgs_py.diagnostics_wire import INACTIVE, WARN, level_of, status_fields
from cotransport_msgs_py.lean import LeanExecutor, LeanNode
from cotransport_msgs_py.qos import (
    BUS_QOS,
    CLOCK_QOS,
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    LIVELINESS_LEASE_S,
    MODES,
    sensor_qos,
    wrench_publisher_qos,
)
from cotransport_msgs_py.step_cdr import (
    read_clock,
    read_laser_scan,
    read_odometry,
    stamp_of,
    wrench_bytes,
)
from cotransport_msgs_py.topics import (
    AGENT_NODE,
    CLOCK_TOPIC,
    DIAGNOSTICS_BUS,
    LOAD_FRAME,
    WORLD_FRAME,
    agent_load_frame,
    agent_odom_frame,
    check_agent_name,
    check_namespace,
    cmd_vel_topic,
    diagnostics_topic,
    in_namespace,
    laser_frame,
    odom_topic,
    scan_topic,
    wrench_topic,
)
from cotransport_msgs_py.types import LoadState, Scan, Wrench
from cotransport_msgs_py.wire import NS_PER_S, period_ns

_TYPES = {
    BOOL: Parameter.Type.BOOL,
    INTEGER: Parameter.Type.INTEGER,
    DOUBLE: Parameter.Type.DOUBLE,
    STRING: Parameter.Type.STRING,
    DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
}
_KEEP_STAMPS = 8
ORPHAN_S = 3.0
"""An agent that has heard nothing from the simulator (no /clock, no odometry) this long, after
it first did, exits."""
HOUSEKEEPING_S = 0.05
"""Period (wall clock) of the orphan check and of sending a partial diagnostics batch (one
``HOUSEKEEPING_S`` old: so each step's diagnostics leave within 0.1 s)."""
STALL_S = 1.0
"""A gap this long between two orphan checks (every :data:`HOUSEKEEPING_S`) means that this
process was busy itself, not that the simulator fell silent."""
BUS_PERIOD_S = 1.0
"""Period (wall clock) of the summary on ``/diagnostics``."""


def load_factory(spec: str) -> Callable[[AgentConfig], Controller]:
    """``package.module:function`` -> the function; empty -> the built-in controllers."""
    if not spec:
        return make_controller
    module, sep, attr = spec.partition(":")
    if not sep or not module or not attr:
        raise ParameterError("controller_factory", "write it as package.module:function")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ParameterError("controller_factory", f"cannot load {spec!r} ({e})") from None


def _plain_value(param: Parameter, kind: str) -> Any:
    """A parameter's value as the configuration takes it (``None``: declared without one)."""
    try:
        value = param.value
    except ParameterUninitializedException:
        return None
    if value is None:
        return None
    return list(value) if kind == DOUBLE_ARRAY else value


class AgentNode(LeanNode):
    """One agent. Raises :class:`ParameterError` for a bad parameter or namespace."""

    def __init__(self, argv: list[str] | None = None, **kwargs: Any) -> None:
        """``argv``: the command line given to ``rclpy.init`` (default ``sys.argv``), read
        for the parameters it names (unknown ones are an error); ``kwargs`` go to
        :class:`rclpy.node.Node`."""
        super().__init__(AGENT_NODE, **kwargs)
        team_ns, _, name = self.get_namespace().rpartition("/")
        try:
            self.agent = check_agent_name(name)
            self.team_namespace = check_namespace(team_ns)
        except ValueError:
            raise ParameterError(
                "namespace",
                "run the node in the namespace [/<team>]/<agent name>, "
                f"not {self.get_namespace()!r}",
            ) from None
        fixed = "it is fixed once the node runs (restart it)"
        self.mode = self._declare(
            ParamSpec("mode", STRING, "lockstep", "Timing: " + " or ".join(MODES) + "."), fixed
        )
        if self.mode not in MODES:
            raise ParameterError("mode", f"must be one of {', '.join(MODES)}")
        self.factory = load_factory(
            self._declare(
                ParamSpec(
                    "controller_factory",
                    STRING,
                    "",
                    "package.module:function building a Controller from the AgentConfig; "
                    "empty for the built-in leader/follower.",
                ),
                fixed,
            )
        )
        self.diagnostics_barriers = self._declare(
            ParamSpec(
                "diagnostics_barriers",
                BOOL,
                False,
                "Also publish every active barrier (key, kind, h, trust) in each step's "
                "diagnostics; off, a step's diagnostics carry the summary only.",
            )
        )
        self.diagnostics_batch = self._declare(
            ParamSpec(
                "diagnostics_batch",
                INTEGER,
                10,
                "Steps per message on ~/diagnostics (oldest first, each status with its "
                "stamp_ns); a partial batch goes out within 0.1 s (wall clock). "
                "1: a message per step.",
                low=1,
            )
        )
        self.cmd_vel_stamped = self._declare(
            ParamSpec(
                "cmd_vel_stamped",
                BOOL,
                True,
                "A cmd_vel leader takes geometry_msgs/TwistStamped (Nav2's default in Jazzy; "
                "header.frame_id empty or the cmd_vel_frame's); false: geometry_msgs/Twist "
                "(teleop_twist_keyboard without its stamped parameter).",
            ),
            "it decides the cmd_vel subscription's type, fixed once the node runs (restart it)",
        )
        self.liveliness_lease_s = self._declare(
            ParamSpec(
                "liveliness_lease_s",
                DOUBLE,
                LIVELINESS_LEASE_S,
                "QoS liveliness lease of the wrench publisher (AUTOMATIC) [s]: a simulator "
                "that watches it (sim.liveliness_lease_s at least this) notices a killed "
                "agent within it; 0: none (DDS's infinite).",
                low=0,
            ),
            "it is the wrench publisher's QoS, fixed once the node runs (restart it)",
        )
        self.active = self._declare(
            ParamSpec(
                "start_active",
                BOOL,
                True,
                "Start active; false: answer every step with a zero wrench until ~/activate.",
            ),
            "it holds at start-up only; use ~/activate and ~/deactivate",
        )
        values: dict[str, Any] = {}
        self._config_specs: dict[str, ParamSpec] = {}
        for spec in parameter_specs(values.get):
            values[spec.name] = self._declare(spec, fixed_reason(spec) or None)
            self._config_specs[spec.name] = spec
        self.config = from_parameters(self.agent, values)
        for pname, reason in interface_parameters(self.agent, values).items():
            self._make_read_only(self._config_specs[pname], reason)
        self._make_read_only(
            ParamSpec(
                "use_sim_time",
                BOOL,
                None,
                "Run on the simulator's /clock (ROS time). Its one /clock subscription also "
                "tells the agent that the simulator lives.",
            ),
            "the node's clock subscription belongs to the time source it started with",
        )
        unknown = unknown_overrides(
            self,
            sys.argv if argv is None else argv,
            [p.name for p in kwargs.get("parameter_overrides") or ()],
        )
        if unknown:
            raise ParameterError(unknown[0], "unknown parameter (a typo?)")
        self.controller = self.factory(self.config)
        if self.factory is make_controller:  # a drop-in controller is stepped on real data only
            warm_up(self.controller, self.config)
        self._pending: AgentConfig | None = None
        self.reconfigured = 0
        """Configurations applied since start-up (:meth:`_apply_pending`)."""
        self.frames = [laser_frame(self.agent, k) for k in range(len(self.config.lasers))]
        self.mounts = {
            f: tuple(las.mount) for f, las in zip(self.frames, self.config.lasers, strict=True)
        }
        self.beams = {f: las.beams for f, las in zip(self.frames, self.config.lasers, strict=True)}
        self.rejected_inputs = 0
        self._rejected_causes: set[str] = set()
        self.inactive_steps = 0
        self._diagnostics = BatchWriter()
        self._diagnostics_stamp = 0
        self._diagnostics_since = 0.0

        self._odom: dict[int, LoadState] = {}
        self._scans: dict[int, dict[str, Scan]] = {}
        self._last_stamp: int | None = None
        self._last_msg: bytes | None = None
        self._due = False
        self.previous: Wrench | None = None
        self.period_ns = period_ns(self.config.control_hz)

        qos = sensor_qos(self.mode)
        self.odom_sub = self.create_subscription(Odometry, "odom", self._on_odom, qos, raw=True)
        self.scan_sub = None
        if self.frames:
            self.scan_sub = self.create_subscription(
                LaserScan, "scan", self._on_scan, qos, raw=True
            )
        self.cmd_vel: Twist2D | None = None
        if self.config.takes_cmd_vel:  # the leader's own input device; no follower has one
            kind = TwistStamped if self.cmd_vel_stamped else Twist
            self.create_subscription(kind, "cmd_vel", self._on_cmd_vel, COMMAND_QOS)
        self.wrench_pub = self.create_publisher(
            WrenchStamped, "wrench", wrench_publisher_qos(self.mode, self.liveliness_lease_s)
        )
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", DIAGNOSTICS_QOS)
        self.bus_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_BUS, BUS_QOS)
        self.create_service(Trigger, "~/activate", self._srv_activate)
        self.create_service(Trigger, "~/deactivate", self._srv_deactivate)
        self._new_window()
        self.create_timer(
            BUS_PERIOD_S, self._publish_summary, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self._check_names()
        if self.mode == "realtime":
            self.create_timer(1.0 / self.config.control_hz, self._on_timer)
        self.orphaned = False
        self._heard_at: float | None = None
        self._checked_at: float | None = None
        if not self.get_clock().ros_time_is_active:  # else rclpy's time source notes /clock
            self.create_subscription(ClockMsg, CLOCK_TOPIC, self._on_clock, CLOCK_QOS, raw=True)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)
        self.create_timer(
            HOUSEKEEPING_S, self._housekeeping, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.get_logger().info(
            f"{self.config.role} {self.agent}: {len(self.frames)} laser(s), mode {self.mode}"
            + ("" if self.active else ", inactive until ~/activate")
        )

    def create_subscription(
        self, msg_type: Any, topic: str, callback: Callable[[Any], None], *args: Any, **kwargs: Any
    ) -> Any:
        """Every subscription, and one thing more for rclpy's time source (``use_sim_time``):
        its ``/clock`` is taken as bytes (read by :func:`~cotransport_msgs_py.step_cdr.
        read_clock`: no message object built and converted per step) and also notes the
        arrival for :meth:`_check_simulator`, so that an agent takes each clock
        message once (a second subscription cost a wake-up per step)."""
        is_clock = msg_type is ClockMsg and topic == CLOCK_TOPIC
        if is_clock and callback != self._on_clock:
            set_time, msg = callback, ClockMsg()

            def callback(data: bytes) -> None:
                try:
                    t_ns = read_clock(data)
                except ValueError:
                    return
                self._on_clock(data)
                msg.clock.sec, msg.clock.nanosec = divmod(t_ns, NS_PER_S)
                set_time(msg)

            kwargs["raw"] = True
        sub = super().create_subscription(msg_type, topic, callback, *args, **kwargs)
        if is_clock:
            self.clock_sub = sub
        return sub

    # -- parameters ----------------------------------------------------------------------------
    def _descriptor(self, spec: ParamSpec, read_only: str | None) -> Any:
        note = f"Read-only: {read_only}." if read_only else RUNTIME_NOTE
        text = f"{spec.description} {note}".strip()
        return parameter_descriptor(
            text,
            integer=spec.kind == INTEGER,
            low=spec.low,
            high=spec.high,
            read_only=bool(read_only),
        )

    def _declare(self, spec: ParamSpec, read_only: str | None = None) -> Any:
        """Declare ``spec``; ``read_only``: why it cannot be set while the node runs (in its
        descriptor's description; ``None``: it can, applied at the next control step)."""
        desc = self._descriptor(spec, read_only)
        default = _TYPES[spec.kind] if spec.default is None else spec.default
        try:
            param = self.declare_parameter(spec.name, default, desc)
        except InvalidParameterTypeException:
            raise ParameterError(spec.name, f"must be of type {spec.kind}") from None
        except InvalidParameterValueException:
            raise ParameterError(spec.name, f"must be {range_text(spec.low, spec.high)}") from None
        return _plain_value(param, spec.kind)

    def _make_read_only(self, spec: ParamSpec, reason: str) -> None:
        """Give a declared parameter (with a value) a read-only descriptor saying why."""
        desc = self._descriptor(spec, reason)
        desc.type = self.get_parameter(spec.name).type_.value
        self.set_descriptor(spec.name, desc)

    def _value(self, name: str, kind: str) -> Any:
        try:
            return _plain_value(self.get_parameter(name), kind)
        except ParameterUninitializedException:
            return None

    def _config_values(self, changes: list[Parameter] = ()) -> dict[str, Any]:
        """The configuration's parameter values now, with ``changes`` on top."""
        values = {name: self._value(name, spec.kind) for name, spec in self._config_specs.items()}
        for p in changes:
            if p.name in self._config_specs:
                values[p.name] = _plain_value(p, self._config_specs[p.name].kind)
        return values

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """A set (``ros2 param set``, rqt_reconfigure, ``set_parameters[_atomically]``) that
        got past the descriptors (read-only, type, range): the whole configuration it makes is
        validated as at start-up, so a value that breaks a strict bound (``c1 > 0``) or a rule
        spanning several parameters is refused, naming the parameter and the rule. Several
        parameters that must change together go in one ``set_parameters_atomically``."""
        if any(p.name == "use_sim_time" for p in params):  # read-only too: kept for clarity
            return SetParametersResult(
                successful=False, reason="use_sim_time is fixed at start-up (read-only)"
            )
        if not any(p.name in self._config_specs for p in params):
            return SetParametersResult(successful=True)
        try:
            config = from_parameters(self.agent, self._config_values(params))
        except ParameterError as e:
            return SetParametersResult(successful=False, reason=str(e))
        if node_interface(config) != node_interface(self.config):
            return SetParametersResult(
                successful=False,
                reason="the change would alter the node's subscriptions: restart the agent",
            )
        return SetParametersResult(successful=True)

    def _parameters_set(self, params: list[Parameter]) -> None:
        """After a successful set: the node's own settings take effect now; a new
        configuration at the agent's next control step (:meth:`_apply_pending`)."""
        names = {p.name for p in params}
        if "diagnostics_barriers" in names:
            self.diagnostics_barriers = self.get_parameter("diagnostics_barriers").value
        if "diagnostics_batch" in names:
            self.diagnostics_batch = self.get_parameter("diagnostics_batch").value
        if names & self._config_specs.keys():
            self._pending = from_parameters(self.agent, self._config_values())
            text = ", ".join(f"{p.name} = {p.value}" for p in params)
            self.get_logger().info(f"parameters set: {text}; applied at the next control step")

    def _apply_pending(self) -> None:
        """Hand a newly set configuration to the controller: ``controller.reconfigure(config)``
        where the controller has such a method (it keeps its state as it sees fit), else a new
        controller from the node's factory, whose state (estimator, trust, filters) starts
        afresh, as after a reset."""
        config, self._pending = self._pending, None
        reconfigure = getattr(self.controller, "reconfigure", None)
        if callable(reconfigure):
            reconfigure(config)
        else:
            self.controller = self.factory(config)
        self.config = config
        self.reconfigured += 1

    # -- activation ----------------------------------------------------------------------------
    def _srv_activate(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        res.success, res.message = True, self.set_active(True)
        return res

    def _srv_deactivate(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        res.success, res.message = True, self.set_active(False)
        return res

    def set_active(self, active: bool) -> str:
        """``~/activate`` and ``~/deactivate``: an inactive agent answers every step with a
        zero wrench (its per-step diagnostics say ``inactive``, which the simulator counts);
        its controller still steps on its sensors, told that it applied zero, so that its
        estimates stay true to what the load feels, and an activated agent takes up from
        them."""
        t = f"t={(self._last_stamp or 0) * 1e-9:.3f} s"
        if active == self.active:
            return f"already {'active' if active else 'inactive'} ({t})"
        self.active = active
        what = "active" if active else "inactive: answering every step with a zero wrench"
        self.get_logger().info(f"{what} from the step after {t}")
        return f"{'active' if active else 'inactive'} from the step after {t}"

    def _check_names(self) -> None:
        """Warn when a remap moves a topic off the contract (``[/<team>]/<agent>/odom`` ...):
        the simulator will not see it. The no-communication rule is the ROS graph's, and the
        tests check it there."""
        expected = {
            "odom": odom_topic(self.agent),
            "scan": scan_topic(self.agent),
            "wrench": wrench_topic(self.agent),
            "diagnostics": diagnostics_topic(self.agent),
        }
        if self.config.takes_cmd_vel:
            expected["cmd_vel"] = cmd_vel_topic(self.agent)
        for rel, topic in expected.items():
            want = in_namespace(self.team_namespace, topic)
            got = self.resolve_topic_name(rel)
            if got != want:
                self.get_logger().warning(f"{rel} is remapped to {got}; the simulator uses {want}")

    # -- sensors -------------------------------------------------------------------------------
    # taken serialized and read without message objects (cotransport_msgs_py.step_cdr)
    def _on_odom(self, data: bytes) -> None:
        try:
            fields = read_odometry(data)
        except ValueError as e:
            self._reject_input(stamp_of(data), f"a malformed Odometry ({e})")
            return
        state, stamp = fields.load_state(), fields.stamp_ns
        if not state.is_finite():
            self._reject_input(stamp, "odometry with a non-finite value")
            return
        self._odom[stamp] = state
        self._heard_at = time.monotonic()  # the simulator is alive (_check_simulator)
        self._arrived(stamp)

    def _on_cmd_vel(self, msg: Twist | TwistStamped) -> None:
        """The operator's newest command, stamped on arrival (ROS time: simulation time; the
        header's stamp is not used, as a publisher's clock may not be the simulator's). A
        TwistStamped in a frame that is not the ``cmd_vel_frame``'s (empty, or ``load`` /
        ``<agent>/load`` for ``load``, ``world`` / ``<agent>/odom`` for ``world``) is refused,
        as is a non-finite one: the previous command holds."""
        twist = msg
        if isinstance(msg, TwistStamped):
            frame = msg.header.frame_id
            expected = self._cmd_vel_frames()
            if frame and frame not in expected:
                self._refuse_cmd_vel(
                    "frame",
                    f"frame_id {frame!r}",
                    f"expected {' or '.join(map(repr, expected))} or empty",
                )
                return
            twist = msg.twist
        cmd = Twist2D(
            float(twist.linear.x),
            float(twist.linear.y),
            float(twist.angular.z),
            self.get_clock().now().nanoseconds,
        )
        if not cmd.is_finite():
            self._refuse_cmd_vel("non_finite", "a non-finite value", "expected finite numbers")
            return
        self.cmd_vel = cmd

    def _cmd_vel_frames(self) -> tuple[str, ...]:
        if self.config.leader.cmd_vel_frame == "world":
            return (WORLD_FRAME, agent_odom_frame(self.agent))
        return (LOAD_FRAME, agent_load_frame(self.agent))

    def _refuse_cmd_vel(self, cause: str, what: str, expected: str) -> None:
        """Count a refused cmd_vel (``rejected_inputs``) and log it once per cause."""
        self.rejected_inputs += 1
        self._log_once(
            f"cmd_vel:{cause}",
            f"rejected a cmd_vel with {what} ({expected}): keeping the previous one "
            "(counted in rejected_inputs; logged once per cause)",
        )

    def _log_once(self, cause: str, message: str) -> None:
        if cause not in self._rejected_causes:
            self._rejected_causes.add(cause)
            self.get_logger().warning(message)

    def _on_scan(self, data: bytes) -> None:
        try:
            fields = read_laser_scan(data)
        except ValueError as e:
            self._reject_input(stamp_of(data), f"a malformed LaserScan ({e})")
            return
        frame, stamp = fields.frame_id, fields.stamp_ns
        mount = self.mounts.get(frame)
        if mount is None:
            self._reject_input(stamp, f"a scan from frame {frame!r}, not one of {self.frames}")
            return
        beams = self.beams[frame]
        if len(fields.ranges) not in (beams, 0):  # an empty scan is a dropout: no data this time
            self._reject_input(stamp, f"a scan of {len(fields.ranges)} beams on {frame} ({beams})")
            return
        scan = fields.scan(mount)
        self._scans.setdefault(scan.stamp_ns, {})[frame] = scan
        self._arrived(scan.stamp_ns)

    def _reject_input(self, stamp: int | None, what: str) -> None:
        """A malformed sensor message: count it (``rejected_inputs`` in the diagnostics) and,
        in lockstep, answer its step (if its stamp can be read) with zero, the safe command,
        instead of acting on it."""
        self.rejected_inputs += 1
        when = "no stamp" if stamp is None else f"stamp {stamp * 1e-9:.3f} s"
        self.get_logger().warning(
            f"rejected {what} ({when}): holding zero", throttle_duration_sec=5.0
        )
        if self.mode != "lockstep" or stamp is None or stamp == self._last_stamp:
            return
        self._odom.pop(stamp, None)
        self._scans.pop(stamp, None)
        zero = Wrench(0.0, 0.0, 0.0, stamp)
        self._last_msg = wrench_bytes(zero)
        self.wrench_pub.publish(self._last_msg)
        self._note_diagnostics(
            stamp, {"status": "rejected_input", "rejected_inputs": self.rejected_inputs}
        )
        self.previous = zero
        self._last_stamp = stamp

    def lazily_taken(self) -> list[Subscription]:
        """What :func:`main` has its executor take lazily (``LeanExecutor.take_lazily``): in
        lockstep ``/clock``, which comes just after the sensors, and the scans, which the
        simulator sends just before the odometry of their step (see :meth:`wake_on`); in
        realtime nothing, as the control timer runs on that clock."""
        if self.mode != "lockstep":
            return []
        return [s for s in (self.clock_sub, self.scan_sub) if s is not None]

    def wake_on(self) -> list[Subscription]:
        """Of :meth:`lazily_taken`, what may end the next wait. Usually nothing: the odometry
        wakes the agent, and the scans of its step, sent before it, are taken at that
        wake-up. While an odometry waits for its scans (one came late, or a second laser's is
        still queued), the scans too."""
        if self.mode == "lockstep" and self.scan_sub is not None and self._odom:
            return [self.scan_sub]
        return []

    def _complete(self, stamp: int) -> bool:
        return stamp in self._odom and len(self._scans.get(stamp, {})) == len(self.frames)

    def _arrived(self, stamp: int) -> None:
        """Buffer bookkeeping after a message of sensor time ``stamp``; in lockstep, step as
        soon as that time is complete."""
        horizon = stamp - _KEEP_STAMPS * self.period_ns
        self._drop(lambda s: s < horizon)
        if not self._complete(stamp):
            return
        if self.mode == "lockstep" or (self._due and stamp != self._last_stamp):
            self._due = False
            self._step(stamp)

    def _drop(self, stale: Callable[[int], bool]) -> None:
        """Forget the buffered readings whose sensor time is ``stale``."""
        for buf in (self._odom, self._scans):
            for s in [s for s in buf if stale(s)]:
                del buf[s]

    def _on_timer(self) -> None:
        """Realtime: a control period is due. Step now on the newest complete sensor set if it
        is new (newer, or older after a reset of the simulator); otherwise on the next one to
        complete (the executor runs timers before the subscriptions that came with them)."""
        complete = [s for s in self._odom if self._complete(s)]
        stamp = max(complete) if complete else None
        if stamp is not None and stamp != self._last_stamp:
            self._due = False
            self._step(stamp)
        else:
            self._due = True

    def _on_clock(self, _data: bytes) -> None:
        self._heard_at = time.monotonic()

    def _new_window(self) -> None:
        self._window: dict[str, Any] = {
            "steps": 0, "level": 0, "message": "no step yet", "psi": None, "min_h_d": None,
            "worst_barrier": "", "relaxed": 0, "failed": 0,
        }  # fmt: skip

    def _note_step(self, cmd: Any) -> None:
        """Fold one step's diagnostics into this second's summary."""
        d, w = cmd.diagnostics, self._window
        level, message = level_of(d)
        w["steps"] += 1
        if level >= w["level"]:
            w["level"], w["message"] = level, message
        w["psi"] = d.get("psi")
        w["relaxed"] += d.get("qp_status") == "relaxed"
        w["failed"] += d.get("qp_status") == "failed"
        h = d.get("h_d_min")
        if h is not None and math.isfinite(h) and (w["min_h_d"] is None or h < w["min_h_d"]):
            w["min_h_d"] = h
            reports = d.get("barriers") or ()
            worst = min(reports, key=lambda b: b.value if b.kind == "d" else math.inf, default=None)
            w["worst_barrier"] = worst.key if worst is not None else ""

    def _publish_summary(self) -> None:
        """About 1 Hz: this agent's safety summary on the standard ``/diagnostics`` bus."""
        w = self._window
        w["rejected_inputs"] = self.rejected_inputs
        w["active"], w["inactive_steps"] = self.active, self.inactive_steps
        stamp = self._last_stamp if self._last_stamp is not None else 0
        self.bus_pub.publish(safety_summary_msg(self.agent, stamp, w))
        self._new_window()

    # -- per-step diagnostics ------------------------------------------------------------------
    def _note_diagnostics(self, stamp: int, diag: dict[str, Any]) -> None:
        """Add a step's diagnostics, encoded now (the values as they are at this step, straight
        to the message's CDR bytes: :mod:`~cotransport_msgs_py.diagnostics_cdr`), to the batch;
        send it once it holds ``diagnostics_batch`` steps."""
        if not self._diagnostics:
            self._diagnostics_since = time.monotonic()
        self._diagnostics.add(*status_fields(self.agent, diag, stamp))
        self._diagnostics_stamp = stamp
        if len(self._diagnostics) >= self.diagnostics_batch:
            self.flush_diagnostics()

    def flush_diagnostics(self) -> None:
        """Send the steps' diagnostics not sent yet, if any."""
        if self._diagnostics:
            self.diag_pub.publish(self._diagnostics.take(self._diagnostics_stamp))

    def _housekeeping(self) -> None:
        if self._diagnostics and time.monotonic() - self._diagnostics_since >= HOUSEKEEPING_S:
            self.flush_diagnostics()
        self._check_simulator()

    def _check_simulator(self) -> None:
        """Exit (``orphaned``) once nothing has come from the simulator for :data:`ORPHAN_S`
        after something did: it publishes ``/clock`` at least every
        :data:`~cotransport_msgs_py.qos.CLOCK_KEEPALIVE_S` while it runs (paused or waiting
        included), so it is gone. Its odometry counts as well as its ``/clock``: an agent whose
        ``/clock`` subscription had not matched yet when the simulator died (discovery matches
        each pair of endpoints on its own) would otherwise wait for ever. The silence counts
        only while this process runs: after it stalled itself (no check for :data:`STALL_S`: a
        long step, a first compile, SIGSTOP) the count starts again, as the ``/clock`` that
        waited meanwhile is taken after this timer."""
        now = time.monotonic()
        stalled = self._checked_at is not None and now - self._checked_at > STALL_S
        self._checked_at = now
        if stalled and self._heard_at is not None:
            self._heard_at = now
        if self._heard_at is not None and now - self._heard_at > ORPHAN_S:
            self.get_logger().warning(
                f"nothing from the simulator (/clock, odometry) for {ORPHAN_S:g} s: "
                "the simulator is gone; exiting"
            )
            self.orphaned = True

    # -- control -------------------------------------------------------------------------------
    def _step(self, stamp: int) -> None:
        if self._last_stamp is not None and stamp == self._last_stamp:
            if self._last_msg is not None:
                self.wrench_pub.publish(self._last_msg)
            return
        if self._last_stamp is not None and stamp < self._last_stamp:
            self.get_logger().info("sensor time went backwards: resetting the controller")
            self.flush_diagnostics()  # the steps before the reset go out first
            self.controller.reset()
            self.previous = None
            self.cmd_vel = None
            self._drop(lambda s: s > stamp)  # readings from before the reset
        if self._pending is not None:
            self._apply_pending()
        scans = self._scans.pop(stamp, {})
        obs = Observation(
            agent=self.agent,
            stamp_ns=stamp,
            odom=self._odom.pop(stamp),
            scans=tuple(scans[f] for f in self.frames),
            previous=self.previous,
            cmd_vel=self.cmd_vel,
        )
        self._drop(lambda s: s < stamp)
        cmd = self.controller.step(obs)
        self._note_step(cmd)
        diag = cmd.plain_diagnostics() if self.diagnostics_barriers else cmd.summary_diagnostics()
        if self.active:
            wrench = Wrench(cmd.wrench.fx, cmd.wrench.fy, cmd.wrench.mz, stamp)
        else:  # what it would have done stays in the diagnostics; it applies zero
            wrench = Wrench(0.0, 0.0, 0.0, stamp)
            self.inactive_steps += 1
            diag["status"], diag["saturated"] = INACTIVE, False
            w = self._window
            if w["level"] <= WARN:
                w["level"], w["message"] = WARN, "inactive: answering with zero"
        self._last_msg = wrench_bytes(wrench)
        self.wrench_pub.publish(self._last_msg)
        diag["rejected_inputs"] = self.rejected_inputs
        self._note_diagnostics(stamp, diag)
        self.previous = wrench
        self._last_stamp = stamp


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit 0 on a normal stop (SIGINT, SIGTERM), 2 for a bad parameter."""
    args = sys.argv if argv is None else argv
    if print_help_if_asked(args, "cotransport-agent", __doc__):
        return 0
    stop = StopSignals().install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = AgentNode(argv=args)
    except ParameterError as e:
        print(f"parameter error: {e}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = LeanExecutor(node)  # rclpy's costs 4x the CPU per message (lean.py)
    for sub in node.lazily_taken():  # lockstep: one wake-up per step, the odometry's
        executor.take_lazily(sub)
    freeze_start_up()
    try:
        while not stop.requested and not node.orphaned:
            executor.spin_once(timeout_sec=0.1, wake_on=node.wake_on())
    finally:
        if rclpy.ok():
            try:
                node.flush_diagnostics()
            except Exception as e:
                node.get_logger().warning(f"the last diagnostics were not sent: {e}")
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    exit_now(main())  # no interpreter teardown: nothing of DDS left to hang in (stop.py)
