"""The ROS 2 system with real processes: the launcher, the simulator node, the agent nodes.

Every test here runs in this session's own ROS domain with localhost discovery (conftest.py)
and stops every process it started (the ``processes`` fixture).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from cotransport_msgs_py.topics import (
    AGENT_NODE,
    CLOCK_TOPIC,
    LOAD_ODOM_TOPIC,
    SIM_NODE,
    agent_subscriptions,
    in_namespace,
    odom_topic,
    wrench_topic,
)
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario
from tests.ros_harness import claim_domain_id, cmdline, spin_until

rclpy = pytest.importorskip("rclpy")
pytestmark = pytest.mark.ros

from geometry_msgs.msg import WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from cotransport_msgs_py.convert import (  # noqa: E402
    odometry_to_load_state,
    time_ns,
    wrench_to_msg,
)
from cotransport_msgs_py.qos import CLOCK_QOS, LOCKSTEP_QOS, command_qos  # noqa: E402
from cotransport_msgs_py.types import Wrench  # noqa: E402

AGENTS = load_scenario(DEFAULT_CONFIG).agent_names()


def launch_args(out: Path, *extra: str) -> list[str]:
    return ["-m", "cotransport_sim.launch", "--out", str(out), "--no-report", "--quiet", *extra]


class Probe:
    """A test node with an executor; remembers the newest /clock time."""

    def __init__(self, ctx, name: str = "test_probe") -> None:
        self.node = Node(name, context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.clock_ns = -1
        self.node.create_subscription(Clock, CLOCK_TOPIC, self._on_clock, CLOCK_QOS)

    def _on_clock(self, msg: Clock) -> None:
        self.clock_ns = time_ns(msg.clock)

    def until(self, cond, timeout_s: float) -> bool:
        return spin_until(self.executor, cond, timeout_s)

    def nodes(self) -> set[tuple[str, str]]:
        return set(self.node.get_node_names_and_namespaces())

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


def wait_exit(proc, timeout_s: float) -> int:
    try:
        proc.wait(timeout=timeout_s)
    except Exception:
        pytest.fail(f"process did not exit within {timeout_s} s")
    return proc.returncode


def read_trajectory(path: Path) -> np.ndarray:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    return np.array([[float(v) for v in r[:7]] for r in rows[1:]])


# -- the ROS graph proves the no-communication rule --------------------------------------------
def test_graph_shows_no_agent_talks_to_another_and_sigint_stops_everything(
    processes, probe, tmp_path
):
    launcher = processes.start(launch_args(tmp_path, "--duration", "120"))
    expected = {(SIM_NODE, "/")} | {(AGENT_NODE, f"/{a}") for a in AGENTS}
    assert probe.until(lambda: expected <= probe.nodes(), 30), probe.nodes()
    assert probe.until(lambda: probe.clock_ns > 200_000_000, 30), "the run did not start"
    node = probe.node

    subscribed, published = {}, {}
    for a in AGENTS:
        subscribed[a] = {
            t for t, _ in node.get_subscriber_names_and_types_by_node(AGENT_NODE, f"/{a}")
        }
        published[a] = {
            t for t, _ in node.get_publisher_names_and_types_by_node(AGENT_NODE, f"/{a}")
        }
    for a in AGENTS:
        # only its own sensors and the clock
        assert subscribed[a] <= agent_subscriptions(a), (a, subscribed[a])
        assert odom_topic(a) in subscribed[a] and CLOCK_TOPIC in subscribed[a]
        for topic in subscribed[a]:
            pubs = node.get_publishers_info_by_topic(topic)
            assert pubs, topic
            # published by the simulator only
            assert {(p.node_name, p.node_namespace) for p in pubs} == {(SIM_NODE, "/")}, topic
        # its sensor topics are read by nobody else
        for topic in subscribed[a] - {CLOCK_TOPIC}:
            readers = {
                (s.node_name, s.node_namespace) for s in node.get_subscriptions_info_by_topic(topic)
            }
            assert readers == {(AGENT_NODE, f"/{a}")}, (topic, readers)
        # nothing it publishes is subscribed to by another agent
        for b in AGENTS:
            if b != a:
                assert not (published[a] & subscribed[b]), (a, b, published[a] & subscribed[b])
        # one /clock subscription: rclpy's time source, which also tells it the simulator lives
        clock_readers = [
            (s.node_name, s.node_namespace)
            for s in node.get_subscriptions_info_by_topic(CLOCK_TOPIC)
        ]
        assert clock_readers.count((AGENT_NODE, f"/{a}")) == 1, clock_readers
        # its wrench goes to the simulator alone
        readers = {
            (s.node_name, s.node_namespace)
            for s in node.get_subscriptions_info_by_topic(wrench_topic(a))
        }
        assert readers == {(SIM_NODE, "/")}
    # agents' nodes each run in a process of their own
    pids = {a: [p for p in processes.running() if f"__ns:=/{a}" in cmdline(p)] for a in AGENTS}
    assert all(len(v) == 1 for v in pids.values()), pids
    assert len({p for v in pids.values() for p in v}) == len(AGENTS)

    t0 = time.monotonic()
    launcher.send_signal(signal.SIGINT)
    code = wait_exit(launcher, 8.0)
    assert code == 128 + signal.SIGINT, launcher.stderr.read()
    assert time.monotonic() - t0 < 6.0
    assert processes.running() == []
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "aborted" and m["status_reason"] == "interrupted"
    assert 0.2 < m["sim_time_s"] < 120
    assert (tmp_path / "trajectory.csv").exists()


# -- lockstep over ROS == in-process ------------------------------------------------------------
def test_lockstep_over_ros_matches_the_in_process_run(processes, tmp_path):
    proc = processes.start(launch_args(tmp_path, "--duration", "5", "--mode", "lockstep"))
    assert wait_exit(proc, 90) == 0, proc.stderr.read()
    ros = read_trajectory(tmp_path / "trajectory.csv")
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=5.0)
    local = np.column_stack([rec.t, rec.states])
    assert ros.shape == local.shape == (500, 7)
    np.testing.assert_array_equal(ros, local)  # bit for bit (trajectory.csv keeps every digit)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["mode"] == "lockstep" and m["status"] == "completed"
    assert all(a["missed_commands"] == a["late_commands"] == 0 for a in m["agents"].values())
    # the diagnostics came back over DDS too: trust and the first intervention match
    assert m["first_intervention_s"] == rec.first_intervention_s
    for name, tr in rec.agents.items():
        if tr.role == "follower":
            assert m["agents"][name]["min_trust"] == pytest.approx(min(tr.trust))


def test_a_first_run_with_no_compiled_kernels_misses_no_lockstep_step(processes, tmp_path):
    """A machine's first run (here an empty ``NUMBA_CACHE_DIR``) compiles every numba kernel,
    for seconds: the launcher compiles them once before it starts the nodes, so that no agent
    answers a lockstep step late, and the run equals the in-process one."""
    out = tmp_path / "run"
    cache = {"NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    proc = processes.start(launch_args(out, "--duration", "1", "--mode", "lockstep"), env=cache)
    assert wait_exit(proc, 300) == 0, proc.stderr.read()
    assert any((tmp_path / "numba-cache").rglob("*.nbi")), "nothing was compiled into the cache"
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed"
    for name, a in m["agents"].items():
        assert a["missed_commands"] == 0 and a["late_commands"] == 0, (name, a)
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=1.0)
    np.testing.assert_array_equal(
        read_trajectory(out / "trajectory.csv"), np.column_stack([rec.t, rec.states])
    )


def test_a_signal_while_the_launcher_compiles_stops_it_at_once(processes, tmp_path):
    """SIGINT while the launcher compiles the kernels (a first run, 20 s on 2 cores): it stops
    within a few seconds, starts no node, and leaves ``status: aborted`` outputs."""
    out = tmp_path / "run"
    cache = {"NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    args = ["-m", "cotransport_sim.launch", "--out", str(out), "--no-report", "--duration", "1"]
    proc = processes.start(args, env=cache)
    line = proc.stderr.readline()
    while line and "compiling the kernels" not in line:
        line = proc.stderr.readline()
    assert "compiling the kernels" in line, proc.stderr.read()
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    assert wait_exit(proc, 30.0) == 128 + signal.SIGINT
    assert time.monotonic() - sent < 5.0
    err = proc.stderr.read()
    assert "Traceback" not in err, err
    assert not (out / "logs" / "cotransport_sim.log").exists()  # no node was started
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "aborted" and m["steps"] == 0


def test_the_team_runs_under_a_namespace_with_the_same_result(processes, probe, tmp_path):
    """``--namespace /team_a``: every node and contract topic moves under /team_a, /clock and
    /diagnostics stay global, the graph still shows no agent talking to another, and the
    lockstep run equals the in-process one."""
    ns = "/team_a"
    # 8 s of simulation: the graph is read while the nodes run (about 4 s at 2x real time)
    launcher = processes.start(launch_args(tmp_path, "--duration", "8", "--namespace", ns))
    expected = {(SIM_NODE, ns)} | {(AGENT_NODE, f"{ns}/{a}") for a in AGENTS}
    assert probe.until(lambda: expected <= probe.nodes(), 30), (probe.nodes(), launcher.poll())
    assert probe.until(lambda: probe.clock_ns > 100_000_000, 30), "the run did not start"
    node = probe.node
    for a in AGENTS:
        subscribed = {
            t for t, _ in node.get_subscriber_names_and_types_by_node(AGENT_NODE, f"{ns}/{a}")
        }
        allowed = {in_namespace(ns, t) for t in agent_subscriptions(a)}
        assert f"{ns}/{a}/odom" in subscribed and CLOCK_TOPIC in subscribed
        assert subscribed <= allowed, (a, subscribed)
        for topic in subscribed:
            pubs = {
                (i.node_name, i.node_namespace) for i in node.get_publishers_info_by_topic(topic)
            }
            assert pubs == {(SIM_NODE, ns)}, topic
        published = {
            t for t, _ in node.get_publisher_names_and_types_by_node(AGENT_NODE, f"{ns}/{a}")
        }
        assert {f"{ns}/{a}/wrench", "/diagnostics"} <= published
    topics = {t for t, _ in node.get_topic_names_and_types()}
    assert {f"{ns}/load/odom", f"{ns}/obstacles"} <= topics
    assert not {"/load/odom", "/obstacles", "/follower_1/odom"} & topics
    assert wait_exit(launcher, 60) == 0, launcher.stderr.read()
    assert "%|" not in launcher.stderr.read()  # no progress bar: stderr is not a terminal
    ros = read_trajectory(tmp_path / "trajectory.csv")
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=8.0)
    np.testing.assert_array_equal(ros, np.column_stack([rec.t, rec.states]))


def test_a_bad_namespace_is_one_line_and_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, *launch_args(tmp_path, "--namespace", "/team-a")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "config error: --namespace: invalid namespace '/team-a': tokens of letters, digits, '_'"
    ]


FAULTS = {
    "faults.scan_dropout_probability": 0.2,
    "faults.sensor_delay_steps": 1,
    "faults.odom_bias": [{"agent": "follower_1", "position": [0.02, 0.0]}],
    "faults.agent_failures": [{"agent": "follower_3", "at_s": 1.5, "mode": "frozen"}],
}


def test_faults_act_over_ros_exactly_as_in_process(processes, tmp_path):
    """The injected faults (dropouts delivered as empty scans, delay, bias, a frozen agent)
    live in the simulator's core: lockstep over DDS still equals the in-process run."""
    sets = [x for k, v in FAULTS.items() for x in ("--set", f"{k}={json.dumps(v)}")]
    proc = processes.start(launch_args(tmp_path, "--duration", "3", "--mode", "lockstep", *sets))
    assert wait_exit(proc, 90) == 0, proc.stderr.read()
    rec = run_scenario(load_scenario(DEFAULT_CONFIG, FAULTS), duration_s=3.0)
    np.testing.assert_array_equal(
        read_trajectory(tmp_path / "trajectory.csv"), np.column_stack([rec.t, rec.states])
    )
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert sum(m["faults"]["dropped_scans"].values()) > 0
    assert m["faults"]["failed_steps"] == {"follower_3": 150}
    assert all(a["missed_commands"] == 0 for a in m["agents"].values())


