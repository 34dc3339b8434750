"""An agent in lockstep wakes once per step, on its odometry: its scans, which the simulator
sends just before the odometry of their step, and ``/clock`` are taken lazily at that wake-up
(``AgentNode.lazily_taken``). A scan that comes after its odometry still ends the wait
(``AgentNode.wake_on``), and the agent answers every step in either order."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from sensor_msgs.msg import LaserScan

from cotransport_agent.node import AgentNode
from cotransport_agent.params import to_parameters
from cotransport_msgs_py.lean import LeanExecutor, LeanNode
from cotransport_msgs_py.qos import COMMAND_QOS, LOCKSTEP_QOS
from cotransport_msgs_py.step_cdr import read_wrench_stamped
from cotransport_sim.bag import StepMessages
from cotransport_sim.episode import Episode
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario

AGENT = "follower_1"


def spin_until(executor: LeanExecutor, until, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
        if until():
            return True
    return False


def test_a_lockstep_agent_wakes_on_its_odometry_and_a_late_scan_still_ends_its_wait(
    rclpy_context,
):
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

    def send(kinds: set[str]) -> int:
        for topic, msg in messages.sensors(AGENT):
            kind = topic.rsplit("/", 1)[-1]
            if kind in kinds:
                pubs[kind].publish(msg.data)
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
        )
        assert [s is agent.clock_sub or s is agent.scan_sub for s in agent.lazily_taken()] == [
            True,
            True,
        ]
        stamp = send({"scan"})
        time.sleep(0.1)
        agent_wait(0.3)  # taken at a wake-up of the agent's own (its 50 ms housekeeping)
        assert not answers and agent.wake_on() == []  # no odometry waits: nothing to wake on
        send({"odom"})
        time.sleep(0.1)
        assert agent_wait(2.0) < 1.0  # the odometry wakes it: the step is complete
        assert spin_until(sim_exec, lambda: answers == [stamp])

        episode.step({})
        stamp = send({"odom"})  # the next step's odometry first, its scan late
        time.sleep(0.1)
        assert agent_wait(2.0) < 1.0
        assert agent.wake_on() == [agent.scan_sub]  # the odometry waits for its scan
        send({"scan"})
        time.sleep(0.1)
        assert agent_wait(2.0) < 1.0  # ends the wait: no timeout, no lost step
        assert agent.wake_on() == []
        assert spin_until(sim_exec, lambda: answers[-1:] == [stamp])
    finally:
        agent_exec.shutdown()
        sim_exec.shutdown()
        agent.destroy_node()
        sim.destroy_node()
