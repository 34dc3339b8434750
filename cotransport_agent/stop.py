"""A clean stop of a node process on SIGINT or SIGTERM (pure: the ``signal`` module only).

rclpy's own signal handlers shut the context down from under a callback that may be publishing
at that moment, which then raises. Instead the nodes start rclpy with its handlers off
(``SignalHandlerOptions.NO``), install :class:`StopSignals`, and their spin loop checks
:attr:`StopSignals.requested` between callbacks: the current callback always completes, then
the node saves what it must and shuts down. The launcher uses the same flag for its own loop.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import threading
from types import FrameType
from typing import NoReturn

PARENT_PID_VAR = "COTRANSPORT_PARENT_PID"
"""Set by the launcher: the pid whose death must stop this node."""
_PR_SET_PDEATHSIG = 1
STOP_GRACE_S = 15.0
"""After its first SIGINT/SIGTERM a process that has not exited by then (a loop blocked where it
never checks :attr:`StopSignals.requested`) exits anyway, with 128 + the signal: a node whose
launcher died (SIGTERM from ``PR_SET_PDEATHSIG``, and nobody to escalate to SIGKILL) never
outlives it."""


def stop_with_parent() -> None:
    """If started by the launcher (``$COTRANSPORT_PARENT_PID``), get SIGTERM when it dies, even
    by SIGKILL, so no node outlives it (Linux ``PR_SET_PDEATHSIG``; elsewhere a no-op)."""
    parent = os.environ.get(PARENT_PID_VAR)
    if not parent:
        return
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if str(os.getppid()) != parent:  # it died before the request was in place
        os.kill(os.getpid(), signal.SIGTERM)


class StopSignals:
    """Records the first SIGINT/SIGTERM instead of raising."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, grace_s: float | None = STOP_GRACE_S) -> None:
        self.signum: int | None = None
        self.grace_s = grace_s
        self._previous: dict[int, object] = {}

    def install(self, follow_parent: bool = True) -> StopSignals:
        """Install the handlers; a node also asks for SIGTERM on the launcher's death."""
        self._previous = {s: signal.signal(s, self._record) for s in self.SIGNALS}
        if follow_parent:
            stop_with_parent()
        return self

    def restore(self) -> None:
        """Put back the handlers that were there before :meth:`install`."""
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}

    def _record(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
            if self.grace_s is not None:
                timer = threading.Timer(self.grace_s, os._exit, args=(128 + signum,))
                timer.daemon = True
                timer.start()

    @property
    def requested(self) -> bool:
        return self.signum is not None


def flush_stdio() -> None:
    """Flush stdout and stderr, whatever stands in the way (a closed pipe; a reentrant flush,
    when a signal handler runs during a write): before ``os._exit`` or ``os.fork``, which
    leave Python's buffers unwritten or copy them."""
    import sys

    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()


def exit_now(code: int) -> NoReturn:
    """End the process with ``code`` once a command is done: the ``atexit`` handlers run
    (logging's flush among them) and stdout and stderr are flushed, then ``os._exit`` skips the
    interpreter's teardown, which frees every loaded module's objects one by one: about 0.6 s
    after a run and 1.2 s after a launch, whose process has loaded numba's kernels, rclpy,
    matplotlib and both nodes' modules (measured on 2 cores, docs/performance.md). Only for a
    command's last line: files must be closed and child processes stopped before."""
    import atexit

    try:
        atexit._run_exitfuncs()
    finally:
        flush_stdio()
        os._exit(code)
