"""The bare lockstep skeleton: the real system's DDS fan-out with no world and no controller.

    python -m benchmarks.skeleton sim --agents 4 --lasers 3 --steps 1500 --beams 360
    python -m benchmarks.skeleton agent --name follower_1 --laser
    (add --lean to every process for the real nodes' endpoints, see below)

The sim node publishes, per step k (sim time k * period), every agent's ``/<agent>/odom``
(nav_msgs/Odometry), ``/<agent>/scan`` (sensor_msgs/LaserScan, float32 ranges) for the agents
with a laser, then ``/clock``; it waits (SingleThreadedExecutor.spin_once) for every agent's
``/<agent>/wrench`` (geometry_msgs/WrenchStamped) stamped t_k before it publishes step k+1.
An agent answers once it holds its odom (and scan) of one stamp, after a busy wait standing in
for its controller. QoS as the real lockstep system (``cotransport_msgs_py.qos``): reliable
keep-last 10 for sensors, wrench and the published clock; the agents take ``/clock`` best
effort, depth 1, as rclpy's time source does.

The agents are ``leader``, ``follower_1`` ... ``follower_<n-1>``; ``--lasers L`` gives the first
L followers a laser (the leader too when L = n), as in ``config/default.yaml`` by default.
The sim waits until every publisher and subscription is matched, settles, times the steps and
prints one JSON line (``steps``, ``wall_s``, ``per_step_ms``, ``rtf`` ...); exit code 1 when the
agents never connected or a step timed out, 130 when interrupted. An agent exits (0) on
SIGINT/SIGTERM and when ``/clock`` has been silent for ``--idle-exit`` seconds. As in the real
nodes, rclpy's signal handlers are off (they would invalidate the context under a publish):
:class:`~cotransport_agent.stop.StopSignals` records the signal and the spin loops stop between
callbacks; with ``$COTRANSPORT_PARENT_PID`` set, a process also gets SIGTERM when that parent dies.

``--lean`` gives every process the real nodes' endpoints: nodes without rclpy's default
QoS-event handlers (:class:`~cotransport_msgs_py.lean.LeanNode`), spun by
:class:`~cotransport_msgs_py.lean.LeanExecutor`, and the step's odometry, scans and wrenches as
CDR bytes (:mod:`~cotransport_msgs_py.step_cdr`: written each step, taken raw and read), as the
simulator and the agents do. The lean skeleton is the transport floor of the real system's
design: the same messages, moved the same way, with the stand-in work.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from array import array

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

from cotransport_agent.stop import StopSignals
from cotransport_msgs_py.lean import LeanExecutor, LeanNode
from cotransport_msgs_py.qos import CLOCK_QOS, COMMAND_QOS, LOCKSTEP_QOS
from cotransport_msgs_py.step_cdr import (
    laser_scan_bytes,
    odometry_bytes,
    read_laser_scan,
    read_odometry,
    read_wrench_stamped,
    wrench_bytes,
)
from cotransport_msgs_py.types import LoadState, Scan, Wrench

TIME_SOURCE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
"""How rclpy's time source (``use_sim_time``) subscribes to ``/clock``."""
SETTLE_S = 0.3
"""Wait after everything is matched before the first step, as the real simulator does."""


