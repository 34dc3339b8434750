"""report.png in the spirit of the paper's Fig. 3.

(a) the load's path among the obstacles: static obstacles (black lines), moving obstacles at a
few snapshots (darker = later) with their origin's trace, the desired trajectory (green), laser
hits (red), the load outline at the same snapshots (blue) with the leader (triangle) and the
followers (circles) at their attachment midpoints. (b), (c) magnified views at the two closest
approaches, with each obstacle grown by the safety margin delta_p. (d)-(f) the barrier functions
h_d, h_v, h_omega per follower with their safety margin 0 (black dotted); gaps in (d) are steps
where the follower detected nothing. (g) every agent's input force |F|, peak marked. (h) each
follower's trust factor psi.

Only the object-oriented matplotlib API is used (``Figure`` + Agg canvas), so plotting never
touches pyplot's global state and works headless.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from cotransport_sim.obstacles import ObstacleField
from cotransport_sim.recording import RunRecord, compute_metrics
from cotransport_sim.safety import verdict

FIGSIZE = (13.0, 9.0)
DPI = 110
SNAPSHOTS = 6
"""Load / moving-obstacle snapshots drawn in (a)."""
HIT_POINTS_MAX = 20000
"""At most this many laser hits in (a) (every 10th step, or sparser)."""
LEADER_COLOR = "black"
FOLLOWER_COLORS = ("tab:orange", "tab:purple", "tab:cyan", "tab:brown", "tab:pink", "tab:olive")
LOAD_COLOR = "tab:blue"
PATH_COLOR = "#1f4e9c"
DESIRED_COLOR = "tab:green"
HIT_COLOR = "red"
MARGIN_COLOR = "#f2b8b8"
NOTE_COLOR = "#b03030"
BACKUP_COLOR = "#e08a2c"
"""Shading of the time-series panels where a follower was on the backup."""


LEGEND_AGENTS = 8
"""A team with more agents is listed in the report's legend as its leaders and one line for
the followers (their colours are in panels (g) and (h))."""


def plot_report(rec: RunRecord, path: Path, metrics: dict[str, Any] | None = None) -> None:
    """Draw the run summary figure of ``rec`` and save it as a PNG at ``path``; ``metrics``:
    ``compute_metrics(rec)`` when the caller has it already (else computed here)."""
    path = Path(path)
    report_figure(rec, metrics).savefig(path, dpi=DPI, format="png")


def report_figure(rec: RunRecord, metrics: dict[str, Any] | None = None) -> Figure:
    """The run summary figure of ``rec`` (what :func:`plot_report` saves)."""
    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    FigureCanvasAgg(fig)
    if not rec.t:
        _no_data(fig, rec)
    else:
        _Report(rec, fig, metrics).draw()
    return fig


def map_axes(ax: Axes, xlim: tuple[float, float], ylim: tuple[float, float]) -> None:
    """The map's frame: limits, equal scale, x/y labels in metres and a light grid."""
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.5)


def _no_data(fig: Figure, rec: RunRecord) -> None:
    reason = f" ({rec.status_reason})" if rec.status_reason else ""
    fig.text(
        0.5,
        0.55,
        "no data",
        ha="center",
        va="center",
        fontsize=40,
        color="0.4",
    )
    fig.text(
        0.5,
        0.42,
        f"scenario {rec.scenario.name}: the run recorded zero control steps\n"
        f"status: {rec.status}{reason}",
        ha="center",
        va="center",
        fontsize=14,
    )


# -- data helpers ----------------------------------------------------------------------------
def _series(values: Sequence[float], n: int) -> np.ndarray:
    """``values`` as floats, non-finite -> NaN (a gap), padded with NaN / cut to length ``n``.

    Per-agent diagnostics are appended only on steps where the controller reported them, so a
    list shorter than ``rec.t`` is taken to cover the first steps (the best we can do)."""
    a = np.asarray(values, dtype=float).reshape(-1)[:n]
    a = np.where(np.isfinite(a), a, np.nan)
    if a.size < n:
        a = np.concatenate([a, np.full(n - a.size, np.nan)])
    return a


def _rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _capsule(a: np.ndarray, b: np.ndarray, r: float, k: int = 10) -> np.ndarray:
    """Outline of the points within ``r`` of segment ``ab`` (for the delta_p margin)."""
    d = b - a
    base = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-12 else 0.0
    half1 = base + np.linspace(0.5 * np.pi, 1.5 * np.pi, k)
    half2 = base + np.linspace(-0.5 * np.pi, 0.5 * np.pi, k)
    p1 = a + r * np.stack([np.cos(half1), np.sin(half1)], axis=1)
    p2 = b + r * np.stack([np.cos(half2), np.sin(half2)], axis=1)
    return np.vstack([p1, p2])


