"""The ROS 2 system with real processes: the launcher, the simulator node, the agent nodes.

Every test here runs in this session's own ROS domain with localhost discovery (conftest.py)
and stops every process it started (the ``processes`` fixture). A test that must see a run
from an outside node launches it held at t = 0 (``--start-paused``) and lets it go once its
probe has matched what it reads (``Probe.resume_when_matched``): DDS discovery runs in wall
time, the lockstep loop in simulated time, and a test judges by the messages' stamps, so it
holds however fast or slow the loop runs.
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
from tests.extras import need
from tests.ros_harness import Output, Probe, agent_pids, claim_domain_id, cmdline, wait_until

rclpy = need("ros", "rclpy")
pytestmark = pytest.mark.ros

from geometry_msgs.msg import WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, SetParameters  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from cotransport_msgs_py.convert import (  # noqa: E402
    odometry_to_load_state,
    time_ns,
    wrench_to_msg,
)
from cotransport_msgs_py.qos import CLOCK_QOS, LOCKSTEP_QOS, command_qos  # noqa: E402
from cotransport_msgs_py.step_cdr import read_odometry  # noqa: E402
from cotransport_msgs_py.types import Wrench  # noqa: E402

AGENTS = load_scenario(DEFAULT_CONFIG).agent_names()


def launch_args(out: Path, *extra: str) -> list[str]:
    return ["-m", "cotransport_sim.launch", "--out", str(out), "--no-report", "--quiet", *extra]


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


def wait_exit(proc, timeout_s: float = 120.0) -> int:
    """The exit code; the test fails if the process runs on for ``timeout_s`` (a guard
    against a hang, not a claim about how long it takes)."""
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        tail = "".join(proc.stderr.lines[-20:]) if isinstance(proc.stderr, Output) else ""
        pytest.fail(f"process did not exit within {timeout_s} s; its last stderr lines:\n{tail}")
    return proc.returncode


def agent_graph(probe: Probe, agent: str, ns: str = "") -> tuple[set[str], set[str]]:
    """(topics ``agent``'s node subscribes to, topics it publishes), as the probe's graph
    shows them now (empty while its node is not discovered)."""
    node, where = probe.node, f"{ns}/{agent}"
    if (AGENT_NODE, where) not in probe.nodes():
        return set(), set()
    subs = {t for t, _ in node.get_subscriber_names_and_types_by_node(AGENT_NODE, where)}
    pubs = {t for t, _ in node.get_publisher_names_and_types_by_node(AGENT_NODE, where)}
    return subs, pubs


def team_discovered(probe: Probe, ns: str = "") -> bool:
    """Every agent's node in the graph with its odom and /clock subscriptions and its wrench
    publisher, and the simulator's node."""
    if (SIM_NODE, ns or "/") not in probe.nodes():
        return False
    for a in AGENTS:
        subs, pubs = agent_graph(probe, a, ns)
        if not ({in_namespace(ns or "/", odom_topic(a)), CLOCK_TOPIC} <= subs):
            return False
        if in_namespace(ns or "/", wrench_topic(a)) not in pubs:
            return False
    return True


def read_trajectory(path: Path) -> np.ndarray:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    return np.array([[float(v) for v in r[:7]] for r in rows[1:]])


# -- the ROS graph proves the no-communication rule --------------------------------------------
def test_graph_shows_no_agent_talks_to_another_and_sigint_stops_everything(
    processes, probe, tmp_path
):
    launcher = processes.start(launch_args(tmp_path, "--duration", "120", "--start-paused"))
    assert probe.until(lambda: team_discovered(probe), 90), probe.nodes()
    probe.resume_when_matched()
    assert probe.until(lambda: probe.clock_ns > 200_000_000, 90), "the run did not go on"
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
    pids = {a: agent_pids(processes.running(), a) for a in AGENTS}
    assert all(len(v) == 1 for v in pids.values()), pids
    assert len({p for v in pids.values() for p in v}) == len(AGENTS)

    launcher.send_signal(signal.SIGINT)
    code = wait_exit(launcher)
    assert code == 128 + signal.SIGINT, launcher.stderr.read()
    assert processes.running() == []  # the launcher stopped every node before it exited
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "aborted" and m["status_reason"] == "interrupted"
    assert 0.2 < m["sim_time_s"] < 120
    assert (tmp_path / "trajectory.csv").exists()


# -- lockstep over ROS == in-process ------------------------------------------------------------
@pytest.mark.parametrize("spawn", ["fork", "exec"])
def test_lockstep_over_ros_matches_the_in_process_run(processes, tmp_path, spawn):
    """The nodes forked from the launcher (the default) or executed afresh: the same run, bit
    for bit, as the in-process one (5 s forked; 2 s executed), each node in a process of its
    own whose pid the launcher logged."""
    duration = 5.0 if spawn == "fork" else 2.0
    args = launch_args(tmp_path, "--duration", f"{duration:g}", "--mode", "lockstep")
    proc = processes.start([*args, "--spawn", spawn])
    assert wait_exit(proc, 90) == 0, proc.stderr.read()
    pids = {p.stem: int(p.read_text()) for p in (tmp_path / "logs").glob("*.pid")}
    assert set(pids) == {SIM_NODE, *AGENTS} and len(set(pids.values())) == len(pids)
    assert proc.pid not in pids.values()
    ros = read_trajectory(tmp_path / "trajectory.csv")
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=duration)
    local = np.column_stack([rec.t, rec.states])
    assert ros.shape == local.shape == (round(duration * 100), 7)
    np.testing.assert_array_equal(ros, local)  # bit for bit (trajectory.csv keeps every digit)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["mode"] == "lockstep" and m["status"] == "completed"
    assert all(a["missed_commands"] == a["late_commands"] == 0 for a in m["agents"].values())
    # the diagnostics came back over DDS too: trust and the first intervention match
    assert m["first_intervention_s"] == rec.first_intervention_s
    for name, tr in rec.agents.items():
        if tr.role == "follower":
            assert m["agents"][name]["min_trust"] == pytest.approx(min(tr.trust))


