"""The plots of a sweep, drawn from its results rows (see :mod:`cotransport_sim.sweep`).

- ``axis_<key>.png`` per axis: the verdicts' rates (barrier-safe, the ``safe`` column, and
  collision-free beside it), min clearance, peak force and the barriers' time below zero
  (``h_d_violation_s + h_v_violation_s + h_omega_violation_s``) against the axis value. Each
  dot is a run; the line is the mean over seeds (and the other axes' values), the band the
  min-max.
- ``heatmap_<key1>__<key2>.png`` per pair of axes: barrier-safe rate and the worst min
  clearance.
- ``summary.png`` when nothing is swept (seeds only): the same four quantities per seed.

Numeric axes are drawn to scale; any other values (strings, lists) as evenly spaced categories.
A run that raised counts as not safe and has no metrics. Only the object-oriented matplotlib API
is used (``Figure`` + Agg canvas), so plotting never touches pyplot's global state.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 100
QUANTITIES = (
    ("success", "barrier-safe (and collision-free) rate", None),
    ("min_clearance_m", "min clearance (m)", 0.0),
    ("peak_force_n", "peak force (N)", None),
    ("violation_s", "h_d + h_v + h_omega below zero (s)", None),
)
"""(key, label, reference line) of each panel."""

Row = Mapping[str, Any]


def _text(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, float):
        return f"{value:g}"
    return json.dumps(value, separators=(",", ":"), default=str)


def _key(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def _file_part(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", key)


def _number(value: Any) -> float:
    if value is None or isinstance(value, bool):
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def quantity(row: Row, key: str) -> float:
    """One panel's value for a run (NaN when the run has none)."""
    if key == "success":
        return 1.0 if row.get("safe") else 0.0
    if key == "collision_free":
        return 1.0 if row.get("collision_free") else 0.0
    if row.get("status") == "error":
        return math.nan
    if key == "violation_s":
        return sum(_number(row.get(f"h_{k}_violation_s")) for k in ("d", "v", "omega"))
    return _number(row.get(key))


def is_numeric(values: Sequence[Any]) -> bool:
    """Whether an axis is drawn to scale (all values are finite numbers, not booleans)."""
    return all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values
    )


def _positions(values: Sequence[Any]) -> tuple[np.ndarray, bool]:
    if is_numeric(values):
        return np.asarray(values, dtype=float), True
    return np.arange(len(values), dtype=float), False


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    tmp = path.with_name(path.name + ".tmp")
    fig.savefig(tmp, dpi=DPI, format="png")
    os.replace(tmp, path)
    return path


def _panel(ax: Axes, x: np.ndarray, groups: list[np.ndarray], key: str, ref: float | None) -> None:
    means = np.full(len(x), math.nan)
    lows, highs = means.copy(), means.copy()
    for i, vals in enumerate(groups):
        finite = vals[np.isfinite(vals)]
        if finite.size:
            means[i], lows[i], highs[i] = finite.mean(), finite.min(), finite.max()
            ax.plot(np.full(finite.size, x[i]), finite, "o", ms=3, color="0.4", alpha=0.5)
    order = np.argsort(x)
    ax.fill_between(x[order], lows[order], highs[order], color="C0", alpha=0.2, label="min-max")
    ax.plot(x[order], means[order], "-o", color="C0", ms=5, label="mean")
    if ref is not None:
        ax.axhline(ref, color="k", ls=":", lw=1)
    if key == "success":
        ax.set_ylim(-0.05, 1.05)


def _collision_free_line(ax: Axes, x: np.ndarray, groups: list[np.ndarray]) -> None:
    """The collision-free rate beside the barrier-safe one (dashed)."""
    means = np.asarray([g.mean() if g.size else math.nan for g in groups])
    order = np.argsort(x)
    ax.plot(x[order], means[order], "--s", color="C1", ms=4, label="collision-free")


