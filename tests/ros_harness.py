"""Test harness for tests that start DDS participants and real processes.

* :func:`claim_domain_id` gives this test session a ROS domain of its own: a domain id in
  1..101 held by an exclusive ``flock`` for the life of the session, so concurrent sessions on
  the same machine never share one. Discovery is limited to localhost.
* :class:`Processes` starts processes tagged with an environment variable unique to the test,
  and at teardown stops every process carrying the tag, including grandchildren that left the
  process group (the launcher starts each node in its own session).
* :class:`GraphProbe` is an rclpy node with helpers to spin until a condition holds.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import IO

REPO = Path(__file__).resolve().parents[1]
TAG_VAR = "COTRANSPORT_TEST_TAG"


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
        proc = subprocess.Popen(
            [sys.executable, *args],
            env=self.env(**kw.pop("env", {})),
            cwd=kw.pop("cwd", REPO),
            stdout=kw.pop("stdout", subprocess.PIPE),
            stderr=kw.pop("stderr", subprocess.PIPE),
            text=True,
            start_new_session=True,
            **kw,
        )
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
            end = time.monotonic() + wait
            while self.running() and time.monotonic() < end:
                for p in self.procs:
                    p.poll()
                time.sleep(0.05)
        for p in self.procs:
            with contextlib.suppress(Exception):
                p.communicate(timeout=1.0)


def spin_until(executor, cond: Callable[[], bool], timeout_s: float) -> bool:
    """Spin ``executor`` until ``cond()`` or the timeout; returns ``cond()``."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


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