def _merge_label(
    labels: list[tuple[np.ndarray, list[str]]], pos: np.ndarray, text: str, radius: float
) -> None:
    """Add ``text`` at ``pos``, or to an existing label within ``radius`` (coinciding
    snapshots, e.g. a back-and-forth obstacle or a load back at its start)."""
    for at, texts in labels:
        if np.hypot(*(at - pos)) < radius:
            texts.append(text)
            return
    labels.append((pos, [text]))


def _force(f: float) -> str:
    return f"{f:.1f} N" if abs(f) < 1e4 else f"{f:.3g} N"


def _fmt(v: Any, unit: str, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a" if v is None or math.isnan(v) else ("inf" if v > 0 else "-inf")
    return f"{v:{spec}} {unit}".strip()


def _note(ax: Axes, text: str, loc: str = "lower left") -> None:
    x, ha = (0.01, "left") if "left" in loc else (0.99, "right")
    y, va = (0.03, "bottom") if "lower" in loc else (0.96, "top")
    ax.text(
        x,
        y,
        text,
        transform=ax.transAxes,
        ha=ha,
        va=va,
        fontsize=7,
        color=NOTE_COLOR,
        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8},
        zorder=10,
    )


def _empty(ax: Axes, text: str) -> None:
    ax.text(
        0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9,
        color="0.4", bbox={"fc": "white", "ec": "none", "alpha": 0.9}, zorder=10,
    )  # fmt: skip


def _window(arrays: Sequence[np.ndarray], floor: float) -> tuple[tuple[float, float], str]:
    """A y-range around 0 for barrier values: the data, but no lower than ``floor`` (unless
    a good part of the data is lower); the note says what was cut."""
    v = np.concatenate([a[np.isfinite(a)] for a in arrays]) if arrays else np.zeros(0)
    if v.size == 0:
        return (-1.0, 1.0), ""
    lo_d, hi_d = float(v.min()), float(v.max())
    # a spike (e.g. the last steps of a diverging run) is cut at ``floor``; a violation that
    # lasts (a quarter of the run or more) is shown
    q1 = float(np.percentile(v, 25))
    lo = max(lo_d, min(floor, 1.5 * q1))
    lo, hi = min(lo, 0.0), max(hi_d, 0.0)
    pad = 0.06 * (hi - lo) if hi > lo else 0.5
    note = f"clipped for display (min {lo_d:.3g})" if lo_d < lo else ""
    return (lo - pad, hi + pad), note


