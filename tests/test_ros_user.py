"""What a ROS user expects, over ROS with real processes: a follower tuned live with
``set_parameters``, the simulator's own ``/diagnostics``, a killed agent reported lost within
the liveliness lease, an agent switched off and on again, and a bag whose QoS metadata lets a
transient-local subscriber get ``/obstacles`` on replay.

Each probe is matched by discovery before what it must see happens: the run is launched held
at t = 0 (``--start-paused``) and let go by ``Probe.resume_when_matched``; what the test does
mid-run, it does with the run paused."""

from __future__ import annotations

import csv
import json
import os
import signal

import numpy as np
import pytest
import yaml

from cotransport_msgs_py.topics import AGENT_NODE, SIM_NODE, wrench_topic
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario
from tests.extras import need
from tests.ros_harness import Probe, agent_pids

rclpy = need("ros", "rclpy")
pytestmark = pytest.mark.ros

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from cotransport_msgs_py.convert import time_ns, wrench_to_msg  # noqa: E402
from cotransport_msgs_py.qos import LOCKSTEP_QOS  # noqa: E402
from cotransport_msgs_py.types import Wrench  # noqa: E402
from tests.test_ros_system import (  # noqa: E402
    AGENTS,
    inject_each_step,
    launch_args,
    read_trajectory,
    wait_exit,
)


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context, "user_probe")
    yield p
    p.close()


class Bus:
    """Every status on ``/diagnostics`` as ``(stamp, level, message, values)`` by name, in the
    order received (the stamp: the simulation time of the message)."""

    def __init__(self, probe: Probe) -> None:
        self.seen: dict[str, list[tuple[int, int, str, dict[str, str]]]] = {}
        self.sub = probe.node.create_subscription(DiagnosticArray, "/diagnostics", self._on, 100)

    def _on(self, msg: DiagnosticArray) -> None:
        stamp = time_ns(msg.header.stamp)
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            self.seen.setdefault(st.name, []).append((stamp, st.level[0], st.message, values))

    def last(self, name: str) -> dict[str, str]:
        return self.seen[name][-1][3]


# -- live parameters -------------------------------------------------------------------------------
class SwitchAt:
    """In-process reference of a set at ``at_ns``: the agent node's rule (``reconfigure`` if
    the controller has it, else a new controller from the factory)."""

    def __init__(self, cfg, new_cfg, at_ns: int) -> None:
        from cotransport_agent.controller import make_controller

        self.make = make_controller
        self.inner = make_controller(cfg)
        self.name, self.new, self.at = self.inner.name, new_cfg, at_ns

    def reset(self) -> None:
        self.inner.reset()

    def step(self, obs):
        if obs.stamp_ns == self.at:
            reconfigure = getattr(self.inner, "reconfigure", None)
            if callable(reconfigure):
                reconfigure(self.new)
            else:
                self.inner = self.make(self.new)
        return self.inner.step(obs)