def test_a_recorded_lockstep_launch_has_one_message_per_step(processes, tmp_path):
    """``--record``: the simulator writes a rosbag2 (MCAP) bag of every topic, one message per
    step on each sensor, wrench and diagnostics topic; its ground truth equals trajectory.csv."""
    from tests.test_bag import check_counts, read_bag
    from tests.test_bag import read_trajectory as read_xy

    bag = tmp_path / "bag"
    proc = processes.start(launch_args(tmp_path / "out", "--duration", "5", "--record", str(bag)))
    assert wait_exit(proc, 90) == 0, proc.stderr.read()
    counts, truth = read_bag(bag)
    check_counts(counts, 500)
    np.testing.assert_array_equal(truth[1:], read_xy(tmp_path / "out" / "trajectory.csv"))
    # the offered QoS of every topic, /tf and /tf_static, and /diagnostics as published
    from tests.test_bag import check_offered_qos

    check_offered_qos(bag)
    assert counts["/tf"] == 501 and counts["/tf_static"] == 1
    bus = diagnostics_names(bag, "/diagnostics")
    assert "cotransport_sim: simulation" in bus and "cotransport_sim: safety" in bus
    assert {f"{a}/controller: safety" for a in AGENTS} <= bus
    # the diagnostics travel in batches (diagnostics_batch: 10), every step once, in order
    for a in AGENTS:
        batches = diagnostics_batches(bag, f"/{a}/diagnostics")
        assert [t for b in batches for t in b] == [k * 10_000_000 for k in range(500)], a
        # full batches of 10 when steps are quick; a partial one after 0.05-0.1 s (a loaded
        # machine): never more than 10, and batched at all
        assert all(1 <= len(b) <= 10 for b in batches) and len(batches) < 500, a


def diagnostics_names(bag, topic: str) -> set[str]:
    """The status names in a bag's ``topic`` (a DiagnosticArray topic)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return {
            st.name
            for conn, _, raw in reader.messages(connections=conns)
            for st in store.deserialize_cdr(raw, conn.msgtype).status
        }


def diagnostics_batches(bag, topic: str) -> list[list[int]]:
    """The ``stamp_ns`` of every status, message by message, on a diagnostics topic of a bag."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            out.append(
                [
                    int(next(kv.value for kv in st.values if kv.key == "stamp_ns"))
                    for st in msg.status
                ]
            )
    return out


def test_a_bag_interrupted_by_sigint_is_complete_up_to_the_last_step(processes, probe, tmp_path):
    """SIGINT to the launcher mid-run: the bag is closed properly and holds every step taken
    (the sensors of the step that was waiting for its answers included)."""
    from tests.test_bag import read_bag

    bag = tmp_path / "bag"
    proc = processes.start(launch_args(tmp_path / "out", "--duration", "60", "--record", str(bag)))
    assert probe.until(lambda: probe.clock_ns > 1_000_000_000, 60), "the run did not start"
    proc.send_signal(signal.SIGINT)
    assert wait_exit(proc, 15) == 128 + signal.SIGINT
    counts, truth = read_bag(bag)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    steps = m["steps"]
    assert m["status"] == "aborted" and steps > 100
    for a in AGENTS:
        assert counts[f"/{a}/odom"] == steps + 1  # step `steps` was published, not answered
        assert counts[f"/{a}/wrench"] in (steps, steps + 1)
    assert counts["/load/odom"] == steps + 1 and len(truth) == steps + 1


