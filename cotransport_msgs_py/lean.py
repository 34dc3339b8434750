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
its own side. Pass ``event_callbacks`` explicitly to have handlers on one endpoint: the
executor polls them every :data:`EVENT_POLL_S` instead of waiting on them (the simulator's
liveliness watch on each agent's wrench, :func:`~cotransport_msgs_py.qos.liveliness_watch_qos`).

:class:`LeanExecutor` spins such a node at about a quarter of the CPU per message that rclpy's
``SingleThreadedExecutor`` takes: the simulator and every agent run on it.
"""

from __future__ import annotations

import functools
import inspect
import time
from collections.abc import Iterable
from typing import Any

from rclpy.event_handler import EventHandler, PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.task import Task

EVENT_POLL_S = 0.25
"""How often :class:`LeanExecutor` polls the QoS events of a node's endpoints (liveliness):
they are rare, and a wait set with them costs every wake-up (see the module docstring)."""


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
    nodes have them, and the QoS-event handlers an endpoint was given, polled every
    :data:`EVENT_POLL_S` (an event stays pending in DDS until it is taken, so none is lost; it
    is only seen up to that much later); it refuses a node with clients or other waitables
    (``TypeError``), which need rclpy's executor. A subscription may be ignored
    (:meth:`ignore`): one that exists for its QoS events only. It runs one callback at a time,
    per wake-up in rclpy's order: timers, subscriptions, guard conditions, services (callback
    groups change nothing in one thread), after the subscriptions it takes lazily
    (:meth:`take_lazily`). A coroutine callback (the simulator's ``~/step`` service, which
    answers once its steps are taken) runs as a ``Task``: it is resumed at the end of every
    :meth:`spin_once` until it is done, and a service's response goes out then. An entity
    created or destroyed meanwhile counts from the
    next :meth:`spin_once`.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self._context = node.context
        self._entities: tuple[tuple, tuple, tuple, tuple] | None = None
        self._wait_set: Any = None
        self._tasks: list[Task] = []
        self._lazy: set[Subscription] = set()
        self._ignored: set[Subscription] = set()
        self._events: list[EventHandler] = []
        self._event_wait_set: Any = None
        self._polled_at = time.monotonic()

    def ignore(self, subscription: Subscription) -> None:
        """Never wait on ``subscription`` nor take its messages (DDS keeps at most its QoS
        depth of them): a subscription that exists for its QoS events (a liveliness watch)."""
        self._ignored.add(subscription)
        self._entities = None

    def take_lazily(self, subscription: Subscription) -> None:
        """Leave ``subscription`` out of the wait set: its messages are taken at every wake-up
        (whatever woke the spin: another message, a timer, its timeout), first, all that are
        queued (at most its QoS depth per spin), and never wake it themselves. For messages
        that come with or just before one that does wake the node, each of which would cost a
        wake-up of its own: in lockstep an agent's scans and ``/clock``, the simulator's
        wrenches and diagnostics (docs/ros.md). One spin can still wait on it (``wake_on``)."""
        self._lazy.add(subscription)
        self._entities = None

    def _current(self) -> tuple[tuple, ...]:
        # rclpy's own lists (Node.timers etc. are generators over them): a cheap check per spin
        n = self.node
        return (
            tuple(n._timers),
            tuple(n._subscriptions),
            tuple(n._guards),
            tuple(n._services),
            tuple(n.waitables),
        )

    def _build(self, entities: tuple[tuple, ...]) -> None:
        """The wait set and, per entity, what a spin needs of it, looked up once: its handle,
        the handle's pointer (as the wait set reports it ready), its callback and whether that
        is a coroutine function."""
        n = self.node
        timers, subs, guards, services, waitables = entities
        if list(n.clients) or any(not isinstance(w, EventHandler) for w in waitables):
            raise TypeError(f"LeanExecutor: node {n.get_name()} has clients or waitables")
        self._events = list(waitables)
        self._event_wait_set = (
            _rclpy.WaitSet(0, 0, 0, 0, 0, len(waitables), self._context.handle)
            if waitables
            else None
        )
        subs = tuple(s for s in subs if s not in self._ignored)
        self._entities = entities
        self._timers = [(t.handle, t.handle.pointer, t.callback) for t in timers]
        message_only = Subscription.CallbackType.MessageOnly
        records = {
            s: (s.handle, s.handle.pointer, s.msg_type, s.raw, s.callback,
                s._callback_type is message_only)
            for s in subs
        }  # fmt: skip
        self._subs = [r for s, r in records.items() if s not in self._lazy]
        self._lazy_subs = [
            (*r, max(1, s.qos_profile.depth)) for s, r in records.items() if s in self._lazy
        ]
        self._lazy_handles = {s: r[0] for s, r in records.items() if s in self._lazy}
        self._guards = [(g.handle, g.handle.pointer, g.callback) for g in guards]
        self._services = [(v, v.handle, v.handle.pointer, v.srv_type) for v in services]
        self._handles = (
            [s[0] for s in self._subs],
            [g[0] for g in self._guards],
            [t[0] for t in self._timers],
            [v[1] for v in self._services],
        )
        self._coroutine: dict[Any, bool] = {}
        self._wait_set = _rclpy.WaitSet(
            len(subs), len(guards), len(timers), 0, len(services), 0, self._context.handle
        )

    def _call(self, fn: Any, *args: Any, then: Any = None) -> None:
        """``fn(*args)``, and ``then(result)``; a coroutine function as a task."""
        coroutine = self._coroutine.get(fn)
        if coroutine is None:
            coroutine = self._coroutine[fn] = inspect.iscoroutinefunction(fn)
        if not coroutine:
            result = fn(*args)
            if then is not None:
                then(result)
            return

        async def run() -> None:
            result = await fn(*args)
            if then is not None:
                then(result)

        self._tasks.append(Task(run))

    def _take(self, subs: list[tuple], ready: Any) -> None:
        """Take and hand on a message of each of ``subs`` whose pointer is in ``ready``."""
        for h, pointer, msg_type, raw, callback, message_only in subs:
            if pointer in ready:
                taken = h.take_message(msg_type, raw)
                if taken is not None:
                    self._call(callback, *(taken[:1] if message_only else taken))

    def _take_lazily(self) -> None:
        """Take and hand on what each lazily taken subscription holds, up to its depth."""
        for h, _, msg_type, raw, callback, message_only, depth in self._lazy_subs:
            for _ in range(depth):
                taken = h.take_message(msg_type, raw)
                if taken is None:
                    break
                self._call(callback, *(taken[:1] if message_only else taken))

    def spin_once(
        self, timeout_sec: float | None = None, wake_on: Iterable[Subscription] = ()
    ) -> None:
        """Wait (``None``: without a timeout) until something is ready, then run what is, then
        resume the tasks not done. ``wake_on``: lazily taken subscriptions (:meth:`take_lazily`)
        that may end this wait too, as any other does: the simulator in lockstep waits on the
        one wrench it expects last and takes the others lazily (docs/ros.md); ``ValueError``
        for one that is not taken lazily."""
        entities = self._current()
        if entities != self._entities:
            self._build(entities)
        ws = self._wait_set
        ws.clear_entities()
        subs, guards, timers, services = self._handles
        for h in subs:
            ws.add_subscription(h)
        for s in wake_on:
            h = self._lazy_handles.get(s)
            if h is None:
                raise ValueError(f"wake_on: {s.topic_name} is not taken lazily (take_lazily)")
            ws.add_subscription(h)
        for h in guards:
            ws.add_guard_condition(h)
        for h in timers:
            ws.add_timer(h)
        for h in services:
            ws.add_service(h)
        ws.wait(-1 if timeout_sec is None else max(0, round(timeout_sec * 1e9)))
        if not self._context.ok():
            raise ExternalShutdownException()
        self._take_lazily()
        if timers:
            ready = ws.get_ready_entities("timer")
            for h, pointer, callback in self._timers:
                if pointer in ready and h.is_timer_ready():
                    h.call_timer()
                    self._call(callback)
        self._take(self._subs, ws.get_ready_entities("subscription"))
        if guards:
            ready = ws.get_ready_entities("guard_condition")
            for _, pointer, callback in self._guards:
                if pointer in ready and callback is not None:
                    self._call(callback)
        if services:
            ready = ws.get_ready_entities("service")
            for v, h, pointer, srv_type in self._services:
                if pointer in ready:
                    request, header = h.service_take_request(srv_type.Request)
                    if header is not None:
                        send = functools.partial(_respond, v, header)
                        self._call(v.callback, request, srv_type.Response(), then=send)
        if self._events and time.monotonic() - self._polled_at >= EVENT_POLL_S:
            self._poll_events()
        if self._tasks:
            self._resume()

    def _poll_events(self) -> None:
        """Take and hand on the QoS events that are pending (a wait of zero on them alone)."""
        self._polled_at = time.monotonic()
        ws = self._event_wait_set
        ws.clear_entities()
        for e in self._events:
            e.add_to_wait_set(ws)
        ws.wait(0)
        for e in self._events:
            if e.is_ready(ws):
                data = e.take_data()
                if data is not None and e.callback is not None:
                    self._call(e.callback, data)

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
        self._event_wait_set = None
        self._entities = None


def _respond(service: Any, header: Any, response: Any) -> None:
    service.send_response(response, header)