@pytest.mark.timeout(900)
def test_a_first_run_with_no_compiled_kernels_misses_no_lockstep_step(processes, tmp_path):
    """A machine's first run (here an empty ``NUMBA_CACHE_DIR``) compiles every numba kernel,
    for seconds: the launcher compiles them once before it starts the nodes, so that no agent
    answers a lockstep step late, and the run equals the in-process one."""
    out = tmp_path / "run"
    cache = {"NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    proc = processes.start(launch_args(out, "--duration", "1", "--mode", "lockstep"), env=cache)
    assert wait_exit(proc, 800) == 0, proc.stderr.read()
    assert any((tmp_path / "numba-cache").rglob("*.nbi")), "nothing was compiled into the cache"
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed"
    for name, a in m["agents"].items():
        assert a["missed_commands"] == 0 and a["late_commands"] == 0, (name, a)
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=1.0)
    np.testing.assert_array_equal(
        read_trajectory(out / "trajectory.csv"), np.column_stack([rec.t, rec.states])
    )


def test_a_signal_while_the_launcher_compiles_stops_it_without_waiting_for_the_compile(
    processes, tmp_path
):
    """SIGINT while the launcher compiles the kernels (a first run, 20 s or more on 2 cores):
    it exits with 130 before the compile is done (the note that the compile writes when it
    ends is not there, and the launcher never says it compiled), starts no node, and leaves
    ``status: aborted`` outputs."""
    out, cache = tmp_path / "run", tmp_path / "numba-cache"
    args = ["-m", "cotransport_sim.launch", "--out", str(out), "--no-report", "--duration", "1"]
    proc = processes.start(args, env={"NUMBA_CACHE_DIR": str(cache)})
    assert proc.stderr.wait_for("compiling the kernels", 120), proc.stderr.read()
    proc.send_signal(signal.SIGINT)
    assert wait_exit(proc) == 128 + signal.SIGINT
    err = proc.stderr.read()
    assert "Traceback" not in err, err
    assert "compiled the kernels in" not in err
    assert not (cache / "cotransport-kernels.json").exists()  # written when the compile ends
    assert not (out / "logs" / "cotransport_sim.log").exists()  # no node was started
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "aborted" and m["steps"] == 0


def test_the_team_runs_under_a_namespace_with_the_same_result(processes, probe, tmp_path):
    """``--namespace /team_a``: every node and contract topic moves under /team_a, /clock and
    /diagnostics stay global, the graph still shows no agent talking to another, and the
    lockstep run equals the in-process one."""
    ns = "/team_a"
    # held at t = 0 (--start-paused) while the graph is read, then let go: the same run
    args = launch_args(tmp_path, "--duration", "3", "--namespace", ns, "--start-paused")
    launcher = processes.start(args)
    assert probe.until(lambda: team_discovered(probe, ns), 90), (probe.nodes(), launcher.poll())
    assert probe.until(lambda: 0 in probe.clocks, 60), "the simulator did not hold at t = 0"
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
    assert probe.trigger("resume", ns).success
    assert wait_exit(launcher) == 0, launcher.stderr.read()
    assert "%|" not in launcher.stderr.read()  # no progress bar: stderr is not a terminal
    ros = read_trajectory(tmp_path / "trajectory.csv")
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=3.0)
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


