"""How the launcher starts the agents' processes: forked from a launcher that has loaded the
agent node's modules and compiled kernels once (``fork``, the default on Linux), or each
executed afresh as ``python -m cotransport_agent.node`` (``exec``, what ``bringup.launch.py``,
colcon and Docker do).

A forked agent is still its own OS process: it calls ``rclpy.init`` after the fork, so it has
its own context, DDS participant and node, and it reads only its own params file. The launcher
itself never initialises rclpy, so nothing of ROS exists to be shared. What the fork saves is
start-up: importing the node (numpy, numba, scipy, rclpy and the message packages, about 1 s of
CPU per process) and loading numba's cached kernels (about 0.4 s) are done once per launch
instead of once per agent, with the processes competing for 2 cores (docs/performance.md).

A forked agent's ``/proc/<pid>/cmdline`` is the launcher's; its process name (``comm``, what
``ps``, ``top`` and ``pgrep -x`` show) is the agent's name, and the launcher logs each agent's
pid to ``<out>/logs/<agent>.pid``.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Sequence
from typing import IO, Any

from cotransport_agent.stop import flush_stdio

SPAWN_METHODS = ("fork", "exec")
"""How the launcher may start an agent's process."""


def default_spawn() -> str:
    """``fork`` where the OS has it (Linux, macOS), else ``exec``."""
    return "fork" if hasattr(os, "fork") else "exec"


def preload(scenario: Any, kind: str) -> Callable[[list[str]], int]:
    """Import one kind of node (``sim`` or ``agent``) and load every kernel it uses, so that
    processes forked afterwards start with them; returns its entry point. ``sim``: two steps
    of the scenario's world and lasers; ``agent``: :func:`~cotransport_agent.controller.
    warm_up` of each kind of agent (role, lasers or none, operator input). The launcher loads
    the simulator's, forks it, and loads the agents' while the simulator sets up. Bit-identity
    is unaffected: each node builds its own world or controller after the fork, from its own
    params file, and the kernels are pure functions."""
    if kind == "sim":
        from cotransport_sim.episode import warm_up_world
        from cotransport_sim.sim_node import main as sim_main

        warm_up_world(scenario)
        return sim_main
    if kind != "agent":
        raise ValueError(f"no node kind {kind!r}: sim or agent")
    from cotransport_agent.controller import warm_up_kinds
    from cotransport_agent.node import main as agent_main

    warm_up_kinds(scenario.agent_configs().values())
    return agent_main


def _set_process_name(name: str) -> None:
    """The process's ``comm`` (at most 15 bytes: what ``ps`` and ``pgrep -x`` show)."""
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME


class ForkedProcess:
    """A child forked to run ``target(argv)`` (its exit code) in a new session, with stdin
    from /dev/null, stdout and stderr into one pipe read as text lines (:attr:`stdout`), and
    ``env`` as its environment: the part of :class:`subprocess.Popen` the launcher uses
    (``pid``, ``stdout``, ``poll``, ``send_signal``, ``wait``, ``returncode``).

    The launcher must have no other thread when it forks (a thread's locks would stay held in
    the child): :func:`fork_is_safe`. ``close_in_child`` are descriptors the child closes (the
    read ends of the pipes of children forked before it)."""

    def __init__(
        self,
        target: Callable[[list[str]], int],
        argv: list[str],
        env: dict[str, str],
        name: str,
        close_in_child: Sequence[int] = (),
    ) -> None:
        flush_stdio()
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: never returns
            _child(target, argv, env, name, read_fd, write_fd, close_in_child)
        os.close(write_fd)
        self.pid = pid
        self.args = argv
        self.returncode: int | None = None
        self.stdout: IO[str] = os.fdopen(read_fd, "r", errors="replace", buffering=1)
        self._lock = threading.Lock()

    def poll(self) -> int | None:
        """The exit code (``-N`` for signal N), ``None`` while it runs."""
        with self._lock:
            if self.returncode is None:
                try:
                    pid, status = os.waitpid(self.pid, os.WNOHANG)
                except ChildProcessError:
                    self.returncode = 1
                else:
                    if pid == self.pid:
                        self.returncode = os.waitstatus_to_exitcode(status)
            return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import time

        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise TimeoutError(f"process {self.pid} still runs after {timeout} s")
            time.sleep(0.01)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)


def fork_is_safe() -> bool:
    """Whether this process may fork now: no Python thread but this one (the OS threads that
    numpy's BLAS and rclpy's import start wait idle on a condition and hold no lock)."""
    return threading.active_count() == 1


def _child(
    target: Callable[[list[str]], int],
    argv: list[str],
    env: dict[str, str],
    name: str,
    read_fd: int,
    write_fd: int,
    close_in_child: Sequence[int],
) -> None:
    code = 1
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_DFL)
        os.setsid()
        for fd in (read_fd, *close_in_child):
            with contextlib.suppress(OSError):
                os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(write_fd, 1)
        os.dup2(write_fd, 2)
        for fd in (null, write_fd):
            os.close(fd)
        # new streams on the pipe (the launcher's may be anything), unbuffered as an exec'd
        # node's with PYTHONUNBUFFERED=1
        sys.stdout, sys.stderr = (
            io.TextIOWrapper(
                io.FileIO(fd, "w", closefd=False),
                line_buffering=True,
                write_through=True,
                errors="backslashreplace",
            )
            for fd in (1, 2)
        )
        os.environ.clear()
        os.environ.update(env)
        sys.argv = list(argv)
        _set_process_name(name)
        code = target(list(argv))
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            code = e.code or 0
        else:
            print(e.code, file=sys.stderr)
            code = 1
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        flush_stdio()
        os._exit(code if isinstance(code, int) else 1)
