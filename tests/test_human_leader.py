"""A human leader (``controller.leader.input: cmd_vel``): the velocity law, the command's frame
and timeout, the scripted operator, the configuration, the closed loop in-process and over ROS,
and that no follower ever gets the operator's command."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cotransport_agent.config import TimedTwist
from cotransport_agent.controller import CmdVelLeader, FollowerController, make_controller
from cotransport_agent.nominal import commanded_velocity, velocity_force, yaw_rate_moment
from cotransport_agent.observation import Observation, Twist2D
from cotransport_agent.params import from_parameters, to_parameters
from cotransport_agent.scripted_operator import ScriptedOperator, ScriptError, load_script
from cotransport_msgs_py.topics import agent_subscriptions, cmd_vel_topic, odom_topic
from cotransport_msgs_py.types import LoadState
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "human_leader.yaml"
FREE = {"world.obstacles": [], "world.moving_obstacles": []}
S = 1_000_000_000


def leader_config(**leader):
    overrides = {f"controller.leader.{k}": v for k, v in leader.items()}
    return load_scenario(CONFIG, overrides).agent_configs()["leader"]


def at(t_s: float, state: LoadState, cmd: Twist2D | None) -> Observation:
    return Observation("leader", round(t_s * S), state, cmd_vel=cmd)


REST = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


# -- the law ------------------------------------------------------------------------------------
def test_velocity_law_hand_worked():
    # F = m (kv (v_d - v) + ki I) = 20 (4 (0.2, 0.1) + 4 (0.05, 0)) = (20, 8)
    f = velocity_force(np.array([0.1, 0.0]), np.array([0.3, 0.1]), np.array([0.05, 0.0]), 20.0,
                       4.0, 4.0)  # fmt: skip
    assert f == pytest.approx([20.0, 8.0])
    # M = I (k (w_d - w) + ki I_w) = 2 (4 * 0.2 + 4 * 0.1) = 2.4
    assert yaw_rate_moment(0.1, 0.3, 0.1, 2.0, 4.0, 4.0) == pytest.approx(2.4)


def test_the_leader_applies_the_law_at_its_first_step():
    cfg = leader_config(max_point_force_n=None)
    leader = CmdVelLeader(cfg)
    state = LoadState(1.0, 2.0, 0.0, 0.1, 0.0, 0.05)
    cmd = leader.step(at(3.0, state, Twist2D(0.3, 0.0, 0.25, 3 * S)))
    g, m, inertia, dt = cfg.leader, cfg.load.mass, cfg.load.inertia, 1 / cfg.control_hz
    # the integral after one step is (v_d - v) dt
    assert cmd.wrench.fx == pytest.approx(m * (g.cmd_vel_kv * 0.2 + g.cmd_vel_ki * 0.2 * dt))
    assert cmd.wrench.fy == pytest.approx(0.0, abs=1e-12)
    e_w = 0.25 - 0.05
    expected_m = inertia * (g.cmd_vel_k_omega * e_w + g.cmd_vel_ki_omega * e_w * dt)
    assert cmd.wrench.mz == pytest.approx(expected_m)
    assert cmd.diagnostics["cmd_vel_state"] == "active"


def test_the_integral_is_bounded():
    cfg = leader_config(max_point_force_n=None, cmd_vel_integral_limit_m=0.1)
    leader = CmdVelLeader(cfg)
    for k in range(500):  # 5 s held at rest against a 0.5 m/s command: 2.5 m of error
        cmd = leader.step(at(k * 0.01, REST, Twist2D(0.5, 0.0, 0.0, round(k * 0.01 * S))))
    g, m = cfg.leader, cfg.load.mass
    assert cmd.wrench.fx == pytest.approx(m * (g.cmd_vel_kv * 0.5 + g.cmd_vel_ki * 0.1))


def test_timeout_means_stop():
    leader = CmdVelLeader(leader_config(cmd_vel_timeout_s=0.5))
    moving = LoadState(0.0, 0.0, 0.0, 0.3, 0.0, 0.0)
    fresh = leader.step(at(10.0, moving, Twist2D(0.3, 0.0, 0.0, round(9.6 * S))))
    assert fresh.diagnostics["cmd_vel_state"] == "active"
    assert fresh.wrench.fx == 0.0  # moving as commanded (0.4 s old, within the timeout)
    leader.reset()
    stale = leader.step(at(10.0, moving, Twist2D(0.3, 0.0, 0.0, round(9.4 * S))))
    assert stale.diagnostics["cmd_vel_state"] == "stale"
    assert stale.diagnostics["v_des"] == [0.0, 0.0, 0.0]
    assert stale.wrench.fx < 0.0  # it brakes the moving load
    leader.reset()
    none = leader.step(at(10.0, REST, None))
    assert none.diagnostics["cmd_vel_state"] == "none"
    assert (none.wrench.fx, none.wrench.fy, none.wrench.mz) == (0.0, 0.0, 0.0)
    leader.reset()
    bad = leader.step(at(10.0, REST, Twist2D(math.nan, 0.0, 0.0, 10 * S)))
    assert bad.diagnostics["cmd_vel_state"] == "invalid"
    assert (bad.wrench.fx, bad.wrench.fy, bad.wrench.mz) == (0.0, 0.0, 0.0)


def test_frame_load_rotates_world_does_not():
    # theta = 90 deg: forward (x of the load) is world +y, left (y of the load) is world -x
    v, w = commanded_velocity(0.3, 0.1, 0.2, math.pi / 2, "load")
    assert v == pytest.approx([-0.1, 0.3]) and w == 0.2
    v, w = commanded_velocity(0.3, 0.1, 0.2, math.pi / 2, "world")
    assert v == pytest.approx([0.3, 0.1]) and w == 0.2
    leader = CmdVelLeader(leader_config(cmd_vel_frame="load"))
    turned = LoadState(0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    v_des = leader.step(at(1.0, turned, Twist2D(0.3, 0.0, 0.0, S))).diagnostics["v_des"]
    assert v_des == pytest.approx([0.0, 0.3, 0.0], abs=1e-12)


# -- the script ---------------------------------------------------------------------------------
def test_script_zero_order_hold():
    op = ScriptedOperator([TimedTwist(t=1.0, vx=0.3), TimedTwist(t=5.0, vy=-0.2, omega=0.1)])
    assert op.command(999_999_999) is None  # nothing before the first entry
    assert op.command(S) == Twist2D(0.3, 0.0, 0.0, S)
    assert op.command(5 * S - 1) == Twist2D(0.3, 0.0, 0.0, 5 * S - 1)
    assert op.command(5 * S) == Twist2D(0.0, -0.2, 0.1, 5 * S)
    assert op.command(99 * S) == Twist2D(0.0, -0.2, 0.1, 99 * S)  # the last holds on


def test_the_publisher_reads_the_scenario_script(tmp_path):
    script = load_script(CONFIG)
    assert script == load_scenario(CONFIG).agent_configs()["leader"].leader.cmd_vel_script
    plain = tmp_path / "s.yaml"
    plain.write_text("- {t: 0, vx: 0.2}\n- {t: 0, vx: 0.1}\n")
    with pytest.raises(ScriptError, match=r"s.yaml: cmd_vel_script: .*strictly increasing"):
        load_script(plain)


@pytest.mark.parametrize(
    ("key", "value", "rule"),
    [
        ("controller.leader.input", "joystick", "controller.leader.input"),
        ("controller.leader.cmd_vel_frame", "body", "controller.leader.cmd_vel_frame"),
        ("controller.leader.cmd_vel_timeout_s", "0", "controller.leader.cmd_vel_timeout_s"),
        ("controller.leader.cmd_vel_script", "[{t: 1, vx: 0.1}, {t: 0.5}]", "strictly increasing"),
        ("controller.leader.cmd_vel_script", "[{t: 0, vx: .nan}]", "cmd_vel_script[0].vx"),
    ],
)
def test_bad_config_is_one_line_and_exit_2(key, value, rule):
    proc = subprocess.run(
        [sys.executable, "-m", "cotransport_sim.run", "--config", str(CONFIG), "--set",
         f"{key}={value}", "--duration", "0.1", "--no-report", "--out", "/nonexistent/x"],
        capture_output=True, text=True, cwd=REPO, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("config error: ") and rule in lines[0], lines


def test_the_publisher_refuses_a_bad_script(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("- {t: -1, vx: 0.1}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "cotransport_agent.cmd_vel_script", "--script", str(bad)],
        capture_output=True, text=True, cwd=REPO, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"config error: {bad}: cmd_vel_script[0].t: Input should be greater than or equal to 0"
    ]


def test_the_leader_config_travels_as_parameters():
    cfg = leader_config()
    assert from_parameters("leader", to_parameters(cfg)) == cfg


# -- the information boundary -------------------------------------------------------------------
def test_no_follower_takes_or_gets_the_operator_command():
    configs = load_scenario(CONFIG).agent_configs()
    follower = FollowerController(configs["follower_1"])
    with pytest.raises(ValueError, match="takes no operator cmd_vel"):
        follower.step(Observation("follower_1", 0, REST, cmd_vel=Twist2D(0.1, 0, 0, 0)))
    assert [n for n, c in configs.items() if c.takes_cmd_vel] == ["leader"]
    assert cmd_vel_topic("leader") in agent_subscriptions("leader", cmd_vel=True)
    assert cmd_vel_topic("leader") not in agent_subscriptions("leader")

    seen: dict[str, list] = {}

    def spy(cfg):
        inner = make_controller(cfg)

        class Spy:
            name = cfg.name

            def reset(self):
                inner.reset()

            def step(self, obs):
                seen.setdefault(obs.agent, []).append(obs.cmd_vel)
                return inner.step(obs)

        return Spy()

    run_scenario(load_scenario(CONFIG), duration_s=0.2, factory=spy)
    assert all(c is None for n, cs in seen.items() if n != "leader" for c in cs)
    assert seen["leader"][0] == Twist2D(0.3, 0.0, 0.0, seen["leader"][0].stamp_ns)


# -- closed loop, in-process --------------------------------------------------------------------
def test_the_load_follows_the_scripted_velocity_in_free_space():
    """Turned 90 deg, 'forward' in the load frame is world +y: the load moves at the
    commanded 0.3 m/s along +y (the followers' push along the motion notwithstanding)."""
    sc = load_scenario(CONFIG, {**FREE, "load.initial.theta": math.pi / 2})
    rec = run_scenario(sc, duration_s=7.0)
    t, st = np.asarray(rec.t), np.asarray(rec.states)
    late = (t > 3.0) & (t <= 7.0)
    assert st[late, 4].mean() == pytest.approx(0.3, abs=0.01)
    assert abs(st[late, 3].mean()) < 0.01
    assert rec.status == "completed"


def test_the_followers_keep_the_load_off_the_post_in_its_way():
    rec = run_scenario(load_scenario(CONFIG), duration_s=8.0)
    assert rec.status == "completed" and rec.collisions == 0
    assert min(rec.clearance) > 0.0
    # the operator drove on at 0.3 m/s: without the followers it would be at x = 2.4 by now,
    # through the post at x = 2.3 (front edge 0.5 m ahead of the centre)
    assert np.asarray(rec.states)[-1, 0] < 1.8
    bare = run_scenario(load_scenario(CONFIG, {"controller.kind": "no_safety"}), duration_s=8.0)
    assert bare.collisions > 0  # the post is in the way


# -- over ROS -----------------------------------------------------------------------------------
def _trajectory(path: Path) -> np.ndarray:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    return np.array([[float(v) for v in r[:7]] for r in rows[1:]])


@pytest.fixture
def probe(rclpy_context):
    """The tests' probe node (its /clock time, the graph, the simulator's services)."""
    from tests.ros_harness import Probe

    p = Probe(rclpy_context)
    yield p
    p.close()


@pytest.mark.ros
def test_ros_leader_follows_a_published_twist_and_the_followers_keep_it_off(
    processes, probe, tmp_path
):
    """A Nav2-style operator: geometry_msgs/TwistStamped (Jazzy's default) at 20 Hz from
    t = 1 s, stamped with its ROS time, in the leader's body frame (``load``). The run is held
    at t = 0 until the operator's publisher has matched the leader."""
    from geometry_msgs.msg import TwistStamped

    from cotransport_msgs_py.qos import COMMAND_QOS
    from cotransport_msgs_py.topics import AGENT_NODE

    agents = load_scenario(CONFIG).agent_configs()
    node = probe.node
    pub = node.create_publisher(TwistStamped, "/leader/cmd_vel", COMMAND_QOS)
    launcher = processes.start(
        ["-m", "cotransport_sim.launch", "--config", str(CONFIG), "--out", str(tmp_path),
         "--no-report", "--quiet", "--mode", "realtime", "--duration", "8", "--start-paused"]
    )  # fmt: skip
    expected = {(AGENT_NODE, f"/{a}") for a in agents}
    assert probe.until(lambda: expected <= probe.nodes(), 90), probe.nodes()

    def subscribed(a: str) -> set[str]:
        return {t for t, _ in node.get_subscriber_names_and_types_by_node(AGENT_NODE, f"/{a}")}

    assert probe.until(
        lambda: (
            all(odom_topic(a) in subscribed(a) for a in agents)
            and cmd_vel_topic("leader") in subscribed("leader")
        ),
        90,  # a deadline, as the nodes' above: discovery runs in wall time on a loaded machine
    ), {a: subscribed(a) for a in agents}
    for a, cfg in agents.items():  # only the cmd_vel leader listens to cmd_vel
        subs = subscribed(a)
        assert subs <= agent_subscriptions(a, cmd_vel=cfg.takes_cmd_vel), (a, subs)
        assert (cmd_vel_topic(a) in subs) == (a == "leader"), (a, subs)

    msg = TwistStamped()
    msg.header.frame_id = "load"
    msg.twist.linear.x = 0.3  # forward, in the load frame
    sent: list[int] = []

    def operator() -> None:  # a 20 Hz wall-clock timer, as teleop_twist_keyboard's
        if probe.clock_ns >= S:  # the operator takes over at t = 1 s
            sent.append(probe.clock_ns)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(probe.clock_ns, S)
            pub.publish(msg)

    node.create_timer(0.05, operator)
    probe.resume_when_matched(publishers=[pub])
    assert probe.until(lambda: launcher.poll() is not None, 120), "the run did not end"
    assert launcher.returncode == 0, launcher.stderr.read()
    assert sent
    sent_from = sent[0]

    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "completed" and m["collisions"] == 0 and m["min_clearance_m"] > 0
    traj = _trajectory(tmp_path / "trajectory.csv")
    t, x, vx = traj[:, 0], traj[:, 1], traj[:, 4]
    assert np.abs(x[t < 0.9]).max() < 1e-3  # no command yet: the leader holds the load still
    cruise = (t > sent_from * 1e-9 + 2.0) & (t < sent_from * 1e-9 + 3.5)
    assert vx[cruise].mean() == pytest.approx(0.3, abs=0.05)  # it follows the command
    assert x.max() < 1.8  # and the followers stop it short of the post at x = 2.3


@pytest.mark.ros
def test_the_script_publisher_drives_a_lockstep_run(processes, probe, tmp_path):
    """``python -m cotransport_agent.cmd_vel_script`` publishes the scenario's script by
    simulation time; the leader follows it, and the publisher exits once the simulator is gone.
    The run is held at t = 0 until the publisher has matched the leader (its log says so)."""
    from tests.test_ros_system import wait_exit

    tool = processes.start(
        ["-m", "cotransport_agent.cmd_vel_script", "--script", str(CONFIG), "--ns", "/leader"]
    )
    # a loaded machine can starve the publisher for a moment: a longer timeout than the
    # scenario's keeps such a gap from reading as "stop" (the timeout has tests of its own)
    duration = 8.0
    launcher = processes.start(
        ["-m", "cotransport_sim.launch", "--config", str(CONFIG), "--out", str(tmp_path),
         "--no-report", "--quiet", "--duration", str(duration), "--start-paused",
         "--set", "controller.leader.cmd_vel_timeout_s=2.0"]
    )  # fmt: skip
    assert tool.stderr.wait_for("matched a subscriber of /leader/cmd_vel", 90), tool.stderr.read()
    probe.resume_when_matched()
    assert wait_exit(launcher) == 0, launcher.stderr.read()
    assert wait_exit(tool) == 0, tool.stderr.read()
    traj = _trajectory(tmp_path / "trajectory.csv")
    t, vx = traj[:, 0], traj[:, 4]
    # the load starts moving once the first command has come (the publisher sends by
    # simulation time, on its /clock, as the lockstep loop goes: a few steps in); its
    # transient is over 2.5 s after, and the followers brake for the post from 4 s after, so
    # the run must hold that much after it
    assert (vx > 0.01).any(), vx[::25]
    t0 = t[np.argmax(vx > 0.01)]
    assert t0 + 3.5 <= duration, f"the first command came at t = {t0} s: no cruise left to see"
    mean = vx[(t > t0 + 2.5) & (t <= t0 + 3.5)].mean()
    assert mean == pytest.approx(0.3, abs=0.02), (t0, mean, vx[::25])