def plot_axis(rows: Sequence[Row], key: str, values: Sequence[Any], path: Path) -> Path:
    """The four quantities against one axis' values."""
    x, numeric = _positions(values)
    fig = Figure(figsize=(10.0, 7.0))
    subplots = fig.subplots(2, 2).ravel()
    by_value: dict[str, list[Row]] = {_key(v): [] for v in values}
    for row in rows:
        by_value.setdefault(_key(row.get(key)), []).append(row)
    for ax, (q, label, ref) in zip(subplots, QUANTITIES, strict=True):
        groups = [np.asarray([quantity(r, q) for r in by_value[_key(v)]]) for v in values]
        _panel(ax, x, groups, q, ref)
        if q == "success":
            free = [
                np.asarray([quantity(r, "collision_free") for r in by_value[_key(v)]])
                for v in values
            ]
            _collision_free_line(ax, x, free)
        ax.set_ylabel(label)
        ax.set_xlabel(key)
        ax.set_xticks(x, [_text(v) for v in values], rotation=0 if numeric else 20)
        ax.margins(x=0.08)
        ax.grid(alpha=0.3)
    subplots[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{key}: each dot a run, mean and min-max over seeds and other axes")
    fig.tight_layout()
    return _save(fig, path)


def _cells(
    rows: Sequence[Row], a: tuple[str, Sequence[Any]], b: tuple[str, Sequence[Any]], q: str, how
) -> np.ndarray:
    ia = {_key(v): i for i, v in enumerate(a[1])}
    ib = {_key(v): j for j, v in enumerate(b[1])}
    cells: list[list[list[float]]] = [[[] for _ in b[1]] for _ in a[1]]
    for row in rows:
        i, j = ia.get(_key(row.get(a[0]))), ib.get(_key(row.get(b[0])))
        if i is not None and j is not None:
            v = quantity(row, q)
            if math.isfinite(v):
                cells[i][j].append(v)
    return np.asarray([[how(c) if c else math.nan for c in line] for line in cells], dtype=float)


def plot_heatmap(
    rows: Sequence[Row], a: tuple[str, Sequence[Any]], b: tuple[str, Sequence[Any]], path: Path
) -> Path:
    """Barrier-safe rate and worst min clearance over a pair of axes (``a`` down, ``b``
    across)."""
    fig = Figure(figsize=(11.0, 4.8))
    panels = (
        ("success", "barrier-safe rate", np.mean, "RdYlGn", (0.0, 1.0)),
        ("min_clearance_m", "min clearance (m), worst run", np.min, "viridis", (None, None)),
    )
    for ax, (q, title, how, cmap, (lo, hi)) in zip(fig.subplots(1, 2), panels, strict=True):
        grid = _cells(rows, a, b, q, how)
        image = ax.imshow(
            np.ma.masked_invalid(grid), cmap=cmap, vmin=lo, vmax=hi, origin="lower", aspect="auto"
        )
        fig.colorbar(image, ax=ax)
        for (i, j), v in np.ndenumerate(grid):
            if math.isfinite(v):
                r, g, b_, _ = image.cmap(image.norm(v))
                dark = 0.299 * r + 0.587 * g + 0.114 * b_ < 0.5
                color = "white" if dark else "black"
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=8, color=color)
        ax.set_xticks(range(len(b[1])), [_text(v) for v in b[1]])
        ax.set_yticks(range(len(a[1])), [_text(v) for v in a[1]])
        ax.set_xlabel(b[0])
        ax.set_ylabel(a[0])
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_summary(rows: Sequence[Row], path: Path) -> Path:
    """Seeds only: the four quantities per seed, with their mean dashed."""
    fig = Figure(figsize=(12.0, 3.2))
    seeds = np.asarray([_number(r.get("seed")) for r in rows])
    for ax, (q, label, ref) in zip(fig.subplots(1, 4), QUANTITIES, strict=True):
        vals = np.asarray([quantity(r, q) for r in rows])
        ax.plot(seeds, vals, "o", color="C0")
        finite = vals[np.isfinite(vals)]
        if finite.size:
            ax.axhline(finite.mean(), color="C0", ls="--", lw=1)
        if ref is not None:
            ax.axhline(ref, color="k", ls=":", lw=1)
        if q == "success":
            ax.set_ylim(-0.05, 1.05)
            free = np.asarray([quantity(r, "collision_free") for r in rows])
            ax.plot(seeds, free, "s", mfc="none", color="C1", label="collision-free")
            ax.legend(loc="best", fontsize=7)
        ax.set_xlabel("seed")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def plot_sweep(rows: Sequence[Row], axes: Sequence[Any], out: Path) -> list[Path]:
    """Every plot of a sweep into ``out``; ``axes`` have ``key`` and ``values``."""
    if not rows:
        return []
    if not axes:
        return [plot_summary(rows, out / "summary.png")]
    paths = [plot_axis(rows, a.key, a.values, out / f"axis_{_file_part(a.key)}.png") for a in axes]
    for a, b in itertools.combinations(axes, 2):
        name = f"heatmap_{_file_part(a.key)}__{_file_part(b.key)}.png"
        paths.append(plot_heatmap(rows, (a.key, a.values), (b.key, b.values), out / name))
    return paths
