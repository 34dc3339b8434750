"""The simulator in lockstep waits, while a step waits for its answers, on one wrench only:
that of the agent it expects last, the last in team order of those that have not answered
(``SimNode.wake_on``). An earlier agent's answer does not wake it but is taken when the one it
waits on comes; answers in any order still complete every step. Each wait that is timed starts
once the answer is queued at the simulator (``tests.ros_harness.delivered``)."""

from __future__ import annotations

import time

import pytest

from tests.extras import why

pytest.importorskip("rclpy", reason=why("ros"), exc_type=ImportError)

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from sensor_msgs.msg import LaserScan

from cotransport_msgs_py.lean import LeanExecutor, LeanNode
from cotransport_msgs_py.qos import COMMAND_QOS, LOCKSTEP_QOS
from cotransport_msgs_py.step_cdr import read_odometry, wrench_bytes
from cotransport_msgs_py.topics import odom_topic, scan_topic, wrench_topic
from cotransport_msgs_py.types import Wrench
from cotransport_sim.scenario import DEFAULT_CONFIG
from cotransport_sim.sim_node import SimNode
from tests.ros_harness import delivered

pytestmark = pytest.mark.ros
LONG_S = 30.0
"""A wait's timeout where an answer must end it first (at most half of it is allowed)."""


def test_the_lockstep_simulator_wakes_on_the_answer_it_expects_last(rclpy_context):
    sim = SimNode(
        context=rclpy_context,
        parameter_overrides=[
            Parameter("scenario_file", value=str(DEFAULT_CONFIG)),
            Parameter("mode", value="lockstep"),
            Parameter("duration_s", value=1.0),
            Parameter("report", value=False),
        ],
    )
    team = LeanNode("fake_team", context=rclpy_context)
    names = sim.names
    odometry: dict[str, list[int]] = {a: [] for a in names}
    for a in names:
        team.create_subscription(
            Odometry,
            odom_topic(a),
            lambda data, a=a: odometry[a].append(read_odometry(data).stamp_ns),
            LOCKSTEP_QOS,
            raw=True,
        )
        if a in sim.scan_pubs:
            team.create_subscription(
                LaserScan, scan_topic(a), lambda data: None, LOCKSTEP_QOS, raw=True
            )
    wrench_pubs = {
        a: team.create_publisher(WrenchStamped, wrench_topic(a), COMMAND_QOS) for a in names
    }
    sim_exec, team_exec = LeanExecutor(sim), LeanExecutor(team)
    for sub in sim.lazily_taken():  # as the simulator's main() does
        sim_exec.take_lazily(sub)

    def spin_both_until(until, timeout: float = 60.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            sim_exec.spin_once(timeout_sec=0.02, wake_on=sim.wake_on())
            team_exec.spin_once(timeout_sec=0.0)
            if until():
                return True
        return False

    def answer(agent: str) -> None:
        wrench_pubs[agent].publish(wrench_bytes(Wrench(0.0, 0.0, 0.0, sim.episode.t_ns)))
        # delivered: a subscription it waits on would end the next wait at once
        assert delivered(sim.wrench_subs[agent], rclpy_context, LONG_S), agent

    def sim_wait(timeout: float) -> float:
        t0 = time.monotonic()
        sim_exec.spin_once(timeout_sec=timeout, wake_on=sim.wake_on())
        return time.monotonic() - t0

    try:
        t0_ns = sim.episode.t_ns
        assert spin_both_until(lambda: all(odometry[a] == [t0_ns] for a in names))
        for timer in sim.timers:  # no watchdog wake-up: only the answers end a wait here
            timer.cancel()

        for a in reversed(names):  # the last in team order first: each answer ends its wait
            t = sim.episode.t_ns
            answer(a)
            assert sim_wait(LONG_S) < LONG_S / 2
        assert sim.episode.t_ns > t  # the step was taken

        t = sim.episode.t_ns
        for a in names[:-1]:  # in team order: none of these wakes the simulator
            answer(a)
            assert sim_wait(0.5) >= 0.49
        assert sim.episode.t_ns == t  # taken at the timeouts, but the step still waits
        answer(names[-1])
        assert sim_wait(LONG_S) < LONG_S / 2 and sim.episode.t_ns > t
    finally:
        sim_exec.shutdown()
        team_exec.shutdown()
        sim.destroy_node()
        team.destroy_node()
