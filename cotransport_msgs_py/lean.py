"""A node whose endpoints cost the executor nothing between messages, and a lean executor.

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

:class:`LeanExecutor` spins such a node at about a quarter of the CPU per message that rclpy's
``SingleThreadedExecutor`` takes: the simulator and every agent run on it.
"""

from __future__ import annotations

import functools
import inspect
from typing import Any

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.task import Task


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


class LeanExecutor:
    """Spins one node with one reused wait set, calling each ready callback directly.

    rclpy's ``SingleThreadedExecutor`` rebuilds its wait set in Python on every wake-up, wraps
    each callback in a ``Task`` and triggers its own guard condition twice per callback, so the
    wait after each callback returns at once, for nothing: about 75 µs of CPU per message
    taken, against about 18 here (docs/performance.md). This executor serves a node's
    subscriptions, timers, guard conditions and services, as the simulator and the agent
    nodes have them; it refuses a node with clients or waitables (``TypeError``), which need
    rclpy's executor. It runs one callback at a time, per wake-up in rclpy's order: timers,
    subscriptions, guard conditions, services (callback groups change nothing in one thread).
    A coroutine callback (the simulator's ``~/step`` service, which answers once its steps are
    taken) runs as a ``Task``: it is resumed at the end of every :meth:`spin_once` until it is
    done, and a service's response goes out then. An entity created or destroyed meanwhile
    counts from the next :meth:`spin_once`.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self._context = node.context
        self._entities: tuple[list, list, list, list] | None = None
        self._wait_set: Any = None
        self._tasks: list[Task] = []

    def _current(self) -> tuple[list, list, list, list]:
        n = self.node
        return list(n.timers), list(n.subscriptions), list(n.guards), list(n.services)

    def _build(self, entities: tuple[list, list, list, list]) -> None:
        n = self.node
        if list(n.clients) or list(n.waitables):
            raise TypeError(f"LeanExecutor: node {n.get_name()} has clients or waitables")
        timers, subs, guards, services = entities
        self._wait_set = _rclpy.WaitSet(
            len(subs), len(guards), len(timers), 0, len(services), 0, self._context.handle
        )
        self._entities = entities

    def _call(self, fn: Any, *args: Any, then: Any = None) -> None:
        """``fn(*args)``, and ``then(result)``; a coroutine function as a task."""
        if not inspect.iscoroutinefunction(fn):
            result = fn(*args)
            if then is not None:
                then(result)
            return

        async def run() -> None:
            result = await fn(*args)
            if then is not None:
                then(result)

        self._tasks.append(Task(run))

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait (``None``: without a timeout) until something is ready, then run what is, then
        resume the tasks not done."""
        entities = self._current()
        if entities != self._entities:
            self._build(entities)
        timers, subs, guards, services = entities
        ws = self._wait_set
        ws.clear_entities()
        for s in subs:
            ws.add_subscription(s.handle)
        for g in guards:
            ws.add_guard_condition(g.handle)
        for t in timers:
            ws.add_timer(t.handle)
        for v in services:
            ws.add_service(v.handle)
        ws.wait(-1 if timeout_sec is None else max(0, round(timeout_sec * 1e9)))
        if not self._context.ok():
            raise ExternalShutdownException()
        ready = ws.get_ready_entities("timer")
        for t in timers:
            if t.handle.pointer in ready and t.handle.is_timer_ready():
                t.handle.call_timer()
                self._call(t.callback)
        ready = ws.get_ready_entities("subscription")
        for s in subs:
            if s.handle.pointer in ready:
                taken = s.handle.take_message(s.msg_type, s.raw)
                if taken is not None:
                    message_only = s._callback_type is Subscription.CallbackType.MessageOnly
                    self._call(s.callback, *(taken[:1] if message_only else taken))
        ready = ws.get_ready_entities("guard_condition")
        for g in guards:
            if g.handle.pointer in ready and g.callback is not None:
                self._call(g.callback)
        ready = ws.get_ready_entities("service")
        for v in services:
            if v.handle.pointer in ready:
                request, header = v.handle.service_take_request(v.srv_type.Request)
                if header is not None:
                    send = functools.partial(_respond, v, header)
                    self._call(v.callback, request, v.srv_type.Response(), then=send)
        self._resume()

    def _resume(self) -> None:
        """Run each task not done on to its next wait; raise the first that failed."""
        tasks, self._tasks = self._tasks, []
        failed = None
        for task in tasks:
            task()
            if not task.done():
                self._tasks.append(task)
            elif failed is None and task.exception() is not None:
                failed = task.exception()
        if failed is not None:
            raise failed

    def shutdown(self) -> None:
        """Let go of the wait set and cancel the tasks not done (the node stays; destroy it as
        usual)."""
        for task in self._tasks:
            task.cancel()
        self._tasks = []
        self._wait_set = None
        self._entities = None


def _respond(service: Any, header: Any, response: Any) -> None:
    service.send_response(response, header)
