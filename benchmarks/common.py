"""What every benchmark returns, and the timing helpers they share."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Row:
    """One line of the benchmark table: a measurement, its target, and the anchor measured in
    the same run on the same machine (``anchor`` names it, ``anchor_value`` is its number)."""

    what: str
    value: float
    unit: str
    target: str = ""
    met: bool | None = None
    anchor: str = ""
    anchor_value: float | None = None
    note: str = ""
    extra: dict[str, float] = field(default_factory=dict)


def faster(speedup: float) -> str:
    """``speedup`` (the anchor's time over ours) in words: "2.1× faster", or "1.3× slower"."""
    return f"{speedup:.1f}× faster" if speedup >= 1.0 else f"{1.0 / speedup:.1f}× slower"


def median_time(fn: Callable[[], object], repeats: int, inner: int = 1) -> float:
    """Median wall time of ``inner`` calls of ``fn`` over ``repeats`` repeats, per call (s)."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter() - t0) / inner)
    return statistics.median(out)


def per_call_times(fn: Callable[[object], object], items: list) -> list[float]:
    """Wall time of ``fn(item)`` for each item (s)."""
    out = []
    for it in items:
        t0 = time.perf_counter()
        fn(it)
        out.append(time.perf_counter() - t0)
    return out