def inject_each_step(probe, publish, limit: int | None = None) -> set[int]:
    """Call ``publish(t_ns, clock)`` from the probe once for each new simulation time after 0
    (for the first ``limit`` of them): an outside node injecting messages stamped from /clock.
    Returns the set of times sent to, filled as the run goes. Every step is injected, so
    discovery matching the probe late under load costs only the first few (up to a second or so
    of wall time: 4 s of lockstep at 4x real time; the runs that use it are longer than that).
    An injection that answers its step with zero when it comes before the agent's own (a NaN
    wrench, a malformed scan) takes that agent's help away: ``limit`` keeps that to a few
    steps, so that the run stays safe however the race goes."""
    sent: set[int] = set()

    def on_clock(msg: Clock) -> None:
        t = time_ns(msg.clock)
        if t > 0 and t not in sent and (limit is None or len(sent) < limit):
            sent.add(t)
            publish(t, msg.clock)

    probe.node.create_subscription(Clock, CLOCK_TOPIC, on_clock, CLOCK_QOS)
    return sent


def completed_lockstep_metrics(processes, probe, out: Path, duration_s: float) -> dict:
    """Launch a lockstep run of ``duration_s`` into ``out``, check that it completed, and
    return its metrics."""
    proc = processes.start(launch_args(out, "--duration", f"{duration_s:g}", "--mode", "lockstep"))
    assert probe.until(lambda: proc.poll() is not None, 90), "the launch did not finish"
    assert proc.returncode == 0, proc.stderr.read()
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed"
    return m


def test_nan_wrenches_from_an_outside_node_are_rejected_and_counted(processes, probe, tmp_path):
    """An outside node publishes NaN wrenches on /follower_1/wrench, stamped from /clock,
    during a lockstep launch: the run completes with a finite trajectory, and the simulator
    counts the rejected commands (one that comes before the agent's own answers its step with
    zero: ``inject_each_step``'s limit)."""
    pub = probe.node.create_publisher(WrenchStamped, wrench_topic("follower_1"), LOCKSTEP_QOS)
    sent = inject_each_step(
        probe, lambda t, clock: pub.publish(wrench_to_msg(Wrench(math.nan, 0, math.nan, t))), 40
    )
    m = completed_lockstep_metrics(processes, probe, tmp_path, 6.0)
    assert 0 < m["agents"]["follower_1"]["rejected_commands"] <= len(sent)
    assert m["rejected_commands"] == m["agents"]["follower_1"]["rejected_commands"]
    assert np.all(np.isfinite(read_trajectory(tmp_path / "trajectory.csv")))


def test_malformed_scans_are_rejected_by_the_agent_which_holds_zero(processes, probe, tmp_path):
    """An outside node publishes scans of the wrong beam count on /follower_1/scan and bytes
    cut short after the stamp (no LaserScan at all) on /follower_2/scan: each agent refuses
    them, answers those steps with zero, counts and logs them; the run completes."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import LaserScan

    from cotransport_msgs_py.qos import sensor_qos

    pubs = [
        probe.node.create_publisher(LaserScan, f"/{a}/scan", sensor_qos("lockstep"))
        for a in ("follower_1", "follower_2")
    ]

    def malformed(t: int, clock) -> None:
        scan = LaserScan()
        scan.header.stamp = clock
        scan.header.frame_id = "follower_1/laser_0"
        scan.ranges = [1.0] * 7
        pubs[0].publish(scan)
        pubs[1].publish(serialize_message(scan)[:20])

    sent = inject_each_step(probe, malformed, 40)
    m = completed_lockstep_metrics(processes, probe, tmp_path, 6.0)
    for a, what in (("follower_1", "a scan of 7 beams"), ("follower_2", "a malformed LaserScan")):
        assert 0 < m["agents"][a]["rejected_inputs"] <= len(sent)
        assert f"rejected {what}" in (tmp_path / "logs" / f"{a}.log").read_text()
    assert m["agents"]["follower_3"]["rejected_inputs"] == 0
    assert np.all(np.isfinite(read_trajectory(tmp_path / "trajectory.csv")))


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_reliable_subscriber_gets_the_sensors_in_both_modes(processes, probe, tmp_path, mode):
    """REP-2003: the simulator publishes sensor data reliable, so a reliable subscriber (RViz's
    default, most tools) receives odom, scan and /load/odom in realtime mode as in lockstep
    (a reliable reader never matches a best-effort writer). It receives from when discovery
    has matched it, which under load may be well into the run (a second or so of wall time:
    4 s of lockstep at 4x real time), to the end."""
    from sensor_msgs.msg import LaserScan

    got: dict[str, list[int]] = {"odom": [], "scan": [], "truth": []}

    def count(key):
        return lambda msg: got[key].append(time_ns(msg.header.stamp))

    node = probe.node
    node.create_subscription(Odometry, odom_topic("follower_1"), count("odom"), LOCKSTEP_QOS)
    node.create_subscription(LaserScan, "/follower_1/scan", count("scan"), LOCKSTEP_QOS)
    node.create_subscription(Odometry, LOAD_ODOM_TOPIC, count("truth"), LOCKSTEP_QOS)
    duration_s = 6 if mode == "lockstep" else 2
    proc = processes.start(launch_args(tmp_path, "--duration", str(duration_s), "--mode", mode))
    assert probe.until(lambda: proc.poll() is not None, 90)
    assert proc.returncode == 0, proc.stderr.read()
    probe.until(lambda: False, 0.3)
    counts = {k: len(v) for k, v in got.items()}
    assert all(n >= 20 for n in counts.values()), counts
    assert all(v[-1] >= (duration_s - 0.1) * 1e9 for v in got.values()), counts


def test_a_wrench_in_the_wrong_frame_is_rejected_and_counted(processes, probe, tmp_path):
    """Wrenches are stamped ``load_aligned`` (world axes, torque about the COM); one stamped
    ``world`` (torque about the world origin, by the convention) is refused and counted, and
    the agent's own answer is taken: the trajectory is the undisturbed one."""
    pub = probe.node.create_publisher(WrenchStamped, wrench_topic("follower_2"), LOCKSTEP_QOS)
    inject_each_step(
        probe, lambda t, clock: pub.publish(wrench_to_msg(Wrench(50, 0, 0, t), frame_id="world"))
    )
    m = completed_lockstep_metrics(processes, probe, tmp_path, 5.0)
    assert m["agents"]["follower_2"]["rejected_commands"] > 0
    # refused loudly: logged once for this cause, with the frame it expected
    log = (tmp_path / "logs" / f"{SIM_NODE}.log").read_text()
    assert log.count("follower_2: command rejected") == 1, log
    assert "frame_id 'world'; expected 'load_aligned'" in log and "cause: frame" in log
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=5.0)
    np.testing.assert_array_equal(
        read_trajectory(tmp_path / "trajectory.csv"), np.column_stack([rec.t, rec.states])
    )