def test_set_parameters_on_a_running_follower_changes_its_next_command(processes, probe, tmp_path):
    """The nodes by hand, the simulator paused (``~/step``): after step N's wrench, a gain of
    follower_1 is set over ``set_parameters``; its command of step N + 1 already uses it (the
    run equals, bit for bit, the in-process run with the change at N + 1, and differs from the
    one without). Out-of-range, strict-bound and read-only sets are refused with the reason. A
    shared ``/**`` params file and ``qos_overrides`` do not stop the agents."""
    from cotransport_agent.controller import make_controller
    from cotransport_sim.launch import write_params
    from cotransport_sim.run import run_scenario

    scenario = load_scenario(DEFAULT_CONFIG)
    files = write_params(scenario, tmp_path / "run", "lockstep", 0.3)
    shared = tmp_path / "shared.yaml"
    shared.write_text(
        yaml.safe_dump(
            {
                "/**": {"ros__parameters": {"use_sim_time": True, "someone_elses": 1}},
                "/follower_1/controller": {
                    "ros__parameters": {"qos_overrides": {"/clock": {"subscription": {"depth": 5}}}}
                },
            }
        )
    )
    out = tmp_path / "out"
    processes.start(
        ["-m", "cotransport_sim.sim_node", "--ros-args", "--params-file", str(files[SIM_NODE]),
         "-p", "start_paused:=true", "-p", f"out_dir:={out}", "-p", "report:=false"]
    )  # fmt: skip
    agents = {}
    for a in AGENTS:
        args = ["-m", "cotransport_agent.node", "--ros-args", "-r", f"__ns:=/{a}",
                "--params-file", str(files[a]), "--params-file", str(shared)]  # fmt: skip
        agents[a] = processes.start(args)
    seen: dict[int, tuple[float, float, float]] = {}

    def on_wrench(msg: WrenchStamped) -> None:
        w = msg.wrench
        seen[time_ns(msg.header.stamp)] = (w.force.x, w.force.y, w.torque.z)

    sub = probe.node.create_subscription(
        WrenchStamped, wrench_topic("follower_1"), on_wrench, LOCKSTEP_QOS
    )
    assert probe.until(lambda: sub.get_publisher_count() >= 1, 90), {
        a: p.poll() for a, p in agents.items()
    }
    assert all(p.poll() is None for p in agents.values())  # the shared file was fine
    # follower_1's writer has matched the probe's reader (not only the probe its writer): a
    # wrench of a lockstep step is published once, and a volatile reader not yet matched
    # misses it
    probe.wait_matched([sub], writers=[f"/follower_1/{AGENT_NODE}"])
    n = 10
    for k in range(1, n + 1):  # step N's wrench seen: the set comes after it, before N + 1
        assert probe.step() == k * 10_000_000
        assert probe.until(lambda k=k: k * 10_000_000 in seen, 30), sorted(seen)

    setter = f"/follower_1/{AGENT_NODE}/set_parameters"

    def set_one(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        (result,) = probe.call(SetParameters, setter, req).results
        return result

    r = set_one("follower.trust.tau_max", 1.5)
    assert not r.successful and "follower.trust.tau_max out of range" in r.reason, r.reason
    r = set_one("follower.c1", 0.0)
    assert not r.successful and r.reason == "follower.c1: Input should be greater than 0"
    r = set_one("attachments", [0.0, 0.0, 1.0, 1.0])
    assert not r.successful and "read-only parameter: attachments" in r.reason
    assert set_one("follower.k_a", 2.5).successful
    assert probe.trigger("resume").success
    assert probe.until(lambda: (out / "metrics.json").exists(), 120)

    cfgs = scenario.agent_configs()
    old = cfgs["follower_1"]
    new = old.model_copy(update={"follower": old.follower.model_copy(update={"k_a": 2.5})})
    at = (n + 1) * 10_000_000

    def switched(cfg):
        return SwitchAt(cfg, new, at) if cfg.name == "follower_1" else make_controller(cfg)

    want = run_scenario(scenario, duration_s=0.3, factory=switched)
    plain = run_scenario(scenario, duration_s=0.3)
    got = read_trajectory(out / "trajectory.csv")
    np.testing.assert_array_equal(got, np.column_stack([want.t, want.states]))
    f_new = np.array(want.agents["follower_1"].forces)
    f_old = np.array(plain.agents["follower_1"].forces)
    differ = np.flatnonzero(np.any(f_new != f_old, axis=1))
    assert differ.size and differ[0] == n + 1  # the step after the set, not before


# -- the simulator's diagnostics -------------------------------------------------------------------
def test_the_simulators_diagnostics_carry_its_health_agents_faults_and_verdict(
    processes, probe, tmp_path
):
    """``/diagnostics`` from the simulator (a wall-clock timer, about once a second, and once
    more at the end): its state (held paused at t = 0 first, then playing) with the real-time
    factor; per agent its missed, late and refused commands (by cause: wrong-frame wrenches
    injected here), lost and inactive; the faults (scan dropouts injected); the barrier
    verdict so far, which ends as metrics.json's. Levels as diagnostic_msgs: the refusing
    agent (in the window of its refusals) and the faults WARN. In realtime, so that the run
    lasts its 3 s of wall clock whatever the machine."""
    from cotransport_sim.safety import verdict

    bus = Bus(probe)
    pub = probe.node.create_publisher(WrenchStamped, wrench_topic("follower_2"), LOCKSTEP_QOS)
    sent, clock = inject_each_step(
        probe,
        lambda t, clock: pub.publish(wrench_to_msg(Wrench(5.0, 0, 0, t), frame_id="load")),
        40,
    )
    dropout = ["--set", "faults.scan_dropout_probability=0.05"]
    args = launch_args(tmp_path, "--duration", "3", "--mode", "realtime", "--start-paused")
    proc = processes.start([*args, *dropout])
    name = "cotransport_sim: simulation"
    probe.wait_matched([bus.sub, clock], [pub])
    assert probe.until(lambda: any(v["state"] == "paused" for *_, v in bus.seen.get(name, ())), 30)
    assert probe.trigger("resume").success
    assert probe.until(lambda: proc.poll() is not None, 120)
    assert proc.returncode == 0, proc.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    # the statuses of the end (state stopped) come last
    assert probe.until(lambda: bus.seen[name][-1][3]["state"] == "stopped", 30), bus.seen[name][-1]
    names = {f"cotransport_sim: {a} commands" for a in AGENTS} | {
        "cotransport_sim: simulation",
        "cotransport_sim: faults",
        "cotransport_sim: safety",
    }
    assert names <= set(bus.seen), set(bus.seen)
    sim = bus.seen[name]
    held = [v for *_, v in sim if v["state"] == "paused"]
    assert held and all(v["t_s"] == "0" and v["steps"] == "0" for v in held)
    playing = [v for _, _, _, v in sim if v["state"] == "playing"]
    assert playing and all(v["mode"] == "realtime" for v in playing)
    factors = [float(v["real_time_factor"]) for v in playing if v["real_time_factor"] != "nan"]
    assert factors and all(f > 0 for f in factors)
    assert sum(float(v["t_s"]) > 0 for v in playing) >= 1
    assert [int(v["steps"]) for *_, v in sim] == sorted(int(v["steps"]) for *_, v in sim)
    assert sim[-1][3]["state"] == "stopped" and int(sim[-1][3]["steps"]) == m["steps"] == 300
    f2 = bus.seen["cotransport_sim: follower_2 commands"]
    refused = [v for _, _, _, v in f2 if int(v["rejected_commands"]) > 0]
    assert refused and all(int(v["rejected.frame"]) == int(v["rejected_commands"]) for v in refused)
    assert any(level == 1 for _, level, _, _ in f2)  # WARN in the window it refused
    assert int(refused[-1]["rejected_commands"]) == m["agents"]["follower_2"]["rejected_commands"]
    assert 0 < m["agents"]["follower_2"]["rejected_commands"] <= len(sent)
    for a in AGENTS:
        last = bus.last(f"cotransport_sim: {a} commands")
        assert {"missed_commands", "late_commands", "inactive_steps", "active", "lost"} <= set(last)
        assert last["lost"] == "false" and last["active"] == "true"
    faults = bus.seen["cotransport_sim: faults"]
    assert any(level == 1 and int(v["dropped_scans"]) > 0 for _, level, _, v in faults)
    assert int(faults[-1][3]["dropped_scans"]) == sum(m["faults"]["dropped_scans"].values())
    safety = bus.seen["cotransport_sim: safety"]
    assert {"verdict", "min_h_d", "h_d_violation_s", "min_clearance_m"} <= set(safety[-1][3])
    assert safety[-1][3]["verdict"] == verdict(m)
    level = {"barrier-safe": 0, "collision-free": 1, "unsafe": 2}[verdict(m)]
    assert safety[-1][1] == level


# -- liveliness ------------------------------------------------------------------------------------
def test_a_killed_agent_is_reported_lost_by_its_liveliness_lease_with_the_defaults(
    processes, probe, tmp_path
):
    """kill -9 of an agent (nothing tells the graph: DDS would take its participant lease, 20
    s): its wrench publisher's liveliness lease (1.5 s by default) lapses, and the simulator
    reports it lost on /diagnostics at once (ERROR, the lease as the reason), with the run
    paused, so that no lockstep timeout (5 s) could be what finds it: no command is missed."""
    bus = Bus(probe)
    name = "cotransport_sim: follower_2 commands"
    args = launch_args(tmp_path, "--duration", "2", "--on-agent-exit", "continue")
    launcher = processes.start([*args, "--start-paused"])
    probe.wait_matched([bus.sub])
    killed_at = probe.step(10)
    (victim,) = agent_pids(processes.running(), "follower_2")
    os.kill(victim, signal.SIGKILL)

    def lost() -> dict[str, str] | None:
        for _, level, _, v in bus.seen.get(name, ()):
            if v.get("lost") == "true":
                assert level == 2 and "liveliness" in v["lost_reason"], v
                return v
        return None

    assert probe.until(lambda: lost() is not None, 60), bus.seen.get(name, [])[-1:]
    assert float(lost()["lost_at_s"]) == pytest.approx(killed_at * 1e-9)  # paused meanwhile
    assert probe.trigger("resume").success
    assert wait_exit(launcher) == 0, launcher.stderr.read()
    m = json.loads((tmp_path / "metrics.json").read_text())
    (gone,) = m["lost_agents"]
    assert gone["agent"] == "follower_2" and "liveliness lapsed" in gone["reason"]
    assert m["agents"]["follower_2"]["missed_commands"] == 0  # no lockstep timeout needed
    assert m["status"] == "completed" and m["steps"] == 200


# -- switched off and on again ---------------------------------------------------------------------
def test_a_deactivated_follower_answers_zero_the_run_stays_safe_and_it_resumes(
    processes, probe, tmp_path
):
    """``~/deactivate`` on follower_2 at 1 s, ``~/activate`` at 4 s (each with the run
    paused, so at those times however fast the loop goes): every step in between it applies
    zero (the simulator counts them, and says it is inactive: the run is held at 2 s until its
    summary has), the other two carry the load without a collision, and once active it pushes
    again."""
    bus = Bus(probe)
    launcher = processes.start(launch_args(tmp_path, "--duration", "10", "--start-paused"))
    node = f"/follower_2/{AGENT_NODE}"
    probe.wait_matched([bus.sub])

    def at(t_ns: int, service: str):
        """Run on to ``t_ns`` or past it, pause, call ``service`` of follower_2, go on."""
        assert probe.trigger("resume").success
        assert probe.until(lambda: probe.clock_ns >= t_ns, 120), "the run did not go on"
        assert probe.trigger("pause").success
        answer = probe.call(Trigger, f"{node}/{service}")
        assert answer.success, answer.message
        return answer

    off = at(1_000_000_000, "deactivate")
    assert off.message.startswith("inactive from the step after t="), off.message
    # held at 2 s until the simulator's summary (every HEALTH_S of wall time, paused or not)
    # has told it: a fast loop crosses 1-4 s within less than one summary period
    name = "cotransport_sim: follower_2 commands"

    def told_inactive() -> bool:
        return any(v["active"] == "false" and lvl == 1 for _, lvl, _, v in bus.seen.get(name, []))

    assert probe.trigger("resume").success
    assert probe.until(lambda: probe.clock_ns >= 2_000_000_000, 120), "the run did not go on"
    assert probe.trigger("pause").success
    assert probe.until(told_inactive, 30), bus.seen.get(name, [])[-3:]
    on = at(4_000_000_000, "activate")
    assert on.message.startswith("active from the step after t="), on.message
    assert probe.trigger("resume").success
    assert wait_exit(launcher) == 0, launcher.stderr.read()

    def after(message: str) -> float:
        return float(message.split("t=")[1].split(" s")[0])

    t_off, t_on = after(off.message), after(on.message)
    assert 1.0 <= t_off < t_on
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["collisions"] == 0 and m["min_clearance_m"] > 0
    rows = list(csv.DictReader((tmp_path / "trajectory.csv").open()))
    stamp = [round(float(r["t"]) - 0.01, 6) for r in rows]  # the sensor time each answered
    fx = np.array([float(r["Fx_follower_2"]) for r in rows])
    fy = np.array([float(r["Fy_follower_2"]) for r in rows])
    s = np.array(stamp)
    inactive = (s > t_off + 1e-9) & (s <= t_on + 1e-9)
    # exactly the steps between the two answers, however far past 1 s and 4 s the pauses
    # landed (a loaded machine runs on for a few steps before the pause takes)
    assert inactive.sum() == round((t_on - t_off) * 100) > 0
    assert np.all(fx[inactive] == 0) and np.all(fy[inactive] == 0)
    assert np.any(fx[s <= t_off] != 0) and np.any(np.hypot(fx, fy)[s > t_on + 0.5] > 0)
    statuses = bus.seen[name]
    assert told_inactive()
    assert 0 < max(int(v["inactive_steps"]) for *_, v in statuses) <= inactive.sum()


# -- bags that replay ------------------------------------------------------------------------------
def test_a_bags_qos_lets_a_transient_local_subscriber_get_obstacles_on_replay(
    rclpy_context, tmp_path
):
    """A recorded bag read back with rosbags; a small rclpy player replays ``/obstacles`` with
    the offered QoS its metadata holds (transient local), and a subscriber that asks for
    transient local and comes *after* the message was published still gets it. Replayed with
    a volatile profile (a bag without the metadata), the same late subscriber never matches:
    DDS reports the incompatible durability to it, and it gets nothing."""
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.node import Node
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        QoSPolicyKind,
        QoSProfile,
        ReliabilityPolicy,
    )
    from rosbags.rosbag2 import Reader
    from visualization_msgs.msg import MarkerArray

    from cotransport_sim.run import run_scenario
    from tests.ros_harness import spin_until

    bag = tmp_path / "bag"
    run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=0.5, bag=bag)
    with Reader(bag) as reader:
        (conn,) = [c for c in reader.connections if c.topic == "/obstacles"]
        (clock,) = [c for c in reader.connections if c.topic == "/clock"]
        raws = [raw for _, _, raw in reader.messages(connections=[conn])]
    (q,) = conn.ext.offered_qos_profiles
    (qc,) = clock.ext.offered_qos_profiles
    assert qc.durability.name == "VOLATILE" and qc.reliability.name == "RELIABLE"
    assert conn.msgtype == "visualization_msgs/msg/MarkerArray" and raws

    def profile(durability: DurabilityPolicy) -> QoSProfile:
        return QoSProfile(
            history=HistoryPolicy(q.history.value),
            depth=q.depth,
            reliability=ReliabilityPolicy(q.reliability.value),
            durability=durability,
        )

    offered = DurabilityPolicy(q.durability.value)
    assert offered == DurabilityPolicy.TRANSIENT_LOCAL
    late = QoSProfile(
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    got = {}
    for label, durability in (("metadata", offered), ("volatile", DurabilityPolicy.VOLATILE)):
        player = Node(f"player_{label}", context=rclpy_context)
        viewer = Node(f"viewer_{label}", context=rclpy_context)
        executor = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(viewer)
        topic = f"/replay_{label}/obstacles"
        pub = player.create_publisher(MarkerArray, topic, profile(durability))
        pub.publish(raws[-1])  # the bag's bytes as they are (a MarkerArray)
        received: list = []
        refused: list = []
        events = SubscriptionEventCallbacks(incompatible_qos=refused.append)
        sub = viewer.create_subscription(
            MarkerArray, topic, received.append, late, event_callbacks=events
        )
        try:
            if durability == offered:
                assert spin_until(executor, lambda r=received: bool(r), 30.0)
            else:
                assert spin_until(executor, lambda r=refused: bool(r), 30.0)
                assert QoSPolicyKind(refused[0].last_policy_kind) == QoSPolicyKind.DURABILITY
                assert sub.get_publisher_count() == 0  # incompatible: never matched
                executor.spin_once(timeout_sec=0.0)
            got[label] = received
        finally:
            executor.shutdown()
            viewer.destroy_node()
            player.destroy_node()
    assert got["metadata"] and {m.ns for m in got["metadata"][0].markers} >= {"obstacles/static"}
    assert got["volatile"] == []  # a volatile publisher never matches a transient-local reader
