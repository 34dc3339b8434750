"""An agent's ROS time (``use_sim_time``): rclpy's time source takes ``/clock`` as bytes
through the agent node (one subscription, read by ``step_cdr.read_clock``), from the
simulator's bytes or a typed publisher alike; bytes that are no Clock are ignored (the
orphan check on the same subscription: tests/test_ros_system.py)."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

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
from tests.ros_harness import spin_until


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_agents_ros_time_follows_clock_bytes_and_typed_clocks(rclpy_context, mode):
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
    try:
        assert agent.get_clock().ros_time_is_active
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 5.0)
        for t_ns, msg in [
            (1_250_000_000, clock_bytes(1_250_000_000)),
            (2_000_000_007, clock_msg(2_000_000_007)),
        ]:
            pub.publish(msg)
            assert spin_until(executor, lambda t=t_ns: now().nanoseconds == t, 5.0)
        pub_raw = sim.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        assert spin_until(executor, lambda: pub_raw.get_subscription_count() > 0, 5.0)
        pub_raw.publish(b"\x00\x00\x00\x00" + bytes(8))  # big endian: not read
        pub.publish(clock_bytes(3_000_000_000))
        assert spin_until(executor, lambda: now().nanoseconds == 3_000_000_000, 5.0)
    finally:
        executor.shutdown()
        agent.destroy_node()
        sim.destroy_node()