def inject_each_step(probe, publish, limit: int | None = None) -> tuple[set[int], object]:
    """Call ``publish(t_ns, clock)`` from the probe once for each new simulation time after 0
    (for the first ``limit`` of them): an outside node injecting messages stamped from /clock.
    Returns the set of times sent to, filled as the run goes, and the probe's /clock
    subscription that drives it (for :meth:`Probe.resume_when_matched`). An injection that
    answers its step with zero when it comes before the agent's own (a NaN wrench, a malformed
    scan) takes that agent's help away: ``limit`` keeps that to a few steps, so that the run
    stays safe however the race goes."""
    sent: set[int] = set()

    def on_clock(msg: Clock) -> None:
        t = time_ns(msg.clock)
        if t > 0 and t not in sent and (limit is None or len(sent) < limit):
            sent.add(t)
            publish(t, msg.clock)

    return sent, probe.node.create_subscription(Clock, CLOCK_TOPIC, on_clock, CLOCK_QOS)


def completed_lockstep_metrics(
    processes, probe, out: Path, duration_s: float, subscriptions=(), publishers=()
) -> dict:
    """Launch a lockstep run of ``duration_s`` into ``out`` held at t = 0, let it go once the
    probe's ``subscriptions`` and ``publishers`` are matched, check that it completed, and
    return its metrics."""
    args = launch_args(out, "--duration", f"{duration_s:g}", "--mode", "lockstep")
    proc = processes.start([*args, "--start-paused"])
    probe.resume_when_matched(subscriptions, publishers)
    assert probe.until(lambda: proc.poll() is not None, 120), "the launch did not finish"
    assert proc.returncode == 0, proc.stderr.read()
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed"
    return m


def test_nan_wrenches_from_an_outside_node_are_rejected_and_counted(processes, probe, tmp_path):
    """An outside node publishes NaN wrenches on /follower_1/wrench, stamped from /clock,
    during a lockstep launch: the run completes with a finite trajectory, and the simulator
    counts every one of the rejected commands (one that comes before the agent's own answers
    its step with zero: ``inject_each_step``'s limit). The injector keeps all it sent (a
    keep-last writer may drop a sample before the simulator has acknowledged it)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    pub = probe.node.create_publisher(WrenchStamped, wrench_topic("follower_1"), qos)
    sent, clock = inject_each_step(
        probe, lambda t, clock: pub.publish(wrench_to_msg(Wrench(math.nan, 0, math.nan, t))), 40
    )
    m = completed_lockstep_metrics(processes, probe, tmp_path, 2.0, [clock], [pub])
    assert len(sent) == 40  # the probe saw every step from the first
    assert m["agents"]["follower_1"]["rejected_commands"] == len(sent)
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

    sent, clock = inject_each_step(probe, malformed, 40)
    m = completed_lockstep_metrics(processes, probe, tmp_path, 2.0, [clock], pubs)
    assert len(sent) == 40
    for a, what in (("follower_1", "a scan of 7 beams"), ("follower_2", "a malformed LaserScan")):
        assert 0 < m["agents"][a]["rejected_inputs"] <= len(sent)
        assert f"rejected {what}" in (tmp_path / "logs" / f"{a}.log").read_text()
    assert m["agents"]["follower_3"]["rejected_inputs"] == 0
    assert np.all(np.isfinite(read_trajectory(tmp_path / "trajectory.csv")))


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_reliable_subscriber_gets_the_sensors_in_both_modes(processes, probe, tmp_path, mode):
    """REP-2003: the simulator publishes sensor data reliable, so a reliable subscriber (RViz's
    default, most tools) receives odom, scan and /load/odom in realtime mode as in lockstep
    (a reliable reader never matches a best-effort writer). Matched before the run goes, it
    gets the stream from t = 0 to the last step, in order; keep-last 10 without back-pressure,
    a reader slower than the loop may lose some in between (the lockstep loop waits for its
    agents, not for a tool)."""
    from sensor_msgs.msg import LaserScan

    got: dict[str, list[int]] = {"odom": [], "scan": [], "truth": []}

    def count(key):
        return lambda msg: got[key].append(time_ns(msg.header.stamp))

    node = probe.node
    subs = [
        node.create_subscription(Odometry, odom_topic("follower_1"), count("odom"), LOCKSTEP_QOS),
        node.create_subscription(LaserScan, "/follower_1/scan", count("scan"), LOCKSTEP_QOS),
        node.create_subscription(Odometry, LOAD_ODOM_TOPIC, count("truth"), LOCKSTEP_QOS),
    ]
    duration_s = 2
    args = launch_args(tmp_path, "--duration", str(duration_s), "--mode", mode, "--start-paused")
    proc = processes.start(args)
    probe.resume_when_matched(subs)
    end, period = duration_s * 1_000_000_000, 10_000_000
    last = {"odom": end - period, "scan": end - period, "truth": end}  # the end has no sensors
    # each stream's last message: topics are not ordered among themselves (the truth of the
    # last step can be taken before the sensors of the step before it)
    assert probe.until(lambda: all(last[k] in got[k] for k in got), 120), {
        k: v[-3:] for k, v in got.items()
    }
    assert wait_exit(proc) == 0, proc.stderr.read()
    for key, stamps in got.items():
        assert stamps[0] == 0 and stamps[-1] == last[key], (key, stamps[:3], stamps[-3:])
        assert all(t % period == 0 for t in stamps), key
        assert stamps == sorted(stamps) and len(stamps) >= 20, (key, len(stamps))
    assert len(set(got["odom"])) == len(got["odom"])  # no step twice


def test_a_wrench_in_the_wrong_frame_is_rejected_and_counted(processes, probe, tmp_path):
    """Wrenches are stamped ``load_aligned`` (world axes, torque about the COM); one stamped
    ``world`` (torque about the world origin, by the convention) is refused and counted, and
    the agent's own answer is taken: the trajectory is the undisturbed one."""
    pub = probe.node.create_publisher(WrenchStamped, wrench_topic("follower_2"), LOCKSTEP_QOS)
    sent, clock = inject_each_step(
        probe, lambda t, clock: pub.publish(wrench_to_msg(Wrench(50, 0, 0, t), frame_id="world"))
    )
    m = completed_lockstep_metrics(processes, probe, tmp_path, 2.0, [clock], [pub])
    assert 0 < m["agents"]["follower_2"]["rejected_commands"] <= len(sent)
    # refused loudly: logged once for this cause, with the frame it expected
    log = (tmp_path / "logs" / f"{SIM_NODE}.log").read_text()
    assert log.count("follower_2: command rejected") == 1, log
    assert "frame_id 'world'; expected 'load_aligned'" in log and "cause: frame" in log
    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=2.0)
    np.testing.assert_array_equal(
        read_trajectory(tmp_path / "trajectory.csv"), np.column_stack([rec.t, rec.states])
    )


