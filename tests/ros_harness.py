"""Test harness for tests that start DDS participants and real processes.

* :func:`claim_domain_id` gives this test session a ROS domain of its own: a domain id in
  1..101 held by an exclusive ``flock`` for the life of the session, so concurrent sessions on
  the same machine never share one. Discovery is limited to localhost.
* :class:`Processes` starts processes tagged with an environment variable unique to the test,
  and at teardown stops every process carrying the tag, including grandchildren that left the
  process group (the launcher starts each node in its own session).
* :class:`Output` reads a process's output in a thread, so that a test waits for a line with
  a deadline (never a bare ``readline()``) and a process never blocks on a full pipe.
* :class:`Probe` is an rclpy node with helpers to spin until a condition holds, to read the
  simulator's ``/clock`` and to let a run held at t = 0 (``--start-paused``) go once the
  probe has matched what it reads (:meth:`Probe.resume_when_matched`).
* :func:`wait_until` and :func:`delivered` wait for a condition with a deadline: no test waits
  for a message with a fixed sleep (tests/test_waits.py checks).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Any

REPO = Path(__file__).resolve().parents[1]
TAG_VAR = "COTRANSPORT_TEST_TAG"
SIM_NODE = "cotransport_sim"


def wait_until(cond: Callable[[], Any], timeout_s: float, interval_s: float = 0.02) -> bool:
    """Poll ``cond()`` until it is true or ``timeout_s`` has passed; returns ``cond()``. The
    one place where the tests sleep, between polls of a condition."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return bool(cond())
        time.sleep(interval_s)
    return True


class Output:
    """A process's text output (a pipe), read line by line in a daemon thread into memory: a
    test waits for a line with a deadline (:meth:`wait_for`), reads everything so far
    (:meth:`read`), and the process never blocks on a full pipe however much it writes."""

    def __init__(self, stream: IO[str]) -> None:
        self.lines: list[str] = []
        self.closed = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._pump, args=(stream,), daemon=True)
        self._thread.start()

    def _pump(self, stream: IO[str]) -> None:
        try:
            for line in stream:
                with self._cond:
                    self.lines.append(line)
                    self._cond.notify_all()
        except (OSError, ValueError):
            pass
        finally:
            with self._cond:
                self.closed = True
                self._cond.notify_all()
            with contextlib.suppress(OSError):
                stream.close()

    def wait_for(self, pattern: str, timeout_s: float) -> str | None:
        """The first line so far or to come that matches the regular expression ``pattern``
        (searched), within ``timeout_s``; ``None`` if none did by then or the output ended."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    if rx.search(line):
                        return line
                seen = len(self.lines)
                left = end - time.monotonic()
                if self.closed or left <= 0:
                    return None
                self._cond.wait(left)

    def read(self, timeout_s: float = 10.0) -> str:
        """Everything written so far; waits up to ``timeout_s`` for the end of the output (the
        process and whatever shares the pipe have exited), then returns what there is."""
        with self._cond:
            self._cond.wait_for(lambda: self.closed, timeout_s)
            return "".join(self.lines)


def claim_domain_id() -> tuple[int, IO[str]]:
    """A free domain id and the open lock file that holds it (keep it open)."""
    ids = list(range(1, 102))
    random.shuffle(ids)
    for d in ids:
        fh = open(f"/tmp/cotransport-ros-domain-{d}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return d, fh
    raise RuntimeError("no free ROS domain id in 1..101")


def tagged_pids(tag: str) -> list[int]:
    """Every process whose environment carries ``TAG_VAR=tag``."""
    needle = f"{TAG_VAR}={tag}".encode()
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            env = (entry / "environ").read_bytes()
        except OSError:
            continue
        if needle in env.split(b"\0"):
            out.append(int(entry.name))
    return out


def cmdline(pid: int) -> list[str]:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [p.decode() for p in raw.split(b"\0") if p]


def process_name(pid: int) -> str:
    """The process's ``comm`` (what ``ps`` and ``pgrep -x`` show), empty once it is gone."""
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def agent_pids(pids: Iterable[int], agent: str, namespace: str = "") -> list[int]:
    """The processes of ``agent``'s node among ``pids``: executed (``__ns:=<namespace>/<agent>``
    on its command line) or forked by the launcher (named after the agent,
    :mod:`cotransport_sim.spawn`)."""
    return [
        p
        for p in pids
        if f"__ns:={namespace}/{agent}" in cmdline(p) or process_name(p) == agent[:15]
    ]


