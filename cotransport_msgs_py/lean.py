"""A node whose endpoints cost the executor nothing between messages.

By default rclpy gives every publisher and subscription QoS-event handlers (incompatible QoS,
incompatible type) that only log a warning. Each handler is a waitable: the executor adds it to
the wait set, counts its entities and polls it on *every* wake-up, in Python. The simulator has
about 20 endpoints, an agent 8 (with ``/parameter_events`` and rclpy's own ``/clock``
subscription), and a lockstep step wakes them about 15 times, so these handlers were the largest
single cost of the executor loop: leaving them out took 1.2-1.4 ms off each lockstep step of
``config/default.yaml`` (docs/performance.md).

What the warnings told is still told: a subscriber with an incompatible QoS never matches, and
the simulator's start-up check names the agent and topic that stay unmatched
(``agents never connected``); a tool that subscribes with an incompatible QoS logs the warning on
its own side. Pass ``event_callbacks`` explicitly to have handlers on one endpoint.
"""

from __future__ import annotations

from typing import Any

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node


class LeanNode(Node):
    """:class:`rclpy.node.Node` whose publishers and subscriptions, rclpy's own included
    (``/parameter_events``, the ``use_sim_time`` clock), have no default QoS-event handlers."""

    def create_publisher(self, *args: Any, event_callbacks: Any = None, **kwargs: Any) -> Any:
        if event_callbacks is None:
            event_callbacks = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(*args, event_callbacks=event_callbacks, **kwargs)

    def create_subscription(self, *args: Any, event_callbacks: Any = None, **kwargs: Any) -> Any:
        if event_callbacks is None:
            event_callbacks = SubscriptionEventCallbacks(use_default_callbacks=False)
        return super().create_subscription(*args, event_callbacks=event_callbacks, **kwargs)