def team(agents: int, lasers: int | None = None) -> list[tuple[str, bool]]:
    """``[(name, has_laser)]``: the leader, then the followers; ``lasers`` defaults to one per
    follower."""
    if agents < 1:
        raise ValueError("at least one agent")
    lasers = agents - 1 if lasers is None else lasers
    if not 0 <= lasers <= agents:
        raise ValueError(f"lasers must be in 0..{agents}")
    names = ["leader", *(f"follower_{i}" for i in range(1, agents))]
    with_laser = set(names[1 : lasers + 1]) | ({"leader"} if lasers == agents else set())
    return [(n, n in with_laser) for n in names]


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _set_stamp(header, t_ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(t_ns, 1_000_000_000)


class SkeletonSim(Node):
    """Publishes every agent's sensors and the clock; collects the wrenches of one step."""

    def __init__(self, members: list[tuple[str, bool]], beams: int) -> None:
        super().__init__("skeleton_sim")
        self.wire = isinstance(self, LeanNode)
        self.names = [n for n, _ in members]
        self.clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS)
        self.odom_pubs = {
            n: self.create_publisher(Odometry, f"/{n}/odom", LOCKSTEP_QOS) for n in self.names
        }
        self.scan_pubs = {
            n: self.create_publisher(LaserScan, f"/{n}/scan", LOCKSTEP_QOS)
            for n, las in members
            if las
        }
        self.wrench_subs = {
            n: self.create_subscription(
                WrenchStamped,
                f"/{n}/wrench",
                lambda m, n=n: self._on_wrench(n, m),
                COMMAND_QOS,
                raw=self.wire,
            )
            for n in self.names
        }
        self.odom = {n: Odometry() for n in self.names}
        self.scans = {n: LaserScan() for n in self.scan_pubs}
        for msg in self.odom.values():
            msg.header.frame_id, msg.child_frame_id = "world", "load"
        for n, msg in self.scans.items():
            msg.header.frame_id = f"{n}/laser_0"
            msg.angle_min, msg.angle_max = -3.14159265, 3.14159265
            msg.angle_increment = 6.2831853 / beams
            msg.range_min, msg.range_max = 0.05, 4.0
            msg.ranges = array("f", (1.0 + 0.001 * i for i in range(beams)))
        self.scan_data = {
            n: Scan(
                msg.header.frame_id,
                0,
                np.asarray(msg.ranges, dtype=np.float32),
                msg.angle_min,
                msg.angle_increment,
                msg.range_min,
                msg.range_max,
                (0.0, 0.0, 0.0),
            )
            for n, msg in self.scans.items()
        }
        self.clock = Clock()
        self.stamp_ns = -1
        self.answered: set[str] = set()

    def _on_wrench(self, agent: str, msg: WrenchStamped | bytes) -> None:
        stamp = read_wrench_stamped(msg).stamp_ns if self.wire else _ns(msg.header.stamp)
        if stamp == self.stamp_ns:
            self.answered.add(agent)

    def unmatched(self) -> list[str]:
        """Agents whose odom, scan or wrench is not matched yet (or the clock, for everyone)."""
        missing = [
            n
            for n in self.names
            if self.odom_pubs[n].get_subscription_count() < 1
            or (n in self.scan_pubs and self.scan_pubs[n].get_subscription_count() < 1)
            or self.wrench_subs[n].get_publisher_count() < 1
        ]
        if self.clock_pub.get_subscription_count() < len(self.names):
            missing.append("/clock")
        return missing

    def publish_step(self, t_ns: int) -> None:
        self.stamp_ns = t_ns
        self.answered = set()
        if self.wire:
            self._publish_bytes(t_ns)
            return
        for n in self.names:
            msg = self.odom[n]
            _set_stamp(msg.header, t_ns)
            self.odom_pubs[n].publish(msg)
            if n in self.scan_pubs:
                scan = self.scans[n]
                _set_stamp(scan.header, t_ns)
                self.scan_pubs[n].publish(scan)
        self.clock.clock.sec, self.clock.clock.nanosec = divmod(t_ns, 1_000_000_000)
        self.clock_pub.publish(self.clock)

    def _publish_bytes(self, t_ns: int) -> None:
        """The step's messages written as CDR bytes, as the real simulator does."""
        state = LoadState(1e-3 * (t_ns // 1_000_000 % 1000), 0.0, 0.0, 0.1, 0.0, 0.0)
        for n in self.names:
            self.odom_pubs[n].publish(odometry_bytes(state, t_ns))
            if n in self.scan_pubs:
                scan = dataclasses.replace(self.scan_data[n], stamp_ns=t_ns)
                self.scan_pubs[n].publish(laser_scan_bytes(scan))
        self.clock.clock.sec, self.clock.clock.nanosec = divmod(t_ns, 1_000_000_000)
        self.clock_pub.publish(self.clock)

    @property
    def complete(self) -> bool:
        return len(self.answered) == len(self.names)


class SkeletonAgent(Node):
    """Answers each complete sensor set (odom, and scan with a laser) with a wrench."""

    def __init__(self, name: str, laser: bool, work_s: float) -> None:
        super().__init__("skeleton_agent", namespace=f"/{name}")
        self.wire = isinstance(self, LeanNode)
        self.laser = laser
        self.work_s = work_s
        self.odom: set[int] = set()
        self.scan: set[int] = set()
        self.last_answer = -1
        self.last_clock: float | None = None
        self.create_subscription(
            Odometry, "odom", lambda m: self._on(self.odom, m), LOCKSTEP_QOS, raw=self.wire
        )
        if laser:
            self.create_subscription(
                LaserScan, "scan", lambda m: self._on(self.scan, m), LOCKSTEP_QOS, raw=self.wire
            )
        self.create_subscription(Clock, "/clock", self._on_clock, TIME_SOURCE_QOS)
        self.pub = self.create_publisher(WrenchStamped, "wrench", COMMAND_QOS)
        self.wrench = WrenchStamped()
        self.wrench.header.frame_id = "world"

    def _on_clock(self, msg: Clock) -> None:
        self.last_clock = time.monotonic()

    def _on(self, buf: set[int], msg: Odometry | LaserScan | bytes) -> None:
        if self.wire:
            read = read_odometry if buf is self.odom else read_laser_scan
            stamp = read(msg).stamp_ns
        else:
            stamp = _ns(msg.header.stamp)
        buf.add(stamp)
        if stamp not in self.odom or (self.laser and stamp not in self.scan):
            return
        self.odom = {s for s in self.odom if s > stamp}
        self.scan = {s for s in self.scan if s > stamp}
        if stamp == self.last_answer:
            return
        end = time.perf_counter() + self.work_s
        while time.perf_counter() < end:
            pass
        if self.wire:
            self.pub.publish(wrench_bytes(Wrench(1e-3 * (stamp % 1000), 0.0, 0.0, stamp)))
        else:
            self.wrench.header.stamp = msg.header.stamp
            self.wrench.wrench.force.x = 1e-3 * (stamp % 1000)
            self.pub.publish(self.wrench)
        self.last_answer = stamp


def lean(cls: type[Node], on: bool) -> type[Node]:
    """``cls``, or with ``on`` its variant on :class:`~cotransport_msgs_py.lean.LeanNode` (no
    default QoS-event handlers, and the step's messages as bytes, as the real nodes)."""
    return type(f"Lean{cls.__name__}", (cls, LeanNode), {}) if on else cls


def executor(node: Node, on: bool) -> SingleThreadedExecutor | LeanExecutor:
    """rclpy's executor spinning ``node``, or with ``on`` the real nodes' LeanExecutor."""
    if on:
        return LeanExecutor(node)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    return ex


def run_sim(args: argparse.Namespace, stop: StopSignals) -> int:
    """The sim process; prints the JSON result line and returns the exit code."""
    members = team(args.agents, args.lasers)
    period_ns = round(args.period_ms * 1e6)
    node = lean(SkeletonSim, args.lean)(members, args.beams)
    ex = executor(node, args.lean)
    result: dict[str, object] = {
        "agents": args.agents,
        "lasers": sum(las for _, las in members),
        "lean": args.lean,
        "beams": args.beams,
        "steps": 0,
    }
    code = 0
    try:
        deadline = time.monotonic() + args.startup_timeout
        matched_at = None
        while matched_at is None or time.monotonic() - matched_at < SETTLE_S:
            ex.spin_once(timeout_sec=0.02)
            if stop.requested:
                raise KeyboardInterrupt
            if node.unmatched():
                matched_at = None
                if time.monotonic() > deadline:
                    raise TimeoutError(f"never matched: {', '.join(node.unmatched())}")
            elif matched_at is None:
                matched_at = time.monotonic()
        result["startup_s"] = round(args.startup_timeout - (deadline - time.monotonic()), 3)
        per_step = []
        t0 = time.perf_counter()
        for k in range(args.steps):
            ts = time.perf_counter()
            node.publish_step(k * period_ns)
            step_deadline = time.monotonic() + args.step_timeout
            while not node.complete:
                ex.spin_once(timeout_sec=0.1)
                if stop.requested:
                    raise KeyboardInterrupt
                if time.monotonic() > step_deadline:
                    missing = sorted(set(node.names) - node.answered)
                    raise TimeoutError(f"step {k}: no wrench from {', '.join(missing)}")
            per_step.append(time.perf_counter() - ts)
            result["steps"] = k + 1
        wall = time.perf_counter() - t0
        ms = sorted(1e3 * s for s in per_step)
        result.update(
            wall_s=wall,
            per_step_ms=1e3 * wall / args.steps,
            median_ms=statistics.median(ms),
            p95_ms=ms[min(len(ms) - 1, int(0.95 * len(ms)))],
            max_ms=ms[-1],
            rtf=args.steps * args.period_ms * 1e-3 / wall,
        )
    except TimeoutError as e:
        result["error"] = str(e)
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        result["error"] = "interrupted"
        code = 130
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(result), flush=True)
    return code


def run_agent(args: argparse.Namespace, stop: StopSignals) -> int:
    """One agent process, until a signal or ``/clock`` falls silent."""
    node = lean(SkeletonAgent, args.lean)(args.name, args.laser, args.work_us * 1e-6)
    ex = executor(node, args.lean)
    started = time.monotonic()
    try:
        while not stop.requested:
            ex.spin_once(timeout_sec=0.1)
            now = time.monotonic()
            if node.last_clock is None:
                if now - started > args.startup_timeout:
                    break
            elif now - node.last_clock > args.idle_exit:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``sim`` or ``agent``."""
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.skeleton", description=__doc__.split("\n")[0]
    )
    sub = p.add_subparsers(dest="role", required=True)
    s = sub.add_parser("sim", help="the lockstep sim: sensors and clock out, wrenches in")
    s.add_argument("--agents", type=int, default=4, help="team size n (default 4)")
    s.add_argument("--lasers", type=int, default=None, help="agents with a laser (default n-1)")
    s.add_argument("--steps", type=int, default=1500, help="timed steps (default 1500)")
    s.add_argument("--beams", type=int, default=360, help="beams per scan (default 360)")
    s.add_argument("--period-ms", type=float, default=10.0, help="sim time per step (10)")
    s.add_argument("--startup-timeout", type=float, default=60.0, help="wait for matching (s)")
    s.add_argument("--step-timeout", type=float, default=5.0, help="wait for a step's wrenches")
    a = sub.add_parser("agent", help="one agent: its sensors in, its wrench out")
    a.add_argument("--name", required=True, help="leader, follower_1, ...")
    a.add_argument("--laser", action="store_true", help="subscribe to /<name>/scan too")
    a.add_argument("--work-us", type=float, default=100.0, help="busy wait per step (100 us)")
    a.add_argument("--idle-exit", type=float, default=3.0, help="exit after /clock is silent (s)")
    a.add_argument("--startup-timeout", type=float, default=60.0, help="exit if no /clock (s)")
    for parser in (s, a):
        parser.add_argument(
            "--lean",
            action="store_true",
            help="the real nodes' endpoints: LeanNode, LeanExecutor, messages as CDR bytes",
        )
    args = p.parse_args(argv)
    if args.role == "sim" and args.steps < 1:
        p.error("--steps must be >= 1")
    stop = StopSignals().install()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return run_sim(args, stop) if args.role == "sim" else run_agent(args, stop)


if __name__ == "__main__":
    sys.exit(main())