def test_each_agent_summarises_its_safety_on_the_diagnostics_bus_at_1_hz(
    processes, probe, tmp_path
):
    """``/diagnostics`` (the bus rqt_robot_monitor and Foxglove read) carries, about once a
    second, one status per agent named ``<agent>/controller: safety`` with plain values."""
    from diagnostic_msgs.msg import DiagnosticArray

    seen: dict[str, list[tuple[float, dict[str, str]]]] = {}

    def on_bus(msg: DiagnosticArray) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            seen.setdefault(st.name, []).append((time.monotonic(), values))

    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_bus, 10)
    proc = processes.start(launch_args(tmp_path, "--duration", "6", "--mode", "realtime"))
    assert probe.until(lambda: proc.poll() is not None, 90)
    assert proc.returncode == 0, proc.stderr.read()
    agents = {n: v for n, v in seen.items() if not n.startswith(f"{SIM_NODE}: ")}  # its own
    assert set(agents) == {f"{a}/controller: safety" for a in AGENTS}, set(seen)
    seen = agents
    for name, items in seen.items():
        stamps = [t for t, _ in items]
        assert len(items) >= 4, (name, len(items))
        gaps = np.diff(stamps)  # as received: a late one under load shortens the next gap
        assert np.all(gaps < 2.5) and 0.85 < np.median(gaps) < 1.15, (name, gaps)
        busy = [v for _, v in items if int(v["steps"]) > 0]
        assert busy and all(float(v["psi"]) > 0 for v in busy if v["psi"]), name
    followers = [f"{a}/controller: safety" for a in AGENTS if a != "leader"]
    assert any(v["min_h_d"] for name in followers for _, v in seen[name])


def test_tf_is_published_where_tf2_msgs_exists_and_its_absence_said_once(
    processes, probe, tmp_path
):
    """With tf2_msgs (a system install) the simulator broadcasts /tf (world -> load, world ->
    load_aligned) and /tf_static (load -> each laser); without it (the pip wheels) it says so
    once at start-up and runs as usual. Whichever holds here is checked."""
    from cotransport_msgs_py.convert import tf_message_type

    tf_type = tf_message_type()
    frames: set[str] = set()
    if tf_type is not None:
        probe.node.create_subscription(
            tf_type, "/tf", lambda m: frames.update(t.child_frame_id for t in m.transforms), 100
        )
    proc = processes.start(launch_args(tmp_path, "--duration", "1", "--mode", "lockstep"))
    assert wait_exit(proc, 90) == 0, proc.stderr.read()
    log = (tmp_path / "logs" / f"{SIM_NODE}.log").read_text()
    if tf_type is None:
        assert log.count("tf2_msgs is not installed") == 1
    else:
        probe.until(lambda: {"load", "load_aligned"} <= frames, 5.0)
        assert {"load", "load_aligned"} <= frames
        assert "tf2_msgs is not installed" not in log


