"""An agent in lockstep wakes once per step, on its odometry: its scans, which the simulator
sends just before the odometry of their step, and ``/clock`` are taken lazily at that wake-up
(``AgentNode.lazily_taken``). A scan that comes after its odometry still ends the wait
(``AgentNode.wake_on``), and the agent answers every step in either order. Each wait that is
timed starts once what was sent is queued at the agent (``tests.ros_harness.delivered``)."""

from __future__ import annotations

import time

import pytest

from tests.extras import why

pytest.importorskip("rclpy", reason=why("ros"), exc_type=ImportError)

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from sensor_msgs.msg import LaserScan

import cotransport_agent.node as agent_node
from cotransport_agent.node import AgentNode
from cotransport_agent.params import to_parameters
from cotransport_msgs_py.lean import LeanExecutor, LeanNode
from cotransport_msgs_py.qos import COMMAND_QOS, LOCKSTEP_QOS
from cotransport_msgs_py.step_cdr import read_wrench_stamped
from cotransport_sim.bag import StepMessages
from cotransport_sim.episode import Episode
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario
from tests.ros_harness import delivered, spin_until

pytestmark = pytest.mark.ros

AGENT = "follower_1"
QUIET_S = 30.0
"""The agent's own timers' period here: no timer ends a wait that the test times."""


def test_a_lockstep_agent_wakes_on_its_odometry_and_a_late_scan_still_ends_its_wait(
    rclpy_context, monkeypatch
):
    monkeypatch.setattr(agent_node, "HOUSEKEEPING_S", QUIET_S)
    monkeypatch.setattr(agent_node, "BUS_PERIOD_S", QUIET_S)
    scenario = load_scenario(DEFAULT_CONFIG)
    values = {**to_parameters(scenario.agent_configs()[AGENT]), "mode": "lockstep"}
    agent = AgentNode(
        context=rclpy_context,
        namespace=AGENT,
        parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
    )
    sim = LeanNode("fake_sim", context=rclpy_context)
    pubs = {
        "odom": sim.create_publisher(Odometry, f"/{AGENT}/odom", LOCKSTEP_QOS),
        "scan": sim.create_publisher(LaserScan, f"/{AGENT}/scan", LOCKSTEP_QOS),
    }
    answers: list[int] = []
    sim.create_subscription(
        WrenchStamped,
        f"/{AGENT}/wrench",
        lambda data: answers.append(read_wrench_stamped(data).stamp_ns),
        COMMAND_QOS,
        raw=True,
    )
    agent_exec, sim_exec = LeanExecutor(agent), LeanExecutor(sim)
    for sub in agent.lazily_taken():  # as the agent's main() does
        agent_exec.take_lazily(sub)
    episode = Episode(scenario, 0)
    messages = StepMessages(episode)

    subs = {"odom": agent.odom_sub, "scan": agent.scan_sub}

    def send(kinds: set[str]) -> int:
        for topic, msg in messages.sensors(AGENT):
            kind = topic.rsplit("/", 1)[-1]
            if kind in kinds:
                pubs[kind].publish(msg.data)
        for kind in kinds:
            assert delivered(subs[kind], rclpy_context, 30.0), kind
        return episode.t_ns

    def agent_wait(timeout: float) -> float:
        t0 = time.monotonic()
        agent_exec.spin_once(timeout_sec=timeout, wake_on=agent.wake_on())
        return time.monotonic() - t0

    try:
        assert spin_until(
            agent_exec,
            lambda: (
                all(p.get_subscription_count() > 0 for p in pubs.values())
                and agent.wrench_pub.get_subscription_count() > 0
            ),
            5.0,
        )
        for _ in range(20):  # whatever start-up left queued
            if agent_wait(0.2) >= 0.19:
                break
        stamp = send({"scan"})
        assert agent_wait(0.5) >= 0.49  # a scan alone wakes nothing: the timeout takes it
        assert agent._last_stamp is None  # (taken at that timeout, it completes no step)
        send({"odom"})
        assert agent_wait(QUIET_S) < QUIET_S / 2  # the odometry wakes it: its step is complete
        assert spin_until(sim_exec, lambda: answers == [stamp], 30.0)

        episode.step({})
        stamp = send({"odom"})  # the next step's odometry first, its scan late
        assert agent_wait(QUIET_S) < QUIET_S / 2
        assert agent._last_stamp != stamp  # it waits for the scan: no answer yet
        send({"scan"})
        assert agent_wait(QUIET_S) < QUIET_S / 2  # the late scan ends the wait: no lost step
        assert spin_until(sim_exec, lambda: answers[-1:] == [stamp], 30.0)
    finally:
        agent_exec.shutdown()
        sim_exec.shutdown()
        agent.destroy_node()
        sim.destroy_node()


def test_the_simulator_sends_each_agents_scans_before_its_odometry():
    """The order the single wake-up per step relies on."""
    episode = Episode(load_scenario(DEFAULT_CONFIG), 0)
    messages = StepMessages(episode)
    for agent in episode.scenario.agent_names():
        kinds = [topic.rsplit("/", 1)[-1] for topic, _ in messages.sensors(agent)]
        assert kinds[-1] == "odom" and kinds.count("odom") == 1
        assert set(kinds[:-1]) <= {"scan"}
    assert any("scan" in [t.rsplit("/", 1)[-1] for t, _ in messages.sensors(a)]
               for a in episode.scenario.agent_names())  # fmt: skip
