"""LeanNode: endpoints without rclpy's default QoS-event handlers (no waitables for the executor
to poll), that still carry messages, and that take event callbacks when given; LeanExecutor's
waits. A test that times a wait first waits until what it sends has been delivered (queued in
the subscription, ``tests.ros_harness.delivered``), and asserts only that a wait lasted its
timeout (nothing woke it) or ended well before a long one (something did)."""

from __future__ import annotations

import time

import pytest

from tests.extras import why

pytest.importorskip("rclpy", reason=why("ros"), exc_type=ImportError)

from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String

from cotransport_msgs_py.lean import LeanNode
from cotransport_msgs_py.qos import LOCKSTEP_QOS
from tests.ros_harness import delivered, spin_until, wait_until

pytestmark = pytest.mark.ros

LONG_S = 30.0
"""A wait's timeout where something must end it first (at most half of it is allowed)."""


def waited(executor, timeout_s: float, **kw) -> float:
    """Seconds one ``spin_once(timeout_s)`` took."""
    t0 = time.monotonic()
    executor.spin_once(timeout_sec=timeout_s, **kw)
    return time.monotonic() - t0


def witnessed(ctx, topic: str, last: str, depth: int = 10):
    """A reader of ``topic`` in a node of its own, and a wait until it has seen ``last``: the
    writer has sent everything before it (reliable, in order)."""
    node = LeanNode(f"witness{abs(hash(topic))}", context=ctx)
    got: list[str] = []
    node.create_subscription(String, topic, lambda m: got.append(m.data), depth)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    def wait() -> bool:
        try:
            return spin_until(ex, lambda: last in got, 10.0)
        finally:
            ex.shutdown()
            node.destroy_node()

    return wait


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


class Both:
    """Spins a lean executor and rclpy's in turn, one thread (a server and its client)."""

    def __init__(self, *executors) -> None:
        self.executors = executors

    def spin_once(self, timeout_sec: float) -> None:
        for ex in self.executors:
            ex.spin_once(timeout_sec=timeout_sec / len(self.executors))