@pytest.mark.system_ros
def test_a_tf2_listener_resolves_a_laser_in_the_world_consistent_with_the_truth(
    processes, probe, tmp_path
):
    """A tf2 listener resolves world -> follower_1/laser_0 during a run (/tf world -> load each
    step, /tf_static load -> laser from the mount), and it equals the ground truth composed
    with the mount."""
    pytest.importorskip(
        "tf2_msgs",
        reason="tf2_msgs is not installed: the pip ROS wheels have none, so the simulator "
        "publishes no TF here (a system ROS 2 install or the Docker image runs this test)",
    )
    tf2_ros = pytest.importorskip("tf2_ros", reason="tf2_ros (the listener) is not installed")
    from rclpy.time import Time

    buffer = tf2_ros.Buffer()
    tf2_ros.TransformListener(buffer, probe.node, spin_thread=False)
    truth = {}

    def on_truth(msg: Odometry) -> None:
        state, stamp = odometry_to_load_state(msg)
        truth[stamp] = state

    probe.node.create_subscription(Odometry, LOAD_ODOM_TOPIC, on_truth, 100)
    mount = load_scenario(DEFAULT_CONFIG).agent_configs()["follower_1"].lasers[0].mount
    proc = processes.start(launch_args(tmp_path, "--duration", "3"))
    found = []

    def resolved() -> bool:
        for stamp in sorted(truth, reverse=True)[:20]:
            try:
                tf = buffer.lookup_transform("world", "follower_1/laser_0", Time(nanoseconds=stamp))
            except tf2_ros.TransformException:
                continue
            found.append((truth[stamp], tf.transform))
            return True
        return False

    assert probe.until(resolved, 60), "world -> follower_1/laser_0 never resolved"
    s, tf = found[0]
    mx, my, myaw = mount
    c, si = math.cos(s.theta), math.sin(s.theta)
    assert tf.translation.x == pytest.approx(s.x + c * mx - si * my, abs=1e-9)
    assert tf.translation.y == pytest.approx(s.y + si * mx + c * my, abs=1e-9)
    q = tf.rotation
    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    assert math.remainder(yaw - s.theta - myaw, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    proc.send_signal(signal.SIGINT)
    wait_exit(proc, 15)


def test_rviz_scene_markers_arrive_at_5_hz_with_the_load_where_the_truth_is(
    processes, probe, tmp_path
):
    """/scene_markers (RViz, reliable) during a lockstep run: one MarkerArray every 0.2 s of
    simulation time, the load outline placed at the ground-truth pose of the same stamp.

    The scene is built only once a subscriber is matched, and the simulator waits for its agents,
    not for this probe: the first scenes may go out before discovery reaches the probe (up to a
    second or so of wall time: 4 s of lockstep at 4x real time). So the test asks for an
    unbroken 5 Hz series from the first one received to the end of the run."""
    from visualization_msgs.msg import MarkerArray

    scenes, truth = {}, {}

    def on_scene(msg: MarkerArray) -> None:
        load = next(m for m in msg.markers if m.ns == "load")
        scenes[time_ns(load.header.stamp)] = np.array([(p.x, p.y) for p in load.points])

    def on_truth(msg: Odometry) -> None:
        state, stamp = odometry_to_load_state(msg)
        truth[stamp] = state

    probe.node.create_subscription(MarkerArray, "/scene_markers", on_scene, 10)
    probe.node.create_subscription(Odometry, LOAD_ODOM_TOPIC, on_truth, 200)
    proc = processes.start(launch_args(tmp_path, "--duration", "6"))
    assert probe.until(lambda: proc.poll() is not None, 90)
    assert proc.returncode == 0, proc.stderr.read()
    probe.until(lambda: False, 0.3)
    stamps = sorted(scenes)
    assert len(stamps) >= 5 and stamps[-1] == 5_800_000_000
    assert stamps == list(range(stamps[0], stamps[-1] + 1, 200_000_000))
    outline = np.array(load_scenario(DEFAULT_CONFIG).load.vertices())
    seen = [stamp for stamp in stamps if stamp in truth]
    assert len(seen) >= 4
    for stamp in seen:
        pts, s = scenes[stamp], truth[stamp]
        c, si = math.cos(s.theta), math.sin(s.theta)
        want = outline @ np.array([[c, -si], [si, c]]).T + [s.x, s.y]
        np.testing.assert_allclose(pts[:-1], want, atol=1e-9)


# -- realtime -----------------------------------------------------------------------------------
def test_realtime_runs_the_default_scenario_without_collision(processes, tmp_path):
    args = ["-m", "cotransport_sim.launch", "--out", str(tmp_path), "--quiet"]
    proc = processes.start([*args, "--duration", "3", "--mode", "realtime"])
    assert wait_exit(proc, 90) == 0, proc.stderr.read()
    assert (tmp_path / "report.png").stat().st_size > 10_000
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["mode"] == "realtime" and m["status"] == "completed"
    assert m["collisions"] == 0 and m["steps"] == 300
    assert m["min_clearance_m"] > 0.2
    # paced by the wall clock: 3 s of simulation take no less than 3 s
    assert m["wall_time_s"] > 2.95
    # the agents really closed the loop: the leader moved the load towards its trajectory
    traj = read_trajectory(tmp_path / "trajectory.csv")
    assert np.hypot(traj[-1, 1], traj[-1, 2]) > 0.05


L2_NOISE = {
    "noise.odom.position_std": 0.01,
    "noise.odom.yaw_std": 0.005,
    "noise.odom.velocity_std": 0.02,
    "noise.odom.omega_std": 0.02,
    "noise.laser_range_std": 0.02,
}


def test_realtime_default_scenario_at_l2_noise_is_safe(processes, tmp_path):
    """Realistic odometry and laser noise (L2) over ROS in realtime, past the wall at (3, 3)
    (the first obstacle, met at about 5-8 s): completed, no collision, forces within bounds."""
    args = ["-m", "cotransport_sim.launch", "--out", str(tmp_path), "--quiet", "--no-report"]
    sets = [item for k, v in L2_NOISE.items() for item in ("--set", f"{k}={v}")]
    proc = processes.start([*args, *sets, "--duration", "9", "--mode", "realtime"])
    assert wait_exit(proc, 120) == 0, proc.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["mode"] == "realtime" and m["status"] == "completed"
    assert m["collisions"] == 0 and m["min_clearance_m"] > 0.0
    assert m["force_within_bound"] is True
    assert m["speed_violation_s"] < 1.0 and m["omega_violation_s"] < 1.0


# -- supervision --------------------------------------------------------------------------------
def test_a_crashed_agent_ends_the_run_with_a_message(processes, probe, tmp_path):
    launcher = processes.start(launch_args(tmp_path, "--duration", "120"))
    assert probe.until(lambda: probe.clock_ns > 200_000_000, 40), "the run did not start"
    victim = [p for p in processes.running() if "__ns:=/follower_2" in cmdline(p)]
    assert len(victim) == 1
    os.kill(victim[0], signal.SIGKILL)
    code = wait_exit(launcher, 12.0)
    err = launcher.stderr.read()
    assert code == 1
    assert "follower_2" in err and "exited with code -9" in err
    assert processes.running() == []
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "aborted"
    assert m["status_reason"] == "agent follower_2 exited with code -9"


def test_a_killed_agent_is_lost_and_the_run_goes_on_with_continue(processes, probe, tmp_path):
    """``--on-agent-exit continue``: kill -9 of follower_2 mid-run; the run completes with its
    wrench at zero, the outputs are written, ``lost_agents`` names it, nothing is left. (The
    simulator learns of the death from its wrench publisher's liveliness lease, 1.5 s, or
    after ``sim.lost_after_missed_steps`` timed-out steps: 3 of 1 s.)"""
    sets = ["--set", "sim.lockstep_timeout_s=1", "--set", "sim.lost_after_missed_steps=3"]
    launcher = processes.start(
        launch_args(tmp_path, "--duration", "4", "--on-agent-exit", "continue", *sets)
    )
    assert probe.until(lambda: probe.clock_ns > 1_000_000_000, 60), "the run did not start"
    victim = [p for p in processes.running() if "__ns:=/follower_2" in cmdline(p)]
    os.kill(victim[0], signal.SIGKILL)
    code = wait_exit(launcher, 60.0)
    err = launcher.stderr.read()
    assert code == 0, err
    assert "agent follower_2 exited with code -9; the run goes on" in err
    assert processes.running() == []
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["steps"] == 400
    (lost,) = m["lost_agents"]
    assert lost["agent"] == "follower_2" and 1.0 <= lost["t_s"] < 4.0
    forces = [r for r in csv.DictReader((tmp_path / "trajectory.csv").open())]
    after = [r for r in forces if float(r["t"]) > lost["t_s"] + 0.05]
    assert after and all(float(r["Fx_follower_2"]) == 0.0 for r in after)


def test_a_wedged_agent_is_declared_lost_after_missed_steps(processes, probe, tmp_path):
    """An agent that is alive but never answers (SIGSTOP) is lost after
    ``sim.lost_after_missed_steps`` timed-out steps; with ``continue`` the run then completes
    at full speed instead of paying the timeout on every step."""
    sets = ["--set", "sim.lockstep_timeout_s=0.5", "--set", "sim.lost_after_missed_steps=3"]
    sets += ["--set", "sim.liveliness_lease_s=0"]  # the missed steps, not the lease, decide
    launcher = processes.start(
        launch_args(tmp_path, "--duration", "3", "--on-agent-exit", "continue", *sets)
    )
    assert probe.until(lambda: probe.clock_ns > 500_000_000, 60), "the run did not start"
    victim = [p for p in processes.running() if "__ns:=/follower_3" in cmdline(p)]
    os.kill(victim[0], signal.SIGSTOP)
    try:
        code = wait_exit(launcher, 60.0)
    finally:
        for pid in victim:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
    assert code == 0, launcher.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["steps"] == 300
    (lost,) = m["lost_agents"]
    assert lost["agent"] == "follower_3" and "3 steps in a row" in lost["reason"]
    assert m["agents"]["follower_3"]["missed_commands"] == 3
    assert processes.running() == []


def test_an_agent_stalled_for_a_few_seconds_carries_on_and_misses_no_step(
    processes, probe, tmp_path
):
    """An agent stopped for 4 s (SIGSTOP: a debugger, a first compile, a swapped-out machine),
    longer than the silence that means a dead simulator, within the lockstep timeout (10 s
    here, DDS may take a heartbeat to resend what the stopped process missed) does not take the
    simulator's silence meanwhile for its death: resumed, it answers the step it owes, and the
    run completes with no step missed. (A stopped process's liveliness lapses as a killed
    one's, so the lease is off here: tests/test_ros_user.py has it.)"""
    timeout = ["--set", "sim.lockstep_timeout_s=10", "--set", "sim.liveliness_lease_s=0"]
    launcher = processes.start(
        launch_args(tmp_path, "--duration", "4", "--mode", "lockstep", *timeout)
    )
    assert probe.until(lambda: probe.clock_ns > 500_000_000, 60), "the run did not start"
    (victim,) = [p for p in processes.running() if "__ns:=/follower_2" in cmdline(p)]
    os.kill(victim, signal.SIGSTOP)
    try:
        probe.until(lambda: False, 4.0)
    finally:
        os.kill(victim, signal.SIGCONT)
    assert wait_exit(launcher, 60.0) == 0, launcher.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["steps"] == 400
    assert m["agents"]["follower_2"]["missed_commands"] == 0
    assert m["lost_agents"] == []


def test_agents_exit_by_themselves_when_the_simulator_dies(processes, probe, tmp_path):
    """kill -9 of the simulator node: with no launcher to stop them, the agent nodes notice
    that nothing publishes their odometry any more and exit within a few seconds."""
    from cotransport_sim.launch import write_params

    files = write_params(load_scenario(DEFAULT_CONFIG), tmp_path, "lockstep", 60.0)
    sim = None
    agents = []
    for label, path in files.items():
        if label == SIM_NODE:
            cmd = ["-m", "cotransport_sim.sim_node", "--ros-args", "--params-file", str(path)]
            sim = processes.start(cmd)
        else:
            cmd = ["-m", "cotransport_agent.node", "--ros-args", "-r", f"__ns:=/{label}",
                   "--params-file", str(path)]  # fmt: skip
            agents.append(processes.start(cmd))
    assert probe.until(lambda: probe.clock_ns > 300_000_000, 60), "the run did not start"
    sim.kill()
    t0 = time.monotonic()
    for a in agents:
        assert wait_exit(a, 10.0) == 0
    assert time.monotonic() - t0 < 8.0
    assert processes.running() == []


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_a_burst_of_signals_while_the_launcher_exits_never_kills_it(processes, tmp_path):
    """SIGTERM every half millisecond from the moment metrics.json exists until the launcher is
    gone (interpreter shutdown included, with its output threads still alive): it exits 0 or
    143, never "killed by SIGTERM"."""
    for k in range(2):
        out = tmp_path / f"run{k}"
        args = ["-m", "cotransport_sim.launch", "--out", str(out), "--quiet", "--duration",
                "0.3", "--no-report"]  # fmt: skip
        proc = processes.start(args)
        deadline = time.monotonic() + 60.0
        while not (out / "metrics.json").exists() and proc.poll() is None:
            assert time.monotonic() < deadline, "the run did not finish"
            time.sleep(0.001)
        while proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            time.sleep(0.0005)
        assert proc.returncode in (0, 128 + signal.SIGTERM), proc.stderr.read()
        assert "Traceback" not in proc.stderr.read()


def test_signals_at_random_moments_stop_everything_and_leave_complete_outputs(processes, tmp_path):
    """SIGINT or SIGTERM to the launcher at 12 random moments of a short run, one in each
    twelfth of its first 8 s (while it loads, starts the nodes, runs, writes its outputs, or
    after): every child is down within 5 s, no traceback, and the outputs are complete (status
    completed) or marked partial (status aborted), never half written."""
    rng = np.random.default_rng(2026)
    moments = (np.arange(12) + rng.uniform(0.0, 1.0, 12)) * (8.0 / 12)
    outcomes = set()
    for k, at in enumerate(moments):
        out = tmp_path / f"run{k}"
        sig = signal.SIGINT if k % 2 == 0 else signal.SIGTERM
        args = ["-m", "cotransport_sim.launch", "--out", str(out), "--quiet", "--duration", "1.5"]
        proc = processes.start(args)  # with report.png: signals may land while it is drawn
        due = time.monotonic() + float(at)
        while time.monotonic() < due and proc.poll() is None:
            time.sleep(0.002)
        sent = time.monotonic()
        if proc.poll() is None:
            proc.send_signal(sig)
        rc = wait_exit(proc, 15.0)
        while processes.running() and time.monotonic() - sent < 6.0:
            time.sleep(0.05)
        assert processes.running() == [], f"children alive 6 s after {sig.name} at {at:.2f} s"
        err = proc.stderr.read()
        assert "Traceback" not in err, f"{sig.name} at {at:.2f} s:\n{err}"
        assert rc in (0, 128 + sig), f"{sig.name} at {at:.2f} s: exit code {rc}\n{err}"
        # (0: the run had finished; a signal after that is ignored, not a kill)
        if out.exists():
            assert not list(out.glob(".*.tmp")), "a temporary file was left"
        metrics = out / "metrics.json"
        if not metrics.exists():
            assert rc == 128 + sig  # stopped before it could write anything
            outcomes.add("nothing written")
            continue
        m = json.loads(metrics.read_text())
        outcomes.add(m["status"])
        assert m["status"] == ("completed" if rc == 0 else m["status"])
        assert m["status"] in ("completed", "aborted")
        rows = (out / "trajectory.csv").read_text().strip().splitlines()
        assert len(rows) == 1 + m["steps"]
        if (out / "report.png").exists():
            assert (out / "report.png").read_bytes()[:8] == PNG_MAGIC
    assert {"nothing written", "aborted"} <= outcomes, outcomes  # the moments span the phases


def test_sigterm_to_the_launcher_stops_every_node(processes, probe, tmp_path):
    launcher = processes.start(launch_args(tmp_path, "--duration", "120", "--mode", "realtime"))
    assert probe.until(lambda: probe.clock_ns > 200_000_000, 40), "the run did not start"
    t0 = time.monotonic()
    launcher.send_signal(signal.SIGTERM)
    assert wait_exit(launcher, 8.0) == 128 + signal.SIGTERM
    assert time.monotonic() - t0 < 6.0
    assert processes.running() == []
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "aborted" and m["mode"] == "realtime"


def test_domain_id_isolates_a_run(processes, probe, tmp_path):
    other, lock = claim_domain_id()
    try:
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=other)
        try:
            there = Probe(ctx, "test_probe_other_domain")
            proc = processes.start(
                launch_args(tmp_path, "--duration", "60", "--domain-id", str(other))
            )
            assert there.until(lambda: there.clock_ns > 100_000_000, 40), "the run did not start"
            assert there.until(lambda: (SIM_NODE, "/") in there.nodes(), 20)
            # this session's domain sees nothing of it
            probe.until(lambda: False, 1.0)
            assert {n for n, _ in probe.nodes()} <= {"test_probe"}
            assert probe.clock_ns == -1
            proc.send_signal(signal.SIGINT)
            assert wait_exit(proc, 8.0) == 128 + signal.SIGINT
            there.close()
        finally:
            rclpy.shutdown(context=ctx)
    finally:
        lock.close()


