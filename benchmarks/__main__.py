"""Run the benchmarks and print their table, anchors beside each measurement.

    python -m benchmarks [--quick] [--only NAME ...] [--json FILE]

Every number is measured in this run on this machine, the anchors too, so the ratios hold
whatever the machine. ``--quick`` (about 1.5 minutes) only proves that every benchmark runs: CI
runs it; its numbers are rougher. Sections: commands (each command whole, as a user waits
for it), follower, lasers, diagnostics, messages, inprocess, ros, scaling.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import asdict

from benchmarks import commands, diagnostics, follower, inprocess, lasers, messages, ros_lockstep
from benchmarks.common import Row

SECTIONS: dict[str, Callable[[bool], list[Row]]] = {
    "commands": commands.run,  # first: what a user waits for
    "follower": follower.run,
    "lasers": lasers.run,
    "diagnostics": diagnostics.run,
    "messages": messages.run,
    "inprocess": inprocess.run,
    "ros": ros_lockstep.run,
    "scaling": lambda quick: inprocess.run_scaling(quick) + ros_lockstep.run_scaling(quick),
}


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numpy

    return (
        f"{model}, {os.cpu_count()} cores; Python {platform.python_version()}, "
        f"numpy {numpy.__version__}"
    )


def _fmt(v: float | None) -> str:
    if v is None:
        return ""
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def table(rows: list[Row]) -> str:
    out = [
        "| what | measured | target | met | anchor (same run) | note |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        met = "" if r.met is None else ("yes" if r.met else "**no**")
        anchor = f"{r.anchor}: {_fmt(r.anchor_value)} {r.unit}" if r.anchor else ""
        out.append(
            f"| {r.what} | {_fmt(r.value)} {r.unit} | {r.target} | {met} | {anchor} | {r.note} |"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="short runs: prove that they run")
    p.add_argument("--only", nargs="+", choices=sorted(SECTIONS), help="these sections only")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = p.parse_args(argv)
    rows: list[Row] = []
    t0 = time.perf_counter()
    for name in args.only or list(SECTIONS):
        t = time.perf_counter()
        print(f"[{name}] ...", file=sys.stderr, flush=True)
        rows += SECTIONS[name](args.quick)
        print(f"[{name}] {time.perf_counter() - t:.1f} s", file=sys.stderr, flush=True)
    print(
        f"Machine: {machine()}. {'Quick' if args.quick else 'Full'} run, "
        f"{time.perf_counter() - t0:.0f} s.\n"
    )
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                {"machine": machine(), "quick": args.quick, "rows": [asdict(r) for r in rows]},
                fh,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