class Processes:
    """Start tagged processes; :meth:`stop_all` leaves none of them (or their children)."""

    def __init__(self) -> None:
        self.tag = uuid.uuid4().hex
        self.procs: list[subprocess.Popen] = []

    def env(self, **extra: str) -> dict[str, str]:
        env = dict(os.environ)
        env[TAG_VAR] = self.tag
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
        env["PYTHONUNBUFFERED"] = "1"
        env.update(extra)
        return env

    def start(self, args: list[str], **kw) -> subprocess.Popen:
        """``python args...`` in a session of its own; its ``stdout`` and ``stderr`` are
        :class:`Output` readers (``proc.stderr.read()``, ``proc.stderr.wait_for(...)``)."""
        proc = subprocess.Popen(
            [sys.executable, *args],
            env=self.env(**kw.pop("env", {})),
            cwd=kw.pop("cwd", REPO),
            stdin=kw.pop("stdin", subprocess.DEVNULL),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            errors="replace",
            start_new_session=True,
            **kw,
        )
        proc.stdout, proc.stderr = Output(proc.stdout), Output(proc.stderr)
        self.procs.append(proc)
        return proc

    def running(self) -> list[int]:
        return [p for p in tagged_pids(self.tag) if p != os.getpid()]

    def stop_all(self, grace_s: float = 5.0) -> None:
        for sig, wait in ((signal.SIGINT, grace_s), (signal.SIGKILL, 2.0)):
            pids = self.running()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, sig)
            wait_until(
                lambda: not self.running() and all(p.poll() is not None for p in self.procs), wait
            )
        for p in self.procs:
            p.poll()


