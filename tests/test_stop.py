"""cotransport_agent/stop.py: a signal is recorded, and a process that never looks at the flag
still exits after the grace period (a node whose launcher died has nobody to escalate)."""

from __future__ import annotations

import signal
import subprocess
import textwrap

from cotransport_agent.stop import StopSignals

BLOCKED = textwrap.dedent(
    """
    import sys, threading
    from cotransport_agent.stop import StopSignals
    stop = StopSignals(grace_s={grace}).install(follow_parent=False)
    print("ready", flush=True)
    threading.Event().wait()  # blocked for good: never checks stop.requested
    """
)


def _blocked(processes, grace):
    proc = processes.start(["-c", BLOCKED.format(grace=grace)])
    assert proc.stdout.wait_for("^ready", 60) is not None
    return proc


def test_the_first_signal_is_recorded_and_the_handlers_restored():
    before = signal.getsignal(signal.SIGTERM)
    stop = StopSignals(grace_s=None).install(follow_parent=False)
    try:
        assert not stop.requested
        stop._record(signal.SIGTERM, None)
        stop._record(signal.SIGINT, None)
        assert stop.requested and stop.signum == signal.SIGTERM
    finally:
        stop.restore()
    assert signal.getsignal(signal.SIGTERM) == before


def test_a_process_blocked_after_sigterm_exits_after_the_grace_period(processes):
    proc = _blocked(processes, 0.5)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM


def test_without_a_grace_period_only_the_flag_is_set(processes):
    """``grace_s=None`` (the launcher, which stops its children by a schedule of its own): the
    signal is recorded and the process goes on (it answers after the signal); SIGKILL ends it."""
    code = textwrap.dedent(
        """
        import signal, sys
        from cotransport_agent.stop import StopSignals
        stop = StopSignals(grace_s=None).install(follow_parent=False)
        print("ready", flush=True)
        while not stop.requested:
            signal.pause()
        print("recorded", stop.signum, flush=True)
        for line in sys.stdin:
            print("alive", flush=True)
        """
    )
    proc = processes.start(["-c", code], stdin=subprocess.PIPE)
    assert proc.stdout.wait_for("^ready", 60) is not None
    proc.send_signal(signal.SIGTERM)
    assert proc.stdout.wait_for(f"^recorded {int(signal.SIGTERM)}$", 60) is not None
    proc.stdin.write("still there?\n")
    proc.stdin.flush()
    assert proc.stdout.wait_for("^alive$", 60) is not None
    assert proc.poll() is None
    proc.kill()
    assert proc.wait(timeout=60) == -signal.SIGKILL
