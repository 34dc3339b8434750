"""The garbage collector kept off the steps of a run (pure: the ``gc`` module only).

A node or an in-process run builds its objects before its first step: about 100,000 that the
collector tracks (rclpy, numpy, numba's type system, the controllers). CPython's full
collections traverse every one of them, and the run's own allocations set one off every
thousand steps or so: 80-100 ms each in every agent of a lockstep launch, with the whole team
waiting on that agent, for nothing: none of them found any garbage (docs/performance.md, the
fifth round). Frozen (``gc.freeze``), the start-up objects sit in the permanent generation,
which collections skip; they are still freed by reference counting, but a frozen object that
later becomes part of a garbage cycle stays until it is unfrozen (in a node: a start-up object
dropped later, such as the first world after a simulator ``~/reset``; at most the start-up's
size). Collections then look only at what the run itself allocates.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


def freeze_start_up() -> None:
    """For a process that runs one loop until it exits (a node), once its start-up is done:
    collect the start-up's garbage, then freeze every object left."""
    gc.collect()
    gc.freeze()


@contextlib.contextmanager
def frozen() -> Iterator[None]:
    """The objects that exist on entry frozen while inside, unfrozen on the way out (a run in a
    process that does more: a sweep's worker, a test). Garbage frozen with them is collected
    after the exit, not leaked. Inside another freeze (an outer ``frozen``, or
    :func:`freeze_start_up`) it freezes the newer objects too and unfreezes nothing: the
    outermost one does (``gc`` is process-wide: threads share it)."""
    outermost = gc.get_freeze_count() == 0
    gc.freeze()
    try:
        yield
    finally:
        if outermost:
            gc.unfreeze()
