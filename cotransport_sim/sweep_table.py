"""A sweep's results.csv as a Markdown table, one row per grid point over its seeds.

    python -m cotransport_sim.sweep_table DIR [DIR ...] [--label NAME ...] [--per-seed]

Columns: barrier-safe runs / runs and collision-free runs / runs (cotransport_sim.safety), the
worst min clearance, the longest time h_d was below zero and its lowest value, the longest times
h_v and h_omega were below zero, the largest peak force, saturation time, tracking RMSE, path
deviation and the largest follower force total variation (the mean of sum |dF| per second).
Prints to stdout; writes nothing. docs/robustness.md is made of these tables.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Sequence
from pathlib import Path

FIXED = {"run_id", "seed", "status", "safe", "collision_free", "failures", "error"}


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
        "barrier-safe",
        "collision-free",
        "min clearance (m)",
        "h_d < 0 (s) / min h_d (m²)",
        "h_v / h_ω < 0 (s)",
        "peak force (N)",
        "saturated (s)",
        "tracking RMSE (m)",
        "path dev. max (m)",
        "follower TV (N/s)",
        "statuses",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, rs in groups.items():
        safe = sum(r["safe"] == "True" for r in rs)
        free = sum(r.get("collision_free") == "True" for r in rs)
        statuses = sorted({r["status"] for r in rs})

        def worst(key: str, fn, spec: str, rs=rs) -> str:
            return _fmt(_worst([_f(r, key) for r in rs], fn), spec)

        cells = [
            *(key or (label or folder.name,)),
            f"{safe}/{len(rs)}",
            f"{free}/{len(rs)}",
            worst("min_clearance_m", min, ".3f"),
            worst("h_d_violation_s", max, ".2f") + " / " + worst("min_h_d", min, ".4f"),
            worst("h_v_violation_s", max, ".2f") + " / " + worst("h_omega_violation_s", max, ".2f"),
            worst("peak_force_n", max, ".1f"),
            worst("saturation_s", max, ".2f"),
            worst("tracking_rmse_m", max, ".3f"),
            worst("path_deviation_max_m", max, ".2f"),
            worst("max_follower_force_tv_nps", max, ".1f"),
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
