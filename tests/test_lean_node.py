"""LeanNode: endpoints without rclpy's default QoS-event handlers (no waitables for the executor
to poll), that still carry messages, and that take event callbacks when given."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String

from cotransport_msgs_py.lean import LeanNode
from cotransport_msgs_py.qos import LOCKSTEP_QOS
from tests.ros_harness import spin_until


def endpoints(cls, ctx, name: str):
    node = cls(name, context=ctx, parameter_overrides=[])
    node.create_publisher(String, "/lean_test", LOCKSTEP_QOS)
    node.create_subscription(String, "/lean_test", lambda m: None, LOCKSTEP_QOS)
    return node


def test_a_lean_node_gives_the_executor_no_event_waitables(rclpy_context):
    plain = endpoints(Node, rclpy_context, "plain")
    lean = endpoints(LeanNode, rclpy_context, "lean")
    try:
        assert len(list(plain.waitables)) >= 2  # rclpy's defaults: QoS-event handlers
        assert list(lean.waitables) == []  # /parameter_events included
        assert len(list(lean.publishers)) == len(list(plain.publishers))
    finally:
        plain.destroy_node()
        lean.destroy_node()


def test_lean_endpoints_carry_messages_and_honour_explicit_event_callbacks(rclpy_context):
    sender = LeanNode("lean_sender", context=rclpy_context)
    receiver = LeanNode("lean_receiver", context=rclpy_context)
    got, matched = [], []
    receiver.create_subscription(
        String,
        "/lean_chat",
        lambda m: got.append(m.data),
        LOCKSTEP_QOS,
        event_callbacks=SubscriptionEventCallbacks(
            matched=matched.append, use_default_callbacks=False
        ),
    )
    pub = sender.create_publisher(String, "/lean_chat", LOCKSTEP_QOS)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(sender)
    ex.add_node(receiver)
    try:
        assert len(list(receiver.waitables)) == 1  # the one handler asked for
        assert spin_until(ex, lambda: pub.get_subscription_count() == 1 and matched, 10)
        pub.publish(String(data="hello"))
        assert spin_until(ex, lambda: got == ["hello"], 10), got
    finally:
        ex.shutdown()
        sender.destroy_node()
        receiver.destroy_node()