def test_each_agent_summarises_its_safety_on_the_diagnostics_bus_in_windows_of_every_step(
    processes, probe, tmp_path
):
    """``/diagnostics`` (the bus rqt_robot_monitor and Foxglove read) carries, from each agent's
    wall-clock timer (about once a second), one status named ``<agent>/controller: safety``
    with plain values: a window of the agent's steps, stamped with the newest. Judged by the
    stamps, the windows cover every step once: the windows up to one stamped t hold
    t / period + 1 steps. The run is held after 20 steps until every agent has sent a window
    with steps, and after 30 until their windows cover all 30, so that there are two however
    fast the loop runs; it starts once every agent's
    participant has matched the probe's reader (one publisher matched is not all of them)."""
    from diagnostic_msgs.msg import DiagnosticArray

    seen: dict[str, list[tuple[int, dict[str, str]]]] = {}

    def on_bus(msg: DiagnosticArray) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            seen.setdefault(st.name, []).append((time_ns(msg.header.stamp), values))

    bus = probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_bus, 100)
    args = launch_args(tmp_path, "--duration", "2", "--mode", "lockstep", "--start-paused")
    proc = processes.start(args)
    # every agent writes to the bus: each must have matched the probe's reader before the first
    # window with steps, which comes once, about a second after those steps (CI lost one)
    probe.wait_matched([bus], writers=[f"/{a}/{AGENT_NODE}" for a in AGENTS])
    probe.step(20)
    names = {f"{a}/controller: safety" for a in AGENTS}

    def a_window_with_steps_from_each() -> bool:
        return all(any(int(v["steps"]) > 0 for _, v in seen.get(n, ())) for n in names)

    assert probe.until(a_window_with_steps_from_each, 30), {n: seen.get(n, [])[-1:] for n in names}
    # ten steps more, held again until each agent's windows cover all 30: a second window from
    # each whatever the speed (the rest of the run may take less than one timer period)
    probe.step(10)

    def covered(count: int) -> bool:
        return all(sum(int(v["steps"]) for _, v in seen.get(n, ())) >= count for n in names)

    assert probe.until(lambda: covered(30), 30), {n: seen.get(n, [])[-2:] for n in names}
    assert probe.trigger("resume").success
    assert probe.until(lambda: proc.poll() is not None, 120), "the run did not finish"
    assert proc.returncode == 0, proc.stderr.read()
    agents = {n: v for n, v in seen.items() if not n.startswith(f"{SIM_NODE}: ")}  # its own
    assert set(agents) == names, set(seen)
    period = 10_000_000
    for name, items in agents.items():
        steps = 0
        for stamp, values in items:
            if int(values["steps"]) > 0:
                steps += int(values["steps"])
                assert stamp == (steps - 1) * period, (name, stamp, steps)
        assert steps >= 30, (name, steps)
        busy = [v for _, v in items if int(v["steps"]) > 0]
        assert all(float(v["psi"]) > 0 for v in busy if v["psi"]), name
    followers = [f"{a}/controller: safety" for a in AGENTS if a != "leader"]
    assert any(v["min_h_d"] for name in followers for _, v in agents[name])