def test_no_node_outlives_a_killed_launcher(processes, probe, tmp_path):
    launcher = processes.start(launch_args(tmp_path, "--duration", "120"))
    assert probe.until(lambda: probe.clock_ns > 100_000_000, 40), "the run did not start"
    assert len(processes.running()) == 1 + 1 + len(AGENTS)
    launcher.send_signal(signal.SIGKILL)
    launcher.wait(5)
    end = time.monotonic() + 6.0
    while processes.running() and time.monotonic() < end:
        time.sleep(0.05)
    assert processes.running() == []  # each node got SIGTERM when its parent died


def test_realtime_reset_restarts_the_agents(processes, probe, tmp_path):
    truth = {}

    def on_truth(msg: Odometry) -> None:
        state, stamp = odometry_to_load_state(msg)
        truth[stamp] = state

    from cotransport_msgs_py.qos import SENSOR_QOS

    probe.node.create_subscription(Odometry, LOAD_ODOM_TOPIC, on_truth, SENSOR_QOS)
    launcher = processes.start(launch_args(tmp_path, "--duration", "120", "--mode", "realtime"))
    assert probe.until(lambda: probe.clock_ns > 1_500_000_000, 40), "the run did not start"
    assert call(probe, "reset").success
    assert probe.until(lambda: probe.clock_ns < 500_000_000, 5)
    truth.clear()
    assert probe.until(lambda: 600_000_000 <= probe.clock_ns < 1_400_000_000, 5)
    probe.until(lambda: False, 0.3)
    # the team pushes again right after the reset (it would idle until t passed 1.5 s otherwise)
    early = [s for t, s in truth.items() if 400_000_000 <= t <= 1_000_000_000]
    assert early, sorted(truth)[:5]
    assert max(abs(s.vx) + abs(s.vy) for s in early) > 1e-3
    # paused, ~/step waits for the tick that takes the step, which must still run meanwhile
    assert call(probe, "pause").success
    probe.until(lambda: False, 0.3)
    held = probe.clock_ns
    answer = call(probe, "step")
    assert answer.success and answer.message.startswith("stepped to"), answer.message
    assert probe.until(lambda: probe.clock_ns == held + 10_000_000, 5), (held, probe.clock_ns)
    launcher.send_signal(signal.SIGINT)
    assert wait_exit(launcher, 8.0) == 128 + signal.SIGINT
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["sim_time_s"] < 20.0  # the record starts over at the reset


def test_sigterm_to_the_sim_node_saves_the_record(processes, probe, tmp_path):
    FakeAgent(probe)
    sim = start_sim(processes, tmp_path, dict(SOLO, timing={"control_hz": 100, "duration_s": 60}))
    assert probe.until(lambda: probe.clock_ns > 300_000_000, 30)
    sim.send_signal(signal.SIGTERM)
    assert probe.until(lambda: sim.poll() is not None, 10)
    assert sim.returncode == 0, sim.stderr.read()
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["status"] == "aborted" and m["status_reason"] == "interrupted"
    assert m["sim_time_s"] >= 0.3


def test_launcher_reports_a_bad_config_in_one_line(processes, tmp_path):
    proc = processes.start(launch_args(tmp_path, "--set", "controller.follower.c1=-1"))
    assert wait_exit(proc, 30) == 2
    err = proc.stderr.read().strip().splitlines()
    assert err == ["config error: controller.follower.c1: Input should be greater than 0"]
    proc = processes.start(launch_args(tmp_path, "--config", str(tmp_path / "missing.yaml")))
    assert wait_exit(proc, 30) == 2
    assert proc.stderr.read().startswith("config error: ")


