"""A sweep's results.csv as a Markdown table, one row per grid point over its seeds.

    python -m cotransport_sim.sweep_table DIR [DIR ...] [--label NAME ...] [--per-seed]

Columns: safe runs / runs (cotransport_sim.safety), the worst min clearance, the longest speed
and spin violations, the largest peak force, saturation time, tracking RMSE and the largest
follower force total variation (the mean of sum |dF| per second). Prints to stdout; writes
nothing. docs/robustness.md is made of these tables.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Sequence
from pathlib import Path

FIXED = {"run_id", "seed", "status", "safe", "failures", "error"}


def _f(row: dict[str, str], key: str) -> float:
    try:
        return float(row.get(key, "") or "nan")
    except ValueError:
        return math.nan


def _worst(values: Sequence[float], fn) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return fn(finite) if finite else math.nan


def read_rows(folder: Path) -> tuple[list[str], list[dict[str, str]]]:
    """The axis columns and the rows of ``folder/results.csv``."""
    with (folder / "results.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        header = reader.fieldnames or []
    axes = header[1 : header.index("seed")] if "seed" in header else []
    return axes, rows


def _fmt(v: float, spec: str) -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def table(folder: Path, label: str | None = None, per_seed: bool = False) -> str:
    """The Markdown table of one sweep folder (a row per grid point, or per run)."""
    axes, rows = read_rows(folder)
    if per_seed:
        axes = [*axes, "seed"]
    groups: dict[tuple[str, ...], list[dict[str, str]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[a] for a in axes), []).append(r)
    first = axes or ["scene"]
    head = [
        *first,
        "safe",
        "min clearance (m)",
        "speed / spin viol. (s)",
        "peak force (N)",
        "saturated (s)",
        "tracking RMSE (m)",
        "follower TV (N/s)",
        "statuses",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, rs in groups.items():
        safe = sum(r["safe"] == "True" for r in rs)
        statuses = sorted({r["status"] for r in rs})
        cells = [
            *(key or (label or folder.name,)),
            f"{safe}/{len(rs)}",
            _fmt(_worst([_f(r, "min_clearance_m") for r in rs], min), ".3f"),
            _fmt(_worst([_f(r, "speed_violation_s") for r in rs], max), ".2f")
            + " / "
            + _fmt(_worst([_f(r, "omega_violation_s") for r in rs], max), ".2f"),
            _fmt(_worst([_f(r, "peak_force_n") for r in rs], max), ".1f"),
            _fmt(_worst([_f(r, "saturation_s") for r in rs], max), ".2f"),
            _fmt(_worst([_f(r, "tracking_rmse_m") for r in rs], max), ".3f"),
            _fmt(_worst([_f(r, "max_follower_force_tv_nps") for r in rs], max), ".1f"),
            ", ".join(statuses),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cotransport_sim.sweep_table", description=__doc__)
    p.add_argument("folders", nargs="+", type=Path)
    p.add_argument("--label", action="append", default=[], help="row label of a seed-only sweep")
    p.add_argument("--per-seed", action="store_true", help="one row per run")
    args = p.parse_args(argv)
    for i, folder in enumerate(args.folders):
        if not (folder / "results.csv").is_file():
            print(f"sweep_table error: {folder}: no results.csv", file=sys.stderr)
            return 2
        label = args.label[i] if i < len(args.label) else None
        print(table(folder, label, args.per_seed))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