def test_without_tf2_msgs_the_simulator_says_once_that_it_publishes_no_tf(processes, tmp_path):
    """The pip wheels have no tf2_msgs: the simulator says so once at start-up and runs as
    usual (where tf2_msgs exists, the next test checks /tf itself)."""
    from cotransport_msgs_py.convert import tf_message_type

    if tf_message_type() is not None:
        pytest.skip("tf2_msgs is installed: test_tf_is_published_where_tf2_msgs_exists runs")
    proc = processes.start(launch_args(tmp_path, "--duration", "0.3", "--mode", "lockstep"))
    assert wait_exit(proc) == 0, proc.stderr.read()
    log = (tmp_path / "logs" / f"{SIM_NODE}.log").read_text()
    assert log.count("tf2_msgs is not installed") == 1
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "completed"


@pytest.mark.system_ros
def test_tf_is_published_where_tf2_msgs_exists(processes, probe, tmp_path):
    """With tf2_msgs (a system install) the simulator broadcasts /tf (world -> load, world ->
    load_aligned) every step and says nothing of its absence."""
    from cotransport_msgs_py.convert import tf_message_type

    tf_type = tf_message_type()
    if tf_type is None:
        pytest.skip("tf2_msgs is not installed: the pip ROS wheels have none (a system ROS 2 "
                    "install or the Docker image runs this test)")  # fmt: skip
    frames: dict[str, set[int]] = {}

    def on_tf(msg) -> None:
        for t in msg.transforms:
            frames.setdefault(t.child_frame_id, set()).add(time_ns(t.header.stamp))

    sub = probe.node.create_subscription(tf_type, "/tf", on_tf, 100)
    args = launch_args(tmp_path, "--duration", "0.5", "--mode", "lockstep", "--start-paused")
    proc = processes.start(args)
    probe.resume_when_matched([sub])
    assert wait_exit(proc) == 0, proc.stderr.read()
    every = set(range(0, 500_000_000, 10_000_000))  # each step's, with its sensors
    assert probe.until(lambda: every <= frames.get("load", set()), 30), sorted(frames)
    assert every <= frames["load_aligned"]
    log = (tmp_path / "logs" / f"{SIM_NODE}.log").read_text()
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


def test_rviz_scene_markers_come_every_0_2_s_of_simulation_with_the_load_where_the_truth_is(
    processes, probe, tmp_path
):
    """/scene_markers (RViz, reliable) during a lockstep run: one MarkerArray every 0.2 s of
    simulation time from t = 0 to the last step (the scene is built only while a subscriber is
    matched: the run is held until the probe is), the load outline placed at the ground-truth
    pose of the same stamp (/load/odom)."""
    from visualization_msgs.msg import MarkerArray

    scenes, truth = {}, {}

    def on_scene(msg: MarkerArray) -> None:
        load = next(m for m in msg.markers if m.ns == "load")
        scenes[time_ns(load.header.stamp)] = np.array([(p.x, p.y) for p in load.points])

    def on_truth(data: bytes) -> None:  # raw, read cheaply: the probe keeps up with the loop
        fields = read_odometry(data)
        truth[fields.stamp_ns] = fields.load_state()

    subs = [
        probe.node.create_subscription(MarkerArray, "/scene_markers", on_scene, 10),
        probe.node.create_subscription(Odometry, LOAD_ODOM_TOPIC, on_truth, 400, raw=True),
    ]
    proc = processes.start(launch_args(tmp_path, "--duration", "3", "--start-paused"))
    probe.resume_when_matched(subs)
    last = 2_800_000_000
    assert probe.until(lambda: last in scenes and 3_000_000_000 in truth, 120), sorted(scenes)
    assert wait_exit(proc) == 0, proc.stderr.read()
    stamps = sorted(scenes)
    assert stamps == list(range(0, last + 1, 200_000_000))
    outline = np.array(load_scenario(DEFAULT_CONFIG).load.vertices())
    # the truth at every step is more than a slow reader may keep up with (keep-last 10):
    # compared where it came, from t = 0 on
    seen = [stamp for stamp in stamps if stamp in truth]
    assert seen[:1] == [0], sorted(truth)[:3]
    for stamp in seen:
        pts, s = scenes[stamp], truth[stamp]
        c, si = math.cos(s.theta), math.sin(s.theta)
        want = outline @ np.array([[c, -si], [si, c]]).T + [s.x, s.y]
        np.testing.assert_allclose(pts[:-1], want, atol=1e-9)