# -- the figure --------------------------------------------------------------------------------
class _Report:
    def __init__(self, rec: RunRecord, fig: Figure, metrics: dict[str, Any] | None = None) -> None:
        self.rec = rec
        self.fig = fig
        sc = rec.scenario
        self.sc = sc
        self.metrics = compute_metrics(rec) if metrics is None else metrics
        self.t = np.asarray(rec.t, dtype=float)
        self.n = self.t.size
        st = np.full((self.n, 6), np.nan)
        raw = np.asarray(rec.states, dtype=float).reshape(-1, 6)[: self.n]
        st[: raw.shape[0]] = raw
        self.states = st
        self.pose_ok = np.all(np.isfinite(st[:, :3]), axis=1)
        # a short run would be invisible as lines alone
        self.dots: dict[str, Any] = {"marker": ".", "ms": 4} if self.n < 60 else {}
        self.names = sc.agent_names()
        self.roles = {
            name: (rec.agents[name].role if name in rec.agents else spec.role)
            for name, spec in zip(self.names, sc.agents, strict=True)
        }
        self.followers = [n for n in self.names if self.roles[n] == "follower"]
        self.colors = {}
        k = 0
        for name in self.names:
            if self.roles[name] == "leader":
                self.colors[name] = LEADER_COLOR
            else:
                self.colors[name] = FOLLOWER_COLORS[k % len(FOLLOWER_COLORS)]
                k += 1
        self.mid = {name: spec.midpoint for name, spec in zip(self.names, sc.agents, strict=True)}
        self.outline = np.asarray(sc.load.vertices(), dtype=float)
        self.field = ObstacleField(sc.world)
        self.static = self.field.static_segments
        self.moving_local = self.field.moving_local
        self.desired = np.asarray(rec.desired, dtype=float).reshape(-1, 2)[: self.n]
        self.clearance = _series(rec.clearance, self.n)
        self.delta_p = sc.controller.follower.delta_p
        self.zoom_clearance = max(1.0, 3.0 * self.delta_p)
        self.zooms = self._zoom_steps()

    # -- layout ----------------------------------------------------------------------------
    def draw(self) -> None:
        fig = self.fig
        outer = fig.add_gridspec(
            1, 2, width_ratios=[1.08, 1.0], left=0.05, right=0.985, top=0.875, bottom=0.06,
            wspace=0.16,
        )  # fmt: skip
        left = outer[0].subgridspec(
            2, 3, height_ratios=[2.55, 1.0], width_ratios=[1, 1, 0.95], hspace=0.25, wspace=0.3
        )
        right = outer[1].subgridspec(5, 1, height_ratios=[1.25, 1, 1, 1.1, 0.8], hspace=0.42)
        ax_map = fig.add_subplot(left[0, :])
        ax_zoom = [fig.add_subplot(left[1, 0]), fig.add_subplot(left[1, 1])]
        ax_legend = fig.add_subplot(left[1, 2])
        ax_ts = [fig.add_subplot(right[0])]
        for k in range(1, 5):
            ax_ts.append(fig.add_subplot(right[k], sharex=ax_ts[0]))
        self._title()
        self._map(ax_map)
        for ax, label, k in zip(ax_zoom, "bc", self.zooms + [None] * 2, strict=False):
            self._zoom(ax, label, k)
        self._h_d(ax_ts[0])
        self._h_v(ax_ts[1])
        self._h_omega(ax_ts[2])
        self._forces(ax_ts[3])
        self._trust(ax_ts[4])
        for ax in ax_ts[:-1]:
            ax.tick_params(labelbottom=False)
        ax_ts[-1].set_xlabel("t [s]")
        t_end = self.t[-1] if self.n else 1.0
        ax_ts[0].set_xlim(0.0, max(t_end, 1e-3))
        self._legend(ax_legend, ax_ts, [ax_map])
        if self.rec.status in ("diverged", "aborted") and self.rec.status_time_s is not None:
            for ax in ax_ts:
                ax.axvline(self.rec.status_time_s, color=NOTE_COLOR, lw=0.8, ls="--", alpha=0.7)
        for start, end in self._backup_spans():
            for ax in ax_ts:
                ax.axvspan(start, end, color=BACKUP_COLOR, alpha=0.18, lw=0, zorder=0)

    def _backup_spans(self) -> list[tuple[float, float]]:
        """The stretches of time in which some follower was on the backup (braking because
        its QP could not keep h_d), as (start, end) in seconds."""
        on = np.zeros(self.n, dtype=bool)
        for tr in self.rec.agents.values():
            flags = np.asarray(tr.backup[: self.n], dtype=bool)
            on[: flags.size] |= flags
        if not on.any():
            return []
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
        dt = 1.0 / self.rec.scenario.timing.control_hz
        t = np.asarray(self.t, dtype=float)
        pairs = zip(edges[::2], edges[1::2], strict=True)
        return [(float(t[a] - dt), float(t[b - 1])) for a, b in pairs]

    def _title(self) -> None:
        m, rec = self.metrics, self.rec
        status = rec.status
        if rec.status_time_s is not None and status != "completed":
            status += f" at t = {rec.status_time_s:.2f} s"
        color = "darkgreen" if rec.status == "completed" else NOTE_COLOR
        head = self.fig.text(
            0.05, 0.965, f"{m['scenario']}  —  {status}", fontsize=14, weight="bold",
            color=color, ha="left", va="center",
        )  # fmt: skip
        if rec.status_reason:
            box = head.get_window_extent(self.fig.canvas.get_renderer())
            x = self.fig.transFigure.inverted().transform((box.x1, box.y0))[0]
            self.fig.text(x + 0.01, 0.965, f"({rec.status_reason})", fontsize=10.5,
                          color=color, ha="left", va="center")  # fmt: skip
        safety = [
            verdict(m),
            f"collisions {m['collisions']}",
            f"min clearance {_fmt(m['min_clearance_m'], 'm')}",
            f"min h_d {_fmt(m['min_h_d'], 'm²')}",
            f"peak force {_force(m['peak_force_n'])}",
            f"QP failures {m['qp_failures']}",
            f"h_d < 0 for {m['h_d_violation_s']:.2f} s",
            f"|v| > δv for {m['speed_violation_s']:.2f} s",
            f"|ω| > δω for {m['omega_violation_s']:.2f} s",
            f"backup {m.get('backup_steps', 0)} steps",
        ]
        run = [
            f"tracking RMSE {_fmt(m['tracking_rmse_m'], 'm')}",
            f"first QP intervention {_fmt(m.get('first_intervention_s'), 's')}",
            f"max |v| {_fmt(m['max_speed_mps'], 'm/s')}",
            f"max |ω| {_fmt(m['max_omega_radps'], 'rad/s')}",
            f"{m['sim_time_s']:.2f} s simulated in {m['wall_time_s']:.1f} s",
            f"{m['steps']} steps at {m['control_hz']:g} Hz",
            f"seed {m['seed']}",
        ]
        sep = "   ·   "
        self.fig.text(0.05, 0.934, sep.join(safety), fontsize=9.5, ha="left", va="center")
        self.fig.text(0.05, 0.912, sep.join(run), fontsize=8.5, ha="left", va="center",
                      color="0.3")  # fmt: skip

    # -- (a) map -------------------------------------------------------------------------------
    def _snapshot_steps(self) -> list[int]:
        ok = np.flatnonzero(self.pose_ok)
        if ok.size == 0:
            return []
        picks = np.linspace(0, ok.size - 1, min(SNAPSHOTS, ok.size)).round().astype(int)
        return sorted({int(ok[p]) for p in picks})

    def _moving_at(self, k: int) -> list[np.ndarray]:
        """World-frame segments of each moving obstacle at step ``k`` (if recorded)."""
        if k >= len(self.rec.obstacles):
            return []
        origins = np.asarray(self.rec.obstacles[k], dtype=float).reshape(-1, 2)
        return [
            local + origins[j]
            for j, local in enumerate(self.moving_local)
            if j < origins.shape[0] and np.all(np.isfinite(origins[j]))
        ]

    def _time_label(self, k: int) -> str:
        return f"{self.t[k]:.0f}" if self.t[-1] >= 5 else f"{self.t[k]:.2f}"

    def _load_world(self, k: int) -> np.ndarray:
        x, y, th = self.states[k, :3]
        return self.outline @ _rotation(th).T + np.array([x, y])

    def _agent_world(self, k: int, name: str) -> np.ndarray:
        x, y, th = self.states[k, :3]
        return _rotation(th) @ self.mid[name] + np.array([x, y])

    def _map_limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        pts = [self.states[self.pose_ok, :2]]
        if self.desired.size:
            pts.append(self.desired[np.all(np.isfinite(self.desired), axis=1)])
        for k in self._snapshot_steps():
            pts += self._moving_at(k)
        pts += [np.asarray(o, dtype=float).reshape(-1, 2) for o in self.rec.obstacles]
        p = np.concatenate([np.asarray(a, dtype=float).reshape(-1, 2) for a in pts])
        p = p[np.all(np.isfinite(p), axis=1)]
        b = self.sc.world.bounds
        if p.size == 0:
            return (b.x_min, b.x_max), (b.y_min, b.y_max)
        r = float(np.max(np.hypot(*self.outline.T)))
        lo = p.min(axis=0) - r - 0.6
        hi = p.max(axis=0) + r + 0.6
        # static obstacles near the path are part of the story
        if self.static.size:
            segs = self.static.reshape(-1, 2)
            near = np.all((segs > lo - 1.0) & (segs < hi + 1.0), axis=1)
            if np.any(near):
                lo = np.minimum(lo, segs[near].min(axis=0) - 0.3)
                hi = np.maximum(hi, segs[near].max(axis=0) + 0.3)
        pad = 0.05 * float(np.max(hi - lo))
        lo, hi = lo - pad, hi + pad
        # a diverging load may fly far away: never show more than the world (plus a border)
        bx, by = 0.05 * (b.x_max - b.x_min), 0.05 * (b.y_max - b.y_min)
        lo = np.maximum(lo, [b.x_min - bx, b.y_min - by])
        hi = np.minimum(hi, [b.x_max + bx, b.y_max + by])
        if np.any(hi <= lo):
            return (b.x_min, b.x_max), (b.y_min, b.y_max)
        return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))

    def _draw_static(self, ax: Axes, margin: bool = False) -> None:
        if not self.static.size:
            return
        if margin and self.delta_p > 0:
            caps = [_capsule(a, b, self.delta_p) for a, b in self.static]
            ax.add_collection(
                PolyCollection(caps, facecolors=MARGIN_COLOR, edgecolors="none", alpha=0.5,
                               zorder=1)
            )  # fmt: skip
        ax.add_collection(LineCollection(self.static, colors="black", linewidths=2.2, zorder=3))

    def _draw_load(self, ax: Axes, k: int, alpha: float, lw: float = 1.4) -> None:
        poly = self._load_world(k)
        ax.fill(*poly.T, facecolor=LOAD_COLOR, alpha=0.12 * alpha + 0.04, zorder=4)
        ax.plot(*np.vstack([poly, poly[:1]]).T, color=LOAD_COLOR, lw=lw, alpha=alpha, zorder=5)
        for name in self.names:
            p = self._agent_world(k, name)
            leader = self.roles[name] == "leader"
            ax.plot(
                p[0], p[1], marker="^" if leader else "o", ms=7 if leader else 5.5,
                color=self.colors[name], mec="white", mew=0.6, alpha=max(alpha, 0.5),
                ls="none", zorder=7,
            )  # fmt: skip

    def _map(self, ax: Axes) -> None:
        rec = self.rec
        ax.set_title("(a) load path", fontsize=10, loc="left")
        self._draw_static(ax)
        snaps = self._snapshot_steps()
        alphas = np.linspace(0.3, 1.0, len(snaps)) if len(snaps) > 1 else [1.0] * len(snaps)
        # moving obstacles: the origin's trace and the shape at the snapshots
        if self.moving_local and rec.obstacles:
            for j in range(len(self.moving_local)):
                tr = np.array(
                    [o[j] if np.shape(o)[0] > j else (np.nan, np.nan) for o in rec.obstacles],
                    dtype=float,
                )
                ax.plot(*tr.T, color="0.45", lw=0.9, ls=(0, (4, 3)), zorder=2)
            tags: list[tuple[np.ndarray, list[str]]] = []
            for k, a in zip(snaps, alphas, strict=True):
                for segs in self._moving_at(k):
                    ax.add_collection(
                        LineCollection(segs, colors="black", linewidths=2.0, alpha=a, zorder=3)
                    )
                    pts = segs.reshape(-1, 2)
                    size = float(np.max(np.ptp(pts, axis=0)))
                    _merge_label(tags, np.array([pts[:, 0].mean(), pts[:, 1].max()]),
                                 self._time_label(k), max(0.5, size))  # fmt: skip
            for pos, texts in tags:
                ax.annotate(
                    "/".join(texts), pos, xytext=(0, 2), textcoords="offset points",
                    ha="center", va="bottom", fontsize=6, color="0.3", zorder=8,
                )  # fmt: skip
        # laser hits, every 10th step (sparser for long runs)
        hits = [np.asarray(h, dtype=float).reshape(-1, 2) for h in rec.hits]
        total = sum(h.shape[0] for h in hits)
        stride = max(10, math.ceil(total / HIT_POINTS_MAX))
        sel = [h for h in hits[::stride] if h.size]
        if sel:
            p = np.concatenate(sel)
            ax.scatter(*p.T, s=1.2, color=HIT_COLOR, alpha=0.5, lw=0, zorder=2, rasterized=True)
        if self.desired.size:
            ax.plot(*self.desired.T, color=DESIRED_COLOR, lw=1.3, zorder=4)
        path = np.where(self.pose_ok[:, None], self.states[:, :2], np.nan)
        ax.plot(*path.T, color=PATH_COLOR, lw=1.6, zorder=6)
        labels: list[tuple[np.ndarray, list[str]]] = []
        for k, a in zip(snaps, alphas, strict=True):
            self._draw_load(ax, k, float(a))
            poly = self._load_world(k)
            top = np.array([poly[:, 0].mean(), poly[:, 1].max()])
            _merge_label(labels, top, self._time_label(k), 0.6)
        for pos, texts in labels:
            ax.annotate(
                " / ".join(texts) + " s", pos, xytext=(0, 3), textcoords="offset points",
                ha="center", va="bottom", fontsize=7, color=PATH_COLOR, zorder=8,
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7},
            )  # fmt: skip
        if snaps:
            c = self.states[snaps[0], :2]
            ax.plot(*c, marker="s", ms=4, color=PATH_COLOR, zorder=8)
        if rec.status == "diverged" and np.any(self.pose_ok):
            last = self.states[np.flatnonzero(self.pose_ok)[-1], :2]
            ax.plot(*last, marker="X", ms=11, color=NOTE_COLOR, mec="white", zorder=9)
        for label, k in zip("bc", self.zooms, strict=False):
            (x0, x1), (y0, y1) = self._zoom_window(k)
            ax.add_patch(
                Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="0.3", lw=0.8, ls="--",
                          zorder=9)
            )  # fmt: skip
            ax.text(x0, y1, f" ({label})", fontsize=8, ha="left", va="bottom", color="0.3")
        map_axes(ax, *self._map_limits())
        if not np.all(self.pose_ok):
            bad = int(np.count_nonzero(~self.pose_ok))
            _note(ax, f"{bad} step(s) with a non-finite load pose not drawn", "lower right")

    def _legend(self, ax: Axes, beside: list[Axes], above: list[Axes]) -> None:
        """One legend for every panel (agent colours are the same everywhere), in the room
        left of the time series (``beside``, their tick labels included) and below the map
        (``above``): a team of more than :data:`LEGEND_AGENTS` agents is listed as its leaders
        and one line for the followers, and the font shrinks until the legend fits, so that
        it never covers data at any team size."""
        ax.axis("off")
        snaps = bool(self._snapshot_steps())
        h: list[Any] = [Line2D([], [], color="black", lw=2.2, label="static obstacle")]
        if self.moving_local:
            h.append(Line2D([], [], color="black", lw=2.0, alpha=0.45,
                            label="moving obstacle at t [s]"))  # fmt: skip
            h.append(
                Line2D([], [], color="0.45", lw=0.9, ls=(0, (4, 3)), label="moving obstacle path")
            )
        if self.desired.size:
            h.append(Line2D([], [], color=DESIRED_COLOR, lw=1.3, label="desired trajectory"))
        h.append(Line2D([], [], color=PATH_COLOR, lw=1.6, label="load path (COM)"))
        if snaps:
            h.append(Patch(fc=(0.12, 0.47, 0.71, 0.2), ec=LOAD_COLOR, label="load (snapshots)"))
        h.append(Line2D([], [], color=HIT_COLOR, marker=".", ls="none", ms=4, label="laser hits"))
        if self.delta_p > 0 and self.zooms:
            h.append(Patch(fc=MARGIN_COLOR, ec="none", alpha=0.7, label="obstacle + δp (b, c)"))
        followers = [n for n in self.names if self.roles[n] != "leader"]
        compact = len(self.names) > LEGEND_AGENTS and len(followers) > 1
        for name in self.names:
            leader = self.roles[name] == "leader"
            if compact and not leader:
                continue
            h.append(Line2D([], [], color=self.colors[name], marker="^" if leader else "o",
                            lw=1.2, ms=6, mec="white", label=name))  # fmt: skip
        if compact:
            h.append(Line2D([], [], color=self.colors[followers[0]], marker="o", lw=1.2, ms=6,
                            mec="white", label=f"{len(followers)} followers"))  # fmt: skip
        h.append(Line2D([], [], color="black", ls=":", lw=1.2, label="safety margin (0)"))
        if self._backup_spans():
            h.append(Patch(fc=BACKUP_COLOR, ec="none", alpha=0.35, label="backup (braking)"))
        fig = ax.figure
        renderer = fig.canvas.get_renderer()
        right = min(a.get_tightbbox(renderer).x0 for a in beside) - 4.0
        top = min(a.get_tightbbox(renderer).y0 for a in above) - 4.0
        size = 7.5
        while True:
            legend = ax.legend(handles=h, fontsize=size, loc="center left", frameon=False,
                               borderaxespad=0.0, handlelength=2.0,
                               bbox_to_anchor=(0.0, 0.5))  # fmt: skip
            box = legend.get_window_extent(renderer)
            if (box.x1 <= right and box.y1 <= top and box.y0 >= 0.0) or size <= 4.0:
                break
            size -= 0.5

    # -- (b), (c) zooms --------------------------------------------------------------------------
    def _zoom_steps(self) -> list[int]:
        """The closest approach, then the closest one at least 2 m (of load travel) away."""
        c = np.where(self.pose_ok, self.clearance, np.nan)
        c = np.where(c <= self.zoom_clearance, c, np.nan)
        if not np.any(np.isfinite(c)):
            return []
        k1 = int(np.nanargmin(c))
        p = self.states[:, :2]
        far = np.hypot(*(p - p[k1]).T) > 2.0
        c2 = np.where(far, c, np.nan)
        if not np.any(np.isfinite(c2)):
            return [k1]
        return sorted([k1, int(np.nanargmin(c2))])

    def _zoom_window(self, k: int) -> tuple[tuple[float, float], tuple[float, float]]:
        r = float(np.max(np.hypot(*self.outline.T)))
        clear = self.clearance[k] if np.isfinite(self.clearance[k]) else 0.0
        half = r + min(max(clear, 0.0), 1.5) + max(self.delta_p, 0.2) + 0.25
        x, y = self.states[k, :2]
        return (x - half, x + half), (y - half, y + half)

    def _zoom(self, ax: Axes, label: str, k: int | None) -> None:
        if k is None:
            ax.set_title(f"({label}) close approach", fontsize=10, loc="left")
            near = f"within {self.zoom_clearance:g} m"
            _empty(ax, f"no other approach {near}" if self.zooms else f"no obstacle {near}")
            ax.set_xticks([])
            ax.set_yticks([])
            return
        ax.set_title(
            f"({label}) t = {self.t[k]:.2f} s\nclearance {self.clearance[k]:.3f} m",
            fontsize=9.5, loc="left",
        )  # fmt: skip
        self._draw_static(ax, margin=True)
        for segs in self._moving_at(k):
            if self.delta_p > 0:
                ax.add_collection(
                    PolyCollection([_capsule(a, b, self.delta_p) for a, b in segs],
                                   facecolors=MARGIN_COLOR, edgecolors="none", alpha=0.5,
                                   zorder=1)
                )  # fmt: skip
            ax.add_collection(LineCollection(segs, colors="black", linewidths=2.0, zorder=3))
        if self.desired.size:
            ax.plot(*self.desired.T, color=DESIRED_COLOR, lw=1.0, zorder=2)
        path = np.where(self.pose_ok[:, None], self.states[:, :2], np.nan)
        ax.plot(*path.T, color=PATH_COLOR, lw=1.0, zorder=2)
        # where the load was 1 s before and after (faint), and at the instant
        hz = self.sc.timing.control_hz
        for dk in (-round(hz), round(hz)):
            j = k + dk
            if 0 <= j < self.n and self.pose_ok[j]:
                poly = self._load_world(j)
                ax.plot(*np.vstack([poly, poly[:1]]).T, color=LOAD_COLOR, lw=0.8, alpha=0.35,
                        ls="--", zorder=4)  # fmt: skip
        self._draw_load(ax, k, 1.0, lw=1.6)
        if k < len(self.rec.hits):
            h = np.asarray(self.rec.hits[k], dtype=float).reshape(-1, 2)
            if h.size:
                ax.scatter(*h.T, s=5, color=HIT_COLOR, lw=0, zorder=6)
        (x0, x1), (y0, y1) = self._zoom_window(k)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)

    # -- (d)-(h) time series ---------------------------------------------------------------------
    def _follower_series(self, attr: str) -> dict[str, np.ndarray]:
        out = {}
        for name in self.followers:
            tr = self.rec.agents.get(name)
            values = getattr(tr, attr) if tr is not None else []
            out[name] = _series(values, self.n)
        return out

    def _barrier_panel(
        self,
        ax: Axes,
        title: str,
        ylabel: str,
        series: dict[str, np.ndarray],
        floor: float,
        lw: float = 0.9,
    ) -> tuple[float, float] | None:
        """Draw ``series`` clipped to a window around 0; returns the y-range (None if empty)."""
        ax.set_title(title, fontsize=9.5, loc="left")
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=7.5)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.axhline(0.0, color="black", ls=":", lw=1.2, zorder=5)
        if not self.followers:
            _empty(ax, "no followers: no barrier data")
            ax.set_ylim(-1, 1)
            return None
        if not any(np.any(np.isfinite(v)) for v in series.values()):
            _empty(ax, "no values recorded")
            ax.set_ylim(-1, 1)
            return None
        (lo, hi), note = _window(list(series.values()), floor)
        for name, v in series.items():
            ax.plot(self.t, np.clip(v, lo, hi), color=self.colors[name], lw=lw, label=name,
                    alpha=0.9, **self.dots)  # fmt: skip
        ax.set_ylim(lo, hi)
        if note:
            _note(ax, note, "lower right")
        return lo, hi

    def _h_d(self, ax: Axes) -> None:
        series = self._follower_series("h_d_min")
        # h_d >= -δp² (a protected point touching the obstacle)
        floor = -(self.delta_p**2)
        lt = 10.0 ** round(math.log10(max(self.delta_p**2, 1e-3)))
        window = self._barrier_panel(
            ax,
            "(d) h_d = |d|² − δp²  (closest detected point; gaps: nothing detected)",
            "h_d [m²]",
            series,
            floor=1.15 * floor if floor < 0 else -lt,
        )
        if window is not None:
            lo, hi = window
            bottom = 1.15 * floor if floor < 0 else -lt
            finite = np.concatenate([v[np.isfinite(v)] for v in series.values()])
            if finite.min() >= bottom:  # the usual case: the bottom edge is just below contact
                lo = bottom
            # a symlog axis keeps the margin region readable next to far detections (h_d up
            # to range_max²)
            if hi > 10.0 * lt:
                ax.set_yscale("symlog", linthresh=lt, linscale=1.0)
                ax.set_ylim(lo, hi * 1.5)
            else:
                ax.set_ylim(lo, hi)
            if floor < 0:
                ax.axhline(floor, color="0.5", ls="--", lw=0.7)
                ax.text(
                    1.0, floor, "contact ", transform=ax.get_yaxis_transform(), fontsize=6.5,
                    ha="right", va="bottom", color="0.4",
                )  # fmt: skip
            self._mark_negative(ax, series)

    def _mark_negative(self, ax: Axes, series: dict[str, np.ndarray]) -> None:
        """Shade the steps where any follower's h_d is below its margin."""
        neg = np.zeros(self.n, dtype=bool)
        for v in series.values():
            neg |= np.nan_to_num(v, nan=1.0) < 0.0
        if np.any(neg):
            ax.fill_between(self.t, 0, 1, where=neg, transform=ax.get_xaxis_transform(),
                            color=NOTE_COLOR, alpha=0.12, lw=0, step="mid")  # fmt: skip

    def _h_v(self, ax: Axes) -> None:
        dv2 = self.sc.controller.follower.delta_v**2
        self._barrier_panel(
            ax, f"(e) h_v = δv² − |v|²  (δv = {self.sc.controller.follower.delta_v:g} m/s)",
            "h_v [m²/s²]", self._follower_series("h_v"), floor=-max(1.0, 3.0 * dv2), lw=0.7,
        )  # fmt: skip

    def _h_omega(self, ax: Axes) -> None:
        dw = self.sc.controller.follower.delta_omega
        self._barrier_panel(
            ax, f"(f) h_ω = δω² − ω²  (δω = {dw:g} rad/s)", "h_ω [rad²/s²]",
            self._follower_series("h_omega"), floor=-max(1.0, 3.0 * dw**2), lw=0.7,
        )  # fmt: skip

    def _forces(self, ax: Axes) -> None:
        ax.set_title("(g) input force |F| per agent", fontsize=9.5, loc="left")
        ax.set_ylabel("|F| [N]", fontsize=8)
        ax.tick_params(labelsize=7.5)
        ax.grid(True, lw=0.3, alpha=0.5)
        mags = {}
        for name in self.names:
            tr = self.rec.agents.get(name)
            f = np.asarray(tr.forces if tr else [], dtype=float).reshape(-1, 3)
            mags[name] = _series(np.hypot(f[:, 0], f[:, 1]), self.n)
        every = np.concatenate(list(mags.values())) if mags else np.zeros(0)
        finite = every[np.isfinite(every)]
        if finite.size == 0:
            _empty(ax, "no forces recorded")
            return
        for name, v in mags.items():
            ax.plot(self.t, v, color=self.colors[name], lw=0.9, label=name, alpha=0.9,
                    **self.dots)  # fmt: skip
        peak = float(finite.max())
        who = max(mags, key=lambda n: np.nanmax(mags[n]) if np.any(np.isfinite(mags[n])) else -1)
        kp = int(np.nanargmax(mags[who]))
        ax.plot(self.t[kp], peak, marker="v", color=NOTE_COLOR, ms=7, zorder=6, ls="none")
        p95 = float(np.percentile(finite, 95))
        if peak > 20.0 * max(p95, 1e-9) and peak > 10.0:
            ax.set_yscale("symlog", linthresh=max(1.0, p95), linscale=1.0)
            ax.set_ylim(0.0, peak * 2.0)
            ax.set_ylabel("|F| [N] (symlog)", fontsize=8)
        else:
            ax.set_ylim(0.0, peak * 1.22 if peak > 0 else 1.0)
        x_frac = self.t[kp] / max(self.t[-1], 1e-9)
        ax.annotate(
            f"peak {_force(peak)} ({who}, t = {self.t[kp]:.2f} s)", (self.t[kp], peak),
            xytext=(6 if x_frac < 0.6 else -6, 0), textcoords="offset points",
            ha="left" if x_frac < 0.6 else "right", va="center", fontsize=7.5,
            color=NOTE_COLOR, zorder=7,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75},
        )  # fmt: skip
        if np.count_nonzero(~np.isfinite(every)) and np.any(np.isfinite(every)):
            gaps = int(np.count_nonzero(~np.isfinite(every)))
            if gaps:
                _note(ax, f"{gaps} non-finite value(s) not drawn", "lower right")

    def _trust(self, ax: Axes) -> None:
        ax.set_title(
            "(h) trust factor ψ per follower (applied input u = ū / ψ)", fontsize=9.5, loc="left"
        )
        ax.set_ylabel("ψ", fontsize=8)
        ax.tick_params(labelsize=7.5)
        ax.grid(True, lw=0.3, alpha=0.5)
        if not self.followers:
            _empty(ax, "no followers")
            return
        if not self.sc.controller.follower.trust.enabled:
            _note(ax, "trust disabled in the scenario (ψ ≡ 1)", "lower right")
        series = self._follower_series("trust")
        finite = np.concatenate([v[np.isfinite(v)] for v in series.values()])
        if finite.size == 0:
            _empty(ax, "no values recorded")
            return
        for name, v in series.items():
            ax.plot(self.t, v, color=self.colors[name], lw=0.8, alpha=0.9, label=name,
                    **self.dots)  # fmt: skip
        lo, hi = float(finite.min()), float(finite.max())
        if hi - lo < 1e-9:
            ax.set_ylim(lo - 0.5, hi + 0.5)
        else:
            ax.set_ylim(lo - 0.06 * (hi - lo), hi + 0.06 * (hi - lo))