# -- the simulator node on its own, with the test as the only agent ------------------------------
SOLO = {
    "name": "solo",
    "seed": 1,
    "timing": {"control_hz": 100, "physics_hz": 1000, "duration_s": 3.0},
    "load": {"shape": {"type": "rectangle", "width": 1.0, "height": 0.5}, "mass": 8.0,
             "initial": {"x": 1.0, "y": -2.0, "theta": 0.3}},
    "agents": [{"name": "pusher", "role": "leader", "attachments": [[0.5, 0.1], [0.5, -0.1]]}],
    "controller": {"leader": {"trajectory": {"type": "circle", "radius": 1.0, "period_s": 10.0}}},
}  # fmt: skip
FORCE = Wrench(4.0, -2.0, 0.5)


def start_sim(processes, tmp_path: Path, scenario: dict, **params):
    """The simulator node alone, on ``scenario``, writing its outputs to ``tmp_path/out``."""
    path = tmp_path / "solo.yaml"
    path.write_text(yaml.safe_dump(scenario))
    values = {"scenario_file": str(path), "out_dir": str(tmp_path / "out"), "report": False}
    file = tmp_path / "sim.yaml"
    file.write_text(yaml.safe_dump({f"/{SIM_NODE}": {"ros__parameters": {**values, **params}}}))
    return processes.start(
        ["-m", "cotransport_sim.sim_node", "--ros-args", "--params-file", str(file)]
    )


class FakeAgent:
    """Answers every odometry of ``/pusher/odom`` with the constant :data:`FORCE`."""

    def __init__(self, probe: Probe) -> None:
        n = probe.node
        self.stamps: list[int] = []
        self.truth: dict[int, tuple[float, ...]] = {}
        self.pub = n.create_publisher(
            WrenchStamped, wrench_topic("pusher"), command_qos("lockstep")
        )
        n.create_subscription(Odometry, odom_topic("pusher"), self._on_odom, LOCKSTEP_QOS)
        n.create_subscription(Odometry, LOAD_ODOM_TOPIC, self._on_truth, LOCKSTEP_QOS)

    def _on_odom(self, msg: Odometry) -> None:
        _, stamp = odometry_to_load_state(msg)
        self.stamps.append(stamp)
        self.pub.publish(wrench_to_msg(Wrench(FORCE.fx, FORCE.fy, FORCE.mz, stamp)))

    def _on_truth(self, msg: Odometry) -> None:
        state, stamp = odometry_to_load_state(msg)
        self.truth[stamp] = tuple(state.as_array())


def call(probe: Probe, name: str) -> Trigger.Response:
    client = probe.node.create_client(Trigger, f"/{SIM_NODE}/{name}")
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    assert probe.until(future.done, 10.0)
    probe.node.destroy_client(client)
    return future.result()


def test_one_agents_wrench_moves_the_load_as_the_physics_says(processes, probe, tmp_path):
    agent = FakeAgent(probe)
    sim = start_sim(processes, tmp_path, SOLO, start_paused=True)

    # paused from the start: step 0's sensors are answered, but time does not advance
    assert probe.until(lambda: 0 in agent.stamps, 30), sim.stderr.read() if sim.poll() else ""
    probe.until(lambda: False, 0.5)
    assert probe.clock_ns == 0 and agent.stamps == [0]
    # ~/step advances exactly one control step, and answers once it is taken
    answer = call(probe, "step")
    assert answer.success and answer.message == "stepped to t=0.010 s", answer.message
    assert probe.until(lambda: probe.clock_ns == 10_000_000, 5)
    answer = call(probe, "step")
    assert answer.message == "stepped to t=0.020 s", answer.message
    probe.until(lambda: False, 0.3)
    assert probe.clock_ns == 20_000_000
    # ~/resume runs on; ~/pause stops again
    assert call(probe, "resume").success
    assert probe.until(lambda: probe.clock_ns >= 300_000_000, 20)
    assert call(probe, "pause").success
    probe.until(lambda: False, 0.2)
    held = probe.clock_ns
    probe.until(lambda: False, 0.5)
    assert probe.clock_ns == held < 3_000_000_000
    # ~/reset goes back to t = 0 and the initial pose
    assert call(probe, "reset").success
    assert probe.until(lambda: probe.clock_ns == 0, 5)
    assert probe.until(lambda: 0 in agent.truth and agent.truth[0][0] == 1.0, 5)
    assert agent.truth[0][:3] == (1.0, -2.0, pytest.approx(0.3))
    agent.truth.clear()
    assert call(probe, "resume").success
    assert probe.until(lambda: sim.poll() is not None, 30)  # keep answering until the end
    assert sim.returncode == 0

    # the recorded ground truth of the (reset) run follows the analytic motion under FORCE
    traj = read_trajectory(tmp_path / "out" / "trajectory.csv")
    assert traj.shape == (300, 7)
    t = traj[:, 0]
    m, inertia = 8.0, 8.0 * (1.0**2 + 0.5**2) / 12.0
    np.testing.assert_allclose(traj[:, 1], 1.0 + 0.5 * FORCE.fx / m * t**2, atol=1e-9)
    np.testing.assert_allclose(traj[:, 2], -2.0 + 0.5 * FORCE.fy / m * t**2, atol=1e-9)
    np.testing.assert_allclose(traj[:, 3], 0.3 + 0.5 * FORCE.mz / inertia * t**2, atol=1e-9)
    np.testing.assert_allclose(traj[:, 4], FORCE.fx / m * t, atol=1e-9)
    np.testing.assert_allclose(traj[:, 6], FORCE.mz / inertia * t, atol=1e-9)
    assert math.isclose(t[-1], 3.0)
    m_json = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m_json["status"] == "completed" and m_json["agents"]["pusher"]["missed_commands"] == 0
    # /load/odom carried the same truth as the record
    last = agent.truth[3_000_000_000]
    np.testing.assert_allclose(last, traj[-1, 1:], atol=1e-12)


def test_lockstep_timeout_reports_the_missing_agent(processes, probe, tmp_path):
    solo = dict(SOLO, timing={"control_hz": 100, "physics_hz": 1000, "duration_s": 0.03})
    # an "agent" that connects (publishes on the wrench topic and reads its odom) but never answers
    probe.node.create_publisher(WrenchStamped, wrench_topic("pusher"), command_qos("lockstep"))
    seen = []
    probe.node.create_subscription(
        Odometry, odom_topic("pusher"), lambda m: seen.append(1), LOCKSTEP_QOS
    )
    sim = start_sim(processes, tmp_path, solo, lockstep_timeout_s=0.3, start_paused=True)
    # while paused, a silent agent is not timed out: time stays at 0
    assert probe.until(lambda: len(seen) >= 1, 30)
    probe.until(lambda: False, 1.0)
    assert probe.clock_ns == 0
    assert call(probe, "resume").success
    assert probe.until(lambda: sim.poll() is not None, 30)
    assert sim.returncode == 0
    err = sim.stderr.read() + sim.stdout.read()
    assert "no wrench for t=0.000 s from pusher" in err
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["agents"]["pusher"]["missed_commands"] == 3
    traj = read_trajectory(tmp_path / "out" / "trajectory.csv")
    assert np.all(traj[:, 1] == 1.0)  # nobody pushed
    assert len(seen) >= 6  # each step's sensors were sent again halfway through the wait