# -- realtime -----------------------------------------------------------------------------------
def test_realtime_runs_the_default_scenario_paced_by_the_wall_clock_with_a_report(
    processes, tmp_path
):
    """Realtime, 3 s (before the first obstacle: the next test passes it): every step taken,
    report.png drawn, the loop closed, and no faster than the wall clock."""
    args = ["-m", "cotransport_sim.launch", "--out", str(tmp_path), "--quiet"]
    proc = processes.start([*args, "--duration", "3", "--mode", "realtime"])
    assert wait_exit(proc) == 0, proc.stderr.read()
    assert (tmp_path / "report.png").stat().st_size > 10_000
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["mode"] == "realtime" and m["status"] == "completed" and m["steps"] == 300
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
    assert wait_exit(proc) == 0, proc.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["mode"] == "realtime" and m["status"] == "completed"
    assert m["collisions"] == 0 and m["min_clearance_m"] > 0.0
    assert m["force_within_bound"] is True
    assert m["speed_violation_s"] < 1.0 and m["omega_violation_s"] < 1.0


# -- supervision --------------------------------------------------------------------------------
def test_a_crashed_agent_ends_the_run_with_a_message(processes, probe, tmp_path):
    launcher = processes.start(launch_args(tmp_path, "--duration", "120"))
    assert probe.until(lambda: probe.clock_ns > 200_000_000, 40), "the run did not start"
    victim = agent_pids(processes.running(), "follower_2")
    assert len(victim) == 1
    os.kill(victim[0], signal.SIGKILL)
    code = wait_exit(launcher)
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
    after ``sim.lost_after_missed_steps`` timed-out steps: 3 of 1 s.) Killed while the run is
    held after 10 steps, so that it is mid-run however fast the loop goes."""
    sets = ["--set", "sim.lockstep_timeout_s=1", "--set", "sim.lost_after_missed_steps=3"]
    launcher = processes.start(
        launch_args(tmp_path, "--duration", "2", "--on-agent-exit", "continue", "--start-paused",
                    *sets)
    )  # fmt: skip
    probe.wait_matched()
    killed_at = probe.step(10)
    (victim,) = agent_pids(processes.running(), "follower_2")
    os.kill(victim, signal.SIGKILL)
    assert probe.trigger("resume").success
    code = wait_exit(launcher)
    err = launcher.stderr.read()
    assert code == 0, err
    assert "agent follower_2 exited with code -9; the run goes on" in err
    assert processes.running() == []
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["steps"] == 200
    (lost,) = m["lost_agents"]
    assert lost["agent"] == "follower_2" and killed_at * 1e-9 <= lost["t_s"] < 2.0
    forces = [r for r in csv.DictReader((tmp_path / "trajectory.csv").open())]
    after = [r for r in forces if float(r["t"]) > lost["t_s"] + 0.05]
    assert after and all(float(r["Fx_follower_2"]) == 0.0 for r in after)


def test_a_wedged_agent_is_declared_lost_after_missed_steps(processes, probe, tmp_path):
    """An agent that is alive but never answers (SIGSTOP) is lost after
    ``sim.lost_after_missed_steps`` timed-out steps (exactly those are missed); with
    ``continue`` the run then completes without it. Stopped while the run is held after 10
    steps, so that it is mid-run however fast the loop goes."""
    sets = ["--set", "sim.lockstep_timeout_s=0.5", "--set", "sim.lost_after_missed_steps=3"]
    sets += ["--set", "sim.liveliness_lease_s=0"]  # the missed steps, not the lease, decide
    launcher = processes.start(
        launch_args(tmp_path, "--duration", "2", "--on-agent-exit", "continue", "--start-paused",
                    *sets)
    )  # fmt: skip
    probe.wait_matched()
    stopped_at = probe.step(10)
    (victim,) = agent_pids(processes.running(), "follower_3")
    os.kill(victim, signal.SIGSTOP)
    try:
        assert probe.trigger("resume").success
        code = wait_exit(launcher)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(victim, signal.SIGCONT)
    assert code == 0, launcher.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["steps"] == 200
    (lost,) = m["lost_agents"]
    assert lost["agent"] == "follower_3" and "3 steps in a row" in lost["reason"]
    # its third missed step: the step after the hold, or the one after that if it had answered
    # the step it was stopped at
    assert lost["t_s"] in (
        pytest.approx(stopped_at * 1e-9 + 0.02),
        pytest.approx(stopped_at * 1e-9 + 0.03),
    )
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
    one's, so the lease is off here: tests/test_ros_user.py has it.) Stopped while the run is
    held after 10 steps, so that it is mid-run however fast the loop goes."""
    timeout = ["--set", "sim.lockstep_timeout_s=10", "--set", "sim.liveliness_lease_s=0"]
    launcher = processes.start(
        launch_args(tmp_path, "--duration", "2", "--mode", "lockstep", "--start-paused", *timeout)
    )
    probe.wait_matched()
    probe.step(10)
    (victim,) = agent_pids(processes.running(), "follower_2")
    os.kill(victim, signal.SIGSTOP)
    try:
        assert probe.trigger("resume").success
        time.sleep(4.0)  # the stall under test (tests/test_waits.py allows it)
    finally:
        os.kill(victim, signal.SIGCONT)
    assert wait_exit(launcher) == 0, launcher.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["steps"] == 200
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
    for a in agents:
        assert wait_exit(a) == 0
        assert "the simulator is gone; exiting" in a.stderr.read()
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
        written = wait_until(
            lambda out=out, proc=proc: (out / "metrics.json").exists() or proc.poll() is not None,
            120,
            0.001,
        )
        assert written, "the run did not finish"
        while proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            time.sleep(0.0005)  # the burst's pace (tests/test_waits.py allows it)
        assert proc.returncode in (0, 128 + signal.SIGTERM), proc.stderr.read()
        assert "Traceback" not in proc.stderr.read()


