"""Progress bars (tqdm) for run, launch and sweep: on a terminal only, unless asked."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any


def enabled(choice: str | bool | None) -> bool:
    """``auto`` / ``None``: when standard error is a terminal; ``on`` / ``True``; ``off``."""
    if choice in (None, "auto"):
        return sys.stderr.isatty()
    return choice in (True, "on")


class _NoBar:
    """What :func:`progress_bar` gives when it is off: no tqdm at all (a disabled tqdm still
    creates a multiprocessing lock, which a sweep's worker would leak when interrupted)."""

    n = 0

    def update(self, n: float = 1) -> None:
        self.n += n

    def close(self) -> None:
        pass

    def set_postfix(self, *args: object, **kwargs: object) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def progress_bar(total: float, *, unit: str, desc: str, show: str | bool | None) -> Any:
    """A tqdm bar on standard error if :func:`enabled`, else a silent stand-in."""
    if not enabled(show):
        return _NoBar()
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit=unit,
        desc=desc,
        file=sys.stderr,
        dynamic_ncols=True,
        leave=True,
    )


class StepFileProgress:
    """The launcher's bar: the simulator node keeps ``<steps taken> <steps>`` in a file
    (its ``progress_file`` parameter); :meth:`poll` moves the bar to it."""

    def __init__(self, path: Path, show: str | bool | None) -> None:
        self.path = path
        self.show = show
        self.bar: Any = None
        self.done = 0

    @property
    def shown(self) -> bool:
        return enabled(self.show)

    def poll(self) -> None:
        if not self.shown:
            return
        try:
            steps, total = (int(v) for v in self.path.read_text().split())
        except (OSError, ValueError):
            return
        if self.bar is None:
            self.bar = progress_bar(total, unit="step", desc="launch", show=self.show)
        if steps > self.done:
            self.bar.update(steps - self.done)
            self.done = steps

    def close(self) -> None:
        self.poll()
        if self.bar is not None:
            self.bar.close()
        for p in (self.path, self.path.with_name(self.path.name + ".tmp")):
            p.unlink(missing_ok=True)