def test_agent_node_runs_a_drop_in_controller(processes, probe, tmp_path):
    """A real agent process with ``controller_factory`` set: its wrench moves the load."""
    from cotransport_agent.params import to_parameters
    from cotransport_sim.scenario import scenario_from_dict
    from tests.ros_harness import ConstantPush

    solo = dict(SOLO, timing={"control_hz": 100, "physics_hz": 1000, "duration_s": 0.5})
    cfg = scenario_from_dict(solo).agent_configs()["pusher"]
    params = {
        "use_sim_time": True,
        "controller_factory": "tests.ros_harness:ConstantPush",
        **to_parameters(cfg),
    }
    path = tmp_path / "pusher.yaml"
    path.write_text(yaml.safe_dump({f"/pusher/{AGENT_NODE}": {"ros__parameters": params}}))
    args = ["--ros-args", "-r", "__ns:=/pusher", "--params-file", str(path)]
    agent = processes.start(["-m", "cotransport_agent.node", *args])
    sim = start_sim(processes, tmp_path, solo)
    assert probe.until(lambda: sim.poll() is not None, 30)
    assert sim.returncode == 0 and agent.poll() is None
    traj = read_trajectory(tmp_path / "out" / "trajectory.csv")
    fx, fy, _ = ConstantPush.WRENCH
    t = traj[:, 0]
    np.testing.assert_allclose(traj[:, 1], 1.0 + 0.5 * fx / 8.0 * t**2, atol=1e-9)
    np.testing.assert_allclose(traj[:, 2], -2.0 + 0.5 * fy / 8.0 * t**2, atol=1e-9)


def write_params_for(tmp_path: Path) -> dict[str, Path]:
    from cotransport_sim.launch import write_params

    return write_params(load_scenario(DEFAULT_CONFIG), tmp_path / "run", "lockstep", 1.0)


def test_agent_node_rejects_bad_parameters(processes, tmp_path):
    from cotransport_agent.params import to_parameters

    cfg = load_scenario(DEFAULT_CONFIG).agent_configs()["follower_1"]
    path = tmp_path / "f1.yaml"

    def run_with(**changes) -> str:
        params = {**to_parameters(cfg), **changes}
        path.write_text(yaml.safe_dump({f"/follower_1/{AGENT_NODE}": {"ros__parameters": params}}))
        args = ["--ros-args", "-r", "__ns:=/follower_1", "--params-file", str(path)]
        proc = processes.start(["-m", "cotransport_agent.node", *args])
        assert wait_exit(proc, 30) == 2
        return proc.stderr.read()

    err = run_with(attachments=[0.1, 0.2, 0.1, 0.2])
    assert "parameter error: attachments: the two attachment points coincide" in err
    # an integer where a double belongs is named too
    assert "parameter error: load.mass: must be of type double" in run_with(**{"load.mass": 20})
    # a mistyped parameter, in the params file or on the command line, is named, not ignored
    assert "parameter error: follower.k_aa: unknown parameter" in run_with(**{"follower.k_aa": 1.0})
    # a value outside the descriptor's range (the schema's bound) is named with the range
    assert "parameter error: follower.c1: must be >= 0" in run_with(**{"follower.c1": -1.0})
    err = run_with(**{"follower.trust.tau_max": 1.5})
    assert "parameter error: follower.trust.tau_max: must be in [0, 1]" in err
    path.write_text(
        yaml.safe_dump({f"/follower_1/{AGENT_NODE}": {"ros__parameters": to_parameters(cfg)}})
    )
    args = [
        "--ros-args",
        "-r",
        "__ns:=/follower_1",
        "--params-file",
        str(path),
        "-p",
        "follower.k_aa:=1.0",
    ]
    proc = processes.start(["-m", "cotransport_agent.node", *args])
    assert wait_exit(proc, 30) == 2
    err = proc.stderr.read().strip().splitlines()
    assert err == ["parameter error: follower.k_aa: unknown parameter (a typo?)"]
    # the simulator too
    files = write_params_for(tmp_path)
    proc = processes.start(
        ["-m", "cotransport_sim.sim_node", "--ros-args", "--params-file", str(files[SIM_NODE]),
         "-p", "duraton_s:=3.0"]
    )  # fmt: skip
    assert wait_exit(proc, 30) == 2
    assert "parameter error: duraton_s: unknown parameter" in proc.stderr.read()
    # outside an agent namespace
    proc = processes.start(["-m", "cotransport_agent.node"])
    assert wait_exit(proc, 30) == 2
    assert "parameter error: namespace:" in proc.stderr.read()


def test_a_remapped_agent_topic_is_a_warning_and_the_graph_shows_it(processes, probe, tmp_path):
    """A remap of an agent's topic is allowed (ROS tools rely on remaps), with a warning that
    the simulator uses the contract's name; the no-communication rule is the graph's."""
    files = write_params_for(tmp_path)
    args = ["-m", "cotransport_agent.node", "--ros-args", "-r", "__ns:=/follower_1",
            "-r", "odom:=/elsewhere/odom", "--params-file", str(files["follower_1"])]  # fmt: skip
    agent = processes.start(args)
    node = probe.node

    def subscribed() -> set[str]:
        if (AGENT_NODE, "/follower_1") not in probe.nodes():
            return set()
        return {
            t for t, _ in node.get_subscriber_names_and_types_by_node(AGENT_NODE, "/follower_1")
        }

    assert probe.until(lambda: "/elsewhere/odom" in subscribed(), 30), subscribed()
    assert odom_topic("follower_1") not in subscribed()
    assert agent.poll() is None
    # ros2 param describe: the schema's bounds are the descriptors' ranges
    client = node.create_client(DescribeParameters, f"/follower_1/{AGENT_NODE}/describe_parameters")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(
        DescribeParameters.Request(
            names=["follower.c1", "follower.trust.tau_max", "lasers.0.beams"]
        )
    )
    assert probe.until(future.done, 10)
    c1, tau, beams = future.result().descriptors
    assert (c1.floating_point_range[0].from_value, c1.floating_point_range[0].to_value) == (
        0.0,
        math.inf,
    )
    assert (tau.floating_point_range[0].from_value, tau.floating_point_range[0].to_value) == (0, 1)
    assert (beams.integer_range[0].from_value, beams.integer_range[0].to_value) == (1, 4096)
    assert not c1.read_only and not c1.integer_range  # a gain: settable while it runs
    assert c1.description.endswith("applied at its next control step.")
    # use_sim_time is fixed: its /clock subscription tells the agent the simulator lives
    setter = node.create_client(SetParameters, f"/follower_1/{AGENT_NODE}/set_parameters")
    assert setter.wait_for_service(timeout_sec=10)
    off = ParameterMsg(name="use_sim_time")
    off.value.type, off.value.bool_value = ParameterType.PARAMETER_BOOL, False
    future = setter.call_async(SetParameters.Request(parameters=[off]))
    assert probe.until(future.done, 10)
    (result,) = future.result().results
    assert not result.successful and "read-only parameter: use_sim_time" in result.reason
    clock_readers = node.get_subscriptions_info_by_topic(CLOCK_TOPIC)
    assert [(r.node_name, r.node_namespace) for r in clock_readers].count(
        (AGENT_NODE, "/follower_1")
    ) == 1
    agent.send_signal(signal.SIGINT)
    assert wait_exit(agent, 10) == 0
    err = agent.stderr.read()
    assert "odom is remapped to /elsewhere/odom; the simulator uses /follower_1/odom" in err


def test_the_launcher_shows_the_simulators_steps_as_a_progress_bar(processes, tmp_path):
    """``--progress on``: a tqdm bar of the simulator's steps (it keeps them in
    ``<out>/.progress``), complete at the end, and the file is gone afterwards."""
    proc = processes.start(launch_args(tmp_path, "--duration", "1", "--progress", "on"))
    assert wait_exit(proc, 60) == 0
    err = proc.stderr.read()
    assert "launch: 100%" in err and "100/100" in err, err
    assert not list(tmp_path.glob(".progress*"))