def catches_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a handler for SIGTERM (its SigCgt mask in /proc): the
    launcher installs its stop handlers before anything else it imports; Python itself catches
    SIGINT from its start-up on, SIGTERM not."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    for line in status.splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    return False


def test_signals_at_random_moments_stop_everything_and_leave_complete_outputs(processes, tmp_path):
    """SIGINT or SIGTERM to the launcher at 12 random moments of a short run, one in each
    twelfth of its first 8 s (while it loads, starts the nodes, runs, writes its outputs, or
    after): every child is stopped (the launcher's escalation to SIGKILL: tests/test_launch.py),
    no traceback, and the outputs are complete (status completed) or marked partial (status
    aborted), never half written."""
    rng = np.random.default_rng(2026)
    moments = (np.arange(12) + rng.uniform(0.0, 1.0, 12)) * (8.0 / 12)
    outcomes = set()
    for k, at in enumerate(moments):
        out = tmp_path / f"run{k}"
        sig = signal.SIGINT if k % 2 == 0 else signal.SIGTERM
        args = ["-m", "cotransport_sim.launch", "--out", str(out), "--quiet", "--duration", "1.5"]
        proc = processes.start(args)  # with report.png: signals may land while it is drawn
        due = time.monotonic() + float(at)  # the moment itself is what this test varies
        # not before the launcher's own code has taken the stop signals: one that lands while
        # the interpreter itself starts up is Python's (a KeyboardInterrupt in site or runpy)
        wait_until(lambda proc=proc: catches_sigterm(proc.pid) or proc.poll() is not None, 60)
        wait_until(
            lambda due=due, proc=proc: time.monotonic() >= due or proc.poll() is not None,
            at + 1,
            0.002,
        )
        if proc.poll() is None:
            proc.send_signal(sig)
        rc = wait_exit(proc)
        wait_until(lambda: not processes.running(), 30)
        assert processes.running() == [], f"children alive after {sig.name} at {at:.2f} s"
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
    assert probe.until(lambda: probe.clock_ns > 200_000_000, 60), "the run did not start"
    launcher.send_signal(signal.SIGTERM)
    assert wait_exit(launcher) == 128 + signal.SIGTERM
    assert processes.running() == []  # the launcher stopped every node before it exited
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
            assert there.until(lambda: there.clock_ns > 100_000_000, 60), "the run did not start"
            assert there.until(lambda: (SIM_NODE, "/") in there.nodes(), 30)
            # this session's domain, spun while the other one's clock goes on for 50 more
            # messages (a second of lockstep at least), sees nothing of it
            seen = len(there.clocks)

            def fifty_more_there() -> bool:
                there.executor.spin_once(timeout_sec=0.0)
                return len(there.clocks) >= seen + 50

            assert probe.until(fifty_more_there, 60)
            assert {n for n, _ in probe.nodes()} <= {"test_probe"}
            assert probe.clocks == []
            proc.send_signal(signal.SIGINT)
            assert wait_exit(proc) == 128 + signal.SIGINT
            there.close()
        finally:
            rclpy.shutdown(context=ctx)
    finally:
        lock.close()


