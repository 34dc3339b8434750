"""ROS 2 publisher of a scripted operator (:mod:`cotransport_agent.scripted_operator`): the
timed Twists of a script on ``/<leader>/cmd_vel``, by simulation time::

    python -m cotransport_agent.cmd_vel_script --script config/human_leader.yaml --ns /leader

``--script`` is a YAML file holding either the list itself or a scenario whose
``controller.leader.cmd_vel_script`` holds it (looked up through its ``extends`` chain). The
publisher (node ``/<ns>/operator``, ``use_sim_time``) sends ``geometry_msgs/TwistStamped``
(stamped with its simulation time, ``frame_id`` empty: the leader's ``cmd_vel_frame``; with
``--unstamped``, ``geometry_msgs/Twist``, for a leader run with ``cmd_vel_stamped: false``) at
``--rate`` Hz of simulation time, reliable keep-last 10 (the teleop_twist_keyboard
convention), until ``--until`` seconds of simulation time (default: until stopped, or until
the simulator's ``/clock`` has been silent for 3 s after it started). It logs once when its
publisher has matched a subscriber (the leader: start a run held at t = 0 with
``--start-paused`` and resume it after that line). A bad argument or script prints one line
and exits 2.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg

from cotransport_agent.scripted_operator import ScriptedOperator, ScriptError, load_script
from cotransport_agent.stop import StopSignals
from cotransport_msgs_py.qos import CLOCK_QOS, COMMAND_QOS
from cotransport_msgs_py.topics import CLOCK_TOPIC, check_namespace

SILENT_CLOCK_S = 3.0
"""The publisher exits when ``/clock`` has been silent this long after a first one."""


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cotransport_agent.cmd_vel_script",
        description="Publish a timed-Twist script on <ns>/cmd_vel by simulation time.",
    )
    p.add_argument("--script", required=True, help="YAML: a list of {t, vx, vy, omega}, or a "
                   "scenario with controller.leader.cmd_vel_script")  # fmt: skip
    p.add_argument("--ns", default="/leader", help="the leader's namespace (default /leader)")
    p.add_argument("--rate", type=float, default=20.0, help="Hz of simulation time (default 20)")
    p.add_argument("--until", type=float, default=None, help="stop at this simulation time [s]")
    p.add_argument("--unstamped", action="store_true", help="publish geometry_msgs/Twist "
                   "(a leader with cmd_vel_stamped: false) instead of TwistStamped")  # fmt: skip
    return p


def _fail(message: str) -> int:
    print(f"config error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point: 0 after a normal stop, 2 for a bad argument or script."""
    args, ros_args = parser().parse_known_args(argv)
    try:
        script = load_script(args.script)
    except ScriptError as e:
        return _fail(str(e))
    if not (0 < args.rate < 1e4):
        return _fail("--rate: must be a positive number of Hz below 10000")
    if args.until is not None and not (args.until >= 0):
        return _fail("--until: must be a non-negative number of seconds")
    try:
        ns = check_namespace(args.ns)
    except ValueError as e:
        return _fail(f"--ns: {e}")
    return _publish(
        ScriptedOperator(script), ns, args.rate, args.until, ros_args, not args.unstamped
    )


def _publish(
    operator: ScriptedOperator,
    ns: str,
    rate: float,
    until: float | None,
    ros_args: list[str],
    stamped: bool = True,
) -> int:
    stop = StopSignals().install()
    rclpy.init(args=["cmd_vel_script", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = Node(
        "operator",
        namespace=ns,
        parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)],
    )
    pub = node.create_publisher(TwistStamped if stamped else Twist, "cmd_vel", COMMAND_QOS)
    heard: list[float] = []
    last_clock = [time.monotonic()]
    done = [False]

    def on_clock(_msg: ClockMsg) -> None:
        last_clock[0] = time.monotonic()
        heard[:] = [1.0]

    node.create_subscription(ClockMsg, CLOCK_TOPIC, on_clock, CLOCK_QOS)

    def tick() -> None:
        t_ns = node.get_clock().now().nanoseconds
        if until is not None and t_ns > until * 1e9:
            done[0] = True
            return
        e = operator.entry(t_ns)
        if e is None:
            return
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.angular.z = float(e.vx), float(e.vy), float(e.omega)
        if stamped:
            msg = TwistStamped(twist=twist)
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)
        else:
            pub.publish(twist)

    node.create_timer(1.0 / rate, tick)
    node.get_logger().info(
        f"publishing {len(operator.script)} timed Twists on {pub.topic_name} at {rate:g} Hz"
    )
    matched = False
    try:
        while not stop.requested and not done[0]:
            rclpy.spin_once(node, timeout_sec=0.1)
            if not matched and pub.get_subscription_count() > 0:
                matched = True
                node.get_logger().info(f"matched a subscriber of {pub.topic_name}")
            if heard and time.monotonic() - last_clock[0] > SILENT_CLOCK_S:
                node.get_logger().info("no /clock: the simulator is gone; exiting")
                break
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