def spin_until(executor, cond: Callable[[], bool], timeout_s: float) -> bool:
    """Spin ``executor`` until ``cond()`` or the timeout; returns ``cond()``."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return bool(cond())
        executor.spin_once(timeout_sec=0.05)
    return True


def delivered(subscription, context, timeout_s: float = 10.0) -> bool:
    """Whether a message is waiting in ``subscription``'s queue (delivered, not taken), within
    ``timeout_s``: a wait set of its own (in rclpy ``context``), which takes nothing. For tests
    of an executor that must see a message there before the wait they time
    (``LeanExecutor``'s lazy takes)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, context.handle)
    end = time.monotonic() + timeout_s
    while True:
        ws.clear_entities()
        ws.add_subscription(subscription.handle)
        left = max(0.0, end - time.monotonic())
        ws.wait(round(min(left, 0.1) * 1e9))
        if subscription.handle.pointer in ws.get_ready_entities("subscription"):
            return True
        if time.monotonic() >= end:
            return False


class Probe:
    """A test node with an executor (rclpy's, so that it can call services); keeps the
    simulator's ``/clock``: the newest time (``clock_ns``, -1 before any) and every time
    received in order (``clocks``)."""

    def __init__(self, ctx, name: str = "test_probe") -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock

        from cotransport_msgs_py.convert import time_ns
        from cotransport_msgs_py.qos import CLOCK_QOS

        self.node = Node(name, context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.clock_ns = -1
        self.clocks: list[int] = []

        def on_clock(msg: Clock) -> None:
            self.clock_ns = time_ns(msg.clock)
            self.clocks.append(self.clock_ns)

        self.clock_sub = self.node.create_subscription(Clock, "/clock", on_clock, CLOCK_QOS)

    def until(self, cond: Callable[[], Any], timeout_s: float) -> bool:
        """Spin until ``cond()`` or the timeout; returns ``cond()``."""
        return spin_until(self.executor, cond, timeout_s)

    def nodes(self) -> set[tuple[str, str]]:
        return set(self.node.get_node_names_and_namespaces())

    def call(self, srv_type, name: str, request=None, timeout_s: float = 30.0):
        """Call service ``name`` and return its answer (the test fails without one within
        ``timeout_s``)."""
        client = self.node.create_client(srv_type, name)
        try:
            assert client.wait_for_service(timeout_sec=timeout_s), f"{name} is not offered"
            future = client.call_async(request if request is not None else srv_type.Request())
            assert self.until(future.done, timeout_s), f"{name} did not answer"
            return future.result()
        finally:
            self.node.destroy_client(client)

    def trigger(self, name: str, namespace: str = "/", timeout_s: float = 30.0):
        """Call the simulator's ``std_srvs/Trigger`` service ``name`` (pause, resume, step,
        reset) under the team ``namespace``."""
        from std_srvs.srv import Trigger

        ns = namespace.rstrip("/")
        return self.call(Trigger, f"{ns}/{SIM_NODE}/{name}", timeout_s=timeout_s)

    def held(self, t_ns: int, clocks: int = 2, timeout_s: float = 30.0) -> bool:
        """Whether the simulator stays at ``t_ns``: the next ``clocks`` /clock messages (while
        paused, the simulator repeats the time every 0.5 s) all carry it."""
        start = len(self.clocks)
        ok = self.until(lambda: len(self.clocks) >= start + clocks, timeout_s)
        return ok and set(self.clocks[start:]) == {t_ns}

    def settled(self, clocks: int = 2, timeout_s: float = 30.0) -> int:
        """The time the simulator stays at, once ``clocks`` /clock messages in a row carry
        the same one (a paused simulator repeats it every 0.5 s; a step already under way
        when it was paused may come first)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            start = len(self.clocks)
            self.until(lambda n=start + clocks: len(self.clocks) >= n, end - time.monotonic())
            last = self.clocks[start:]
            if len(last) >= clocks and len(set(last)) == 1:
                return last[0]
        raise AssertionError(f"the simulator's time did not settle: {self.clocks[-5:]}")

    def wait_matched(
        self,
        subscriptions: Iterable = (),
        publishers: Iterable = (),
        namespace: str = "/",
        timeout_s: float = 90.0,
        writers: Iterable[str] = (),
    ) -> None:
        """Wait until a run launched with ``--start-paused`` may go with this probe seeing all
        of it:

        * every one of ``subscriptions`` (the probe's own, created before this call) has
          matched a publisher and every one of ``publishers`` a subscriber (DDS discovery,
          which runs in wall time, done);
        * the simulator holds at t = 0 (every agent connected): its /clock at 0 has come;
        * a ``~/pause`` (a no-op while held) is answered: the simulator's answer goes to a
          reader this probe created after its subscriptions, which the simulator discovers
          after them (DDS announces a participant's readers in order), so by then its
          writers have matched the probe's readers too;
        * the same for each node of ``writers`` (fully qualified names, e.g. an agent's
          ``/follower_1/controller`` whose wrench the probe reads): its ``list_parameters``
          answers, so that node's participant has matched the probe's earlier readers (a
          publisher count seen here is only the probe's side of the discovery).

        Nothing of the run is published before the simulator is resumed or stepped, so the
        probe then gets every message from the first."""
        subscriptions, publishers = list(subscriptions), list(publishers)

        def matched() -> bool:
            return all(s.get_publisher_count() > 0 for s in subscriptions) and all(
                p.get_subscription_count() > 0 for p in publishers
            )

        assert self.until(matched, timeout_s), (
            "not matched: "
            + ", ".join(s.topic_name for s in subscriptions if s.get_publisher_count() == 0)
            + " "
            + ", ".join(p.topic_name for p in publishers if p.get_subscription_count() == 0)
        )
        assert self.until(lambda: 0 in self.clocks, timeout_s), "the simulator is not held at 0"
        assert self.clocks and set(self.clocks) == {0}, f"the run did not hold: {self.clocks[-3:]}"
        answer = self.trigger("pause", namespace)
        assert answer.success and answer.message == "paused at t=0.000 s", answer.message
        from rcl_interfaces.srv import ListParameters

        for fqn in writers:
            self.call(ListParameters, f"{fqn.rstrip('/')}/list_parameters", timeout_s=timeout_s)

    def resume_when_matched(
        self,
        subscriptions: Iterable = (),
        publishers: Iterable = (),
        namespace: str = "/",
        timeout_s: float = 90.0,
    ) -> None:
        """:meth:`wait_matched`, then ``~/resume``."""
        self.wait_matched(subscriptions, publishers, namespace, timeout_s)
        answer = self.trigger("resume", namespace)
        assert answer.success, answer.message

    def step(self, count: int = 1, namespace: str = "/") -> int:
        """``~/step`` ``count`` times (the simulator paused); returns the time reached (ns)."""
        t_ns = -1
        for _ in range(count):
            answer = self.trigger("step", namespace)
            assert answer.success and answer.message.startswith("stepped to t="), answer.message
            t_ns = round(float(answer.message.split("t=")[1].split(" s")[0]) * 1e9)
        return t_ns

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


class ConstantPush:
    """A drop-in controller for tests (``controller_factory: tests.ros_harness:ConstantPush``):
    a constant world-frame wrench, whatever it observes."""

    WRENCH = (3.0, 1.0, -0.2)

    def __init__(self, config) -> None:
        self.name = config.name

    def reset(self) -> None:
        """No state."""

    def step(self, observation):
        import numpy as np

        from cotransport_agent.observation import Command
        from cotransport_msgs_py.types import Wrench

        fx, fy, mz = self.WRENCH
        return Command(np.zeros(4), Wrench(fx, fy, mz, observation.stamp_ns), {"status": "ok"})