def _proc_state(pid: int) -> str:
    """The kernel's state line and the signals of ``/proc/<pid>/status`` (for a failure
    message: what a process that outlived its launcher is doing)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return "gone"
    keep = ("State", "PPid", "SigBlk", "SigIgn", "SigCgt", "SigPnd", "ShdPnd")
    return "; ".join(line for line in lines if line.split(":")[0] in keep)


def test_no_node_outlives_a_killed_launcher(processes, probe, tmp_path):
    launcher = processes.start(launch_args(tmp_path, "--duration", "120"))
    assert probe.until(lambda: probe.clock_ns > 100_000_000, 40), "the run did not start"
    assert len(processes.running()) == 1 + 1 + len(AGENTS)
    launcher.send_signal(signal.SIGKILL)
    assert wait_exit(launcher) == -signal.SIGKILL
    wait_until(lambda: not processes.running(), 30)
    left = {pid: (cmdline(pid), _proc_state(pid)) for pid in processes.running()}
    assert left == {}  # each node got SIGTERM when its parent died (left: what and its state)


def test_realtime_reset_restarts_the_agents(processes, probe, tmp_path):
    truth = {}

    def on_truth(msg: Odometry) -> None:
        state, stamp = odometry_to_load_state(msg)
        truth[stamp] = state

    from cotransport_msgs_py.qos import SENSOR_QOS

    probe.node.create_subscription(Odometry, LOAD_ODOM_TOPIC, on_truth, SENSOR_QOS)
    launcher = processes.start(launch_args(tmp_path, "--duration", "120", "--mode", "realtime"))
    assert probe.until(lambda: probe.clock_ns > 1_500_000_000, 60), "the run did not start"
    assert probe.trigger("reset").success
    assert probe.until(lambda: probe.clock_ns < 500_000_000, 30)
    truth.clear()  # from here on, the run after the reset (its times start over at 0)
    assert probe.until(lambda: any(t >= 1_000_000_000 for t in truth), 30), sorted(truth)[-3:]
    # the team pushes again right after the reset (it would idle until t passed 1.5 s otherwise)
    early = [s for t, s in truth.items() if 400_000_000 <= t <= 1_000_000_000]
    assert early, sorted(truth)[:5]
    assert max(abs(s.vx) + abs(s.vy) for s in early) > 1e-3
    # paused, ~/step waits for the tick that takes the step, which must still run meanwhile
    assert probe.trigger("pause").success
    held = probe.settled()
    answer = probe.trigger("step")
    assert answer.success and answer.message.startswith("stepped to"), answer.message
    assert probe.until(lambda: probe.clock_ns == held + 10_000_000, 30), (held, probe.clock_ns)
    assert probe.held(held + 10_000_000)
    launcher.send_signal(signal.SIGINT)
    assert wait_exit(launcher) == 128 + signal.SIGINT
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


def test_one_agents_wrench_moves_the_load_as_the_physics_says(processes, probe, tmp_path):
    agent = FakeAgent(probe)
    sim = start_sim(processes, tmp_path, SOLO, start_paused=True)

    # held from the start: /clock at t = 0 and nothing of the run (no sensors) until a step
    assert probe.until(lambda: 0 in probe.clocks, 60), sim.stderr.read() if sim.poll() else ""
    assert probe.held(0) and agent.stamps == []
    # ~/step advances exactly one control step, and answers once it is taken (the sensors of
    # the new time are out, and answered)
    answer = probe.trigger("step")
    assert answer.success and answer.message == "stepped to t=0.010 s", answer.message
    assert probe.until(lambda: agent.stamps == [0, 10_000_000], 30), agent.stamps
    assert probe.held(10_000_000)
    answer = probe.trigger("step")
    assert answer.message == "stepped to t=0.020 s", answer.message
    assert probe.held(20_000_000) and agent.stamps == [0, 10_000_000, 20_000_000]
    # ~/resume runs on; ~/pause stops again
    assert probe.trigger("resume").success
    assert probe.until(lambda: probe.clock_ns >= 300_000_000, 60)
    answer = probe.trigger("pause")
    assert answer.success and answer.message.startswith("paused at t="), answer.message
    held = round(float(answer.message.split("t=")[1].split(" s")[0]) * 1e9)
    assert probe.held(held) and held < 3_000_000_000
    # ~/reset goes back to t = 0 and the initial pose
    assert probe.trigger("reset").success
    assert probe.until(lambda: probe.clock_ns == 0, 30)
    assert probe.until(lambda: 0 in agent.truth and agent.truth[0][0] == 1.0, 30)
    assert agent.truth[0][:3] == (1.0, -2.0, pytest.approx(0.3))
    agent.truth.clear()
    assert probe.trigger("resume").success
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
    # held, a silent agent is not timed out: time stays at 0 for longer than the timeout (the
    # /clock at 0 comes every 0.5 s), and no sensors go out before the resume
    assert probe.until(lambda: 0 in probe.clocks, 60)
    assert probe.held(0, clocks=3) and seen == []
    assert probe.trigger("resume").success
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
