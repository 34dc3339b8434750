"""An agent's ROS time (``use_sim_time``): rclpy's time source takes ``/clock`` as bytes
through the agent node (one subscription, read by ``step_cdr.read_clock``), from the
simulator's bytes or a typed publisher alike; bytes that are no Clock leave the time as it was
(the orphan check on the same subscription: tests/test_ros_system.py)."""

from __future__ import annotations

import pytest

from tests.extras import why

pytest.importorskip("rclpy", reason=why("ros"), exc_type=ImportError)

from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from cotransport_agent.node import AgentNode
from cotransport_agent.params import to_parameters
from cotransport_msgs_py.convert import clock_msg
from cotransport_msgs_py.lean import LeanExecutor, LeanNode
from cotransport_msgs_py.qos import CLOCK_QOS
from cotransport_msgs_py.step_cdr import clock_bytes
from cotransport_msgs_py.topics import CLOCK_TOPIC
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario
from tests.ros_harness import delivered, spin_until

pytestmark = pytest.mark.ros

JUNK = {
    "big endian": b"\x00\x00\x00\x00" + bytes(8),  # the encapsulation rcl would not read
    "cut short": clock_bytes(7_000_000_000)[:6],
    "empty": b"",
}
"""Bytes on /clock that are no Clock; each would read as a time other than the agent's."""


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_agents_ros_time_follows_clock_bytes_and_typed_clocks_and_ignores_junk(
    rclpy_context, mode
):
    cfg = load_scenario(DEFAULT_CONFIG).agent_configs()["follower_1"]
    values = {**to_parameters(cfg), "use_sim_time": True, "mode": mode}
    overrides = [Parameter(k, value=v) for k, v in values.items()]
    agent = AgentNode(context=rclpy_context, namespace="follower_1", parameter_overrides=overrides)
    sim = LeanNode("fake_sim", context=rclpy_context)
    pub = sim.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
    executor = LeanExecutor(agent)
    for sub in agent.lazily_taken():  # as the agent's main() does
        executor.take_lazily(sub)
    now = agent.get_clock().now

    def take_all() -> None:
        """Spin until the agent's /clock subscription holds nothing more."""
        executor.spin_once(timeout_sec=0.0)
        while delivered(agent.clock_sub, rclpy_context, 0.0):
            executor.spin_once(timeout_sec=0.0)

    try:
        assert agent.get_clock().ros_time_is_active
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 30.0)
        for t_ns, msg in [
            (1_250_000_000, clock_bytes(1_250_000_000)),
            (2_000_000_007, clock_msg(2_000_000_007)),
        ]:
            pub.publish(msg)
            assert spin_until(executor, lambda t=t_ns: now().nanoseconds == t, 30.0)
        for label, junk in JUNK.items():
            pub.publish(junk)
            assert delivered(agent.clock_sub, rclpy_context, 30.0), (
                label
            )  # it came, and is taken now
            take_all()
            assert now().nanoseconds == 2_000_000_007, label  # the time is as it was
        pub.publish(clock_bytes(3_000_000_000))
        assert spin_until(executor, lambda: now().nanoseconds == 3_000_000_000, 30.0)
    finally:
        executor.shutdown()
        agent.destroy_node()
        sim.destroy_node()