def test_the_lean_executor_serves_subscriptions_timers_and_services(rclpy_context):
    """What an agent node needs: messages (with their info when the callback asks), timers,
    and services such as rclpy's parameter services, called from another node."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    from cotransport_msgs_py.lean import LeanExecutor

    server = LeanNode("lean_server", context=rclpy_context)
    server.declare_parameter("answer", 42)
    other = LeanNode("lean_other", context=rclpy_context)
    got, infos, ticks = [], [], []
    server.create_subscription(String, "/lean_exec", lambda m: got.append(m.data), LOCKSTEP_QOS)
    server.create_subscription(
        String, "/lean_exec", lambda m, info: infos.append(info), LOCKSTEP_QOS
    )
    server.create_timer(0.01, lambda: ticks.append(1))
    pub = other.create_publisher(String, "/lean_exec", LOCKSTEP_QOS)
    client = other.create_client(GetParameters, "/lean_server/get_parameters")
    lean = LeanExecutor(server)
    plain = SingleThreadedExecutor(context=rclpy_context)
    plain.add_node(other)
    both = Both(lean, plain)
    try:
        assert spin_until(both, lambda: pub.get_subscription_count() == 2 and ticks, 10)
        pub.publish(String(data="hello"))
        assert spin_until(both, lambda: got == ["hello"] and len(infos) == 1, 10), (got, infos)
        assert infos[0]["source_timestamp"] > 0
        assert spin_until(both, client.service_is_ready, 10)
        future = client.call_async(GetParameters.Request(names=["answer"]))
        assert spin_until(both, future.done, 10)
        assert future.result().values[0].integer_value == 42
    finally:
        lean.shutdown()
        plain.shutdown()
        server.destroy_node()
        other.destroy_node()


def test_the_lean_executor_runs_timers_before_subscriptions_and_sees_new_entities(
    rclpy_context,
):
    """Within one wake-up, rclpy's order: a due timer before a message that came with it
    (an agent's realtime step relies on it). An entity created after a spin counts from the
    next one; a spin with nothing ready returns at its timeout."""
    from cotransport_msgs_py.lean import LeanExecutor

    node = LeanNode("lean_order", context=rclpy_context)
    calls: list[str] = []
    sub = node.create_subscription(
        String, "/lean_order", lambda m: calls.append("sub"), LOCKSTEP_QOS
    )
    pub = node.create_publisher(String, "/lean_order", LOCKSTEP_QOS)
    lean = LeanExecutor(node)
    try:
        lean.spin_once(timeout_sec=0.01)
        assert waited(lean, 0.2) >= 0.19 and calls == []
        timer = node.create_timer(0.05, lambda: calls.append("timer"))
        pub.publish(String(data="x"))
        # both the timer and the message are ready now
        assert delivered(sub, rclpy_context) and wait_until(timer.handle.is_timer_ready, 10)
        lean.spin_once(timeout_sec=LONG_S)
        assert calls == ["timer", "sub"]
    finally:
        lean.shutdown()
        node.destroy_node()


def test_a_lazily_taken_subscription_never_wakes_the_spin_and_is_taken_first(rclpy_context):
    """``take_lazily`` (an agent's ``/clock`` in lockstep): its message alone does not end a
    wait, which returns at its timeout and takes it then; with a message of another
    subscription it is taken first, in the same spin."""
    from cotransport_msgs_py.lean import LeanExecutor

    node = LeanNode("lean_lazy", context=rclpy_context)
    calls: list[str] = []
    lazy = node.create_subscription(
        String, "/lean_lazy", lambda m: calls.append("lazy " + m.data), LOCKSTEP_QOS
    )
    eager = node.create_subscription(
        String, "/lean_eager", lambda m: calls.append("eager " + m.data), LOCKSTEP_QOS
    )
    lazy_pub = node.create_publisher(String, "/lean_lazy", LOCKSTEP_QOS)
    eager_pub = node.create_publisher(String, "/lean_eager", LOCKSTEP_QOS)
    lean = LeanExecutor(node)
    lean.take_lazily(lazy)
    try:
        lean.spin_once(timeout_sec=0.01)
        lazy_pub.publish(String(data="a"))
        assert delivered(
            lazy, rclpy_context
        )  # a waited-on subscription would end the next wait at once
        assert waited(lean, 0.3) >= 0.29 and calls == ["lazy a"]
        lazy_pub.publish(String(data="b"))
        eager_pub.publish(String(data="c"))
        assert delivered(lazy, rclpy_context) and delivered(eager, rclpy_context)
        assert waited(lean, LONG_S) < LONG_S / 2
        assert calls == ["lazy a", "lazy b", "eager c"]
    finally:
        lean.shutdown()
        node.destroy_node()


def test_a_lazily_taken_subscription_in_wake_on_ends_that_wait_only(rclpy_context):
    """``spin_once(wake_on=...)`` (the simulator's wait for the wrench it expects last): a
    lazily taken subscription named there ends that wait when its message comes, and the other
    lazily taken ones are taken in the same spin; in a spin without it, it wakes nothing."""
    from cotransport_msgs_py.lean import LeanExecutor

    node = LeanNode("lean_wake_on", context=rclpy_context)
    calls: list[str] = []
    subs, pubs = {}, {}
    for name in ("first", "last"):
        topic = f"/lean_wake_on_{name}"
        subs[name] = node.create_subscription(
            String, topic, lambda m, n=name: calls.append(f"{n} {m.data}"), LOCKSTEP_QOS
        )
        pubs[name] = node.create_publisher(String, topic, LOCKSTEP_QOS)
    lean = LeanExecutor(node)
    for sub in subs.values():
        lean.take_lazily(sub)
    try:
        lean.spin_once(timeout_sec=0.01)
        pubs["first"].publish(String(data="a"))
        assert delivered(subs["first"], rclpy_context)
        assert waited(lean, 0.3, wake_on=[subs["last"]]) >= 0.29
        assert calls == ["first a"]  # the timeout took it
        pubs["first"].publish(String(data="b"))
        pubs["last"].publish(String(data="c"))
        assert delivered(subs["first"], rclpy_context) and delivered(subs["last"], rclpy_context)
        assert waited(lean, LONG_S, wake_on=[subs["last"]]) < LONG_S / 2
        assert calls == ["first a", "first b", "last c"]
        pubs["last"].publish(String(data="d"))
        assert delivered(subs["last"], rclpy_context)
        assert waited(lean, 0.3) >= 0.29 and calls[-1] == "last d"
    finally:
        lean.shutdown()
        node.destroy_node()


def test_a_lazily_taken_subscription_gives_all_it_holds_at_one_wake_up(rclpy_context):
    """Two scans of two lasers on one topic, or a burst of wrenches: every queued message of a
    lazily taken subscription is taken in the one spin (up to its QoS depth), in order; a spin
    cannot wait on a subscription that is not taken lazily."""
    from cotransport_msgs_py.lean import LeanExecutor

    node = LeanNode("lean_burst", context=rclpy_context)
    calls: list[str] = []
    lazy = node.create_subscription(String, "/lean_burst", lambda m: calls.append(m.data), 3)
    eager = node.create_subscription(String, "/lean_burst_eager", lambda m: None, LOCKSTEP_QOS)
    pub = node.create_publisher(String, "/lean_burst", 10)
    lean = LeanExecutor(node)
    lean.take_lazily(lazy)
    try:
        lean.spin_once(timeout_sec=0.01)
        sent = witnessed(rclpy_context, "/lean_burst", "b")
        for data in "ab":
            pub.publish(String(data=data))
        assert sent() and delivered(lazy, rclpy_context)
        lean.spin_once(timeout_sec=LONG_S, wake_on=[lazy])
        assert calls == ["a", "b"]
        sent = witnessed(rclpy_context, "/lean_burst", "g")
        for data in "cdefg":
            pub.publish(String(data=data))
        assert sent() and delivered(lazy, rclpy_context)
        lean.spin_once(timeout_sec=LONG_S, wake_on=[lazy])
        assert calls == ["a", "b", "e", "f", "g"]  # depth 3: the newest three were kept
        with pytest.raises(ValueError, match="lean_burst_eager is not taken lazily"):
            lean.spin_once(timeout_sec=0.01, wake_on=[eager])
    finally:
        lean.shutdown()
        node.destroy_node()


def test_the_lean_executor_refuses_clients_and_waitables(rclpy_context):
    """Clients and waitables other than QoS-event handlers (an action server's, a custom one)
    need rclpy's executor."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.waitable import NumberOfEntities, Waitable

    from cotransport_msgs_py.lean import LeanExecutor

    class Custom(Waitable):
        def __init__(self):
            super().__init__(ReentrantCallbackGroup())

        def is_ready(self, wait_set):
            return False

        def take_data(self):
            return None

        async def execute(self, taken_data):
            return None

        def get_num_entities(self):
            return NumberOfEntities()

        def add_to_wait_set(self, wait_set):
            pass

    with_client = LeanNode("lean_client", context=rclpy_context)
    with_client.create_client(GetParameters, "/nobody/get_parameters")
    with_waitable = LeanNode("lean_waitable", context=rclpy_context)
    with_waitable.add_waitable(Custom())
    try:
        for node in (with_client, with_waitable):
            with pytest.raises(TypeError, match="clients or waitables"):
                LeanExecutor(node).spin_once(timeout_sec=0.01)
    finally:
        with_client.destroy_node()
        with_waitable.destroy_node()


def test_qos_events_are_polled_and_an_ignored_subscription_never_wakes_nor_is_taken(
    rclpy_context,
):
    """A subscription's QoS-event handler (here liveliness: a publisher with a lease matches)
    is served by polling every EVENT_POLL_S, not by waking the executor; a subscription the
    executor ignores (the simulator's liveliness watch) is neither waited on nor taken."""
    from rclpy.duration import Duration
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.qos import LivelinessPolicy, QoSProfile

    from cotransport_msgs_py import lean
    from cotransport_msgs_py.lean import LeanExecutor

    lease = QoSProfile(
        depth=1,
        liveliness=LivelinessPolicy.AUTOMATIC,
        liveliness_lease_duration=Duration(seconds=2),
    )
    node = LeanNode("lean_events", context=rclpy_context)
    other = LeanNode("lean_events_pub", context=rclpy_context)
    events, taken = [], []
    watch = node.create_subscription(
        String,
        "/lean_events",
        taken.append,
        lease,
        event_callbacks=SubscriptionEventCallbacks(
            liveliness=events.append, use_default_callbacks=False
        ),
    )
    assert len(list(node.waitables)) == 1  # the liveliness handler, and only that one
    executor = LeanExecutor(node)
    executor.ignore(watch)
    pub = other.create_publisher(String, "/lean_events", lease)
    try:
        assert spin_until(executor, lambda: watch.get_publisher_count() == 1, 5.0)
        pub.publish(String(data="x"))  # asserts its liveliness: the alive event
        assert delivered(watch, rclpy_context)
        assert waited(executor, 0.3) >= 0.29 and taken == []  # the ignored message woke nothing
        assert spin_until(executor, lambda: bool(events), 5.0)
        assert events[0].alive_count == 1 and events[0].alive_count_change == 1
        assert taken == [] and lean.EVENT_POLL_S <= 0.25
    finally:
        executor.shutdown()
        other.destroy_node()
        node.destroy_node()


def test_an_async_service_answers_once_what_it_awaits_is_done(rclpy_context):
    """As the simulator's ``~/step``: the callback awaits a future that another callback (here
    a guard condition) completes later; the response goes out then, and not before."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.task import Future
    from std_srvs.srv import Trigger

    from cotransport_msgs_py.lean import LeanExecutor

    server = LeanNode("lean_async", context=rclpy_context)
    other = LeanNode("lean_async_client", context=rclpy_context)
    waiting: list[Future] = []

    async def serve(req, res):
        done = Future()
        waiting.append(done)
        res.message = await done
        res.success = True
        return res

    server.create_service(Trigger, "/lean_async/wait", serve)
    release = server.create_guard_condition(lambda: waiting[0].set_result("released"))
    client = other.create_client(Trigger, "/lean_async/wait")
    lean = LeanExecutor(server)
    plain = SingleThreadedExecutor(context=rclpy_context)
    plain.add_node(other)
    both = Both(lean, plain)
    try:
        assert spin_until(both, client.service_is_ready, 10)
        future = client.call_async(Trigger.Request())
        assert spin_until(both, lambda: bool(waiting), 10)
        assert not spin_until(both, future.done, 0.3)  # still waiting
        release.trigger()
        assert spin_until(both, future.done, 10)
        assert future.result().success and future.result().message == "released"
    finally:
        lean.shutdown()
        plain.shutdown()
        server.destroy_node()
        other.destroy_node()
