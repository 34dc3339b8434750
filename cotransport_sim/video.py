"""A video of a run, rendered headless after it ends, in the style of report.png's map (a).

Each frame shows the static obstacles, the moving obstacles where they were at that time, the
desired trajectory, the load's path so far, the load outline with the leader (triangle) and the
followers (circles), that step's laser hits and a time stamp. Frames are taken every
``1 / fps`` s of simulated time (the first recorded step with ``t`` at or after the frame time).

``.gif`` is written with Pillow; ``.mp4`` needs ``ffmpeg`` on the PATH (checked before a run
starts, see :func:`check_video_path`: without it the request is refused, no silent change of
format). One matplotlib figure is drawn once and its artists are updated frame by frame.
"""

from __future__ import annotations

import math
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Polygon
from PIL import Image

from cotransport_sim.recording import RunRecord
from cotransport_sim.report import (
    DESIRED_COLOR,
    HIT_COLOR,
    LOAD_COLOR,
    PATH_COLOR,
    _Report,
    map_axes,
)
from cotransport_sim.scenario import ConfigError

FORMATS = (".gif", ".mp4")
DEFAULT_FPS = 20.0


@dataclass(frozen=True)
class VideoStyle:
    """Size and the load's look (a test gives the load an unmistakable colour)."""

    size_in: tuple[float, float] = (7.2, 9.0)
    """Width and the largest height (the height follows the map's aspect) [in]."""
    dpi: int = 100
    load_face: str | tuple[float, ...] = (0.12, 0.47, 0.71, 0.2)
    load_edge: str = LOAD_COLOR


def check_video_path(path: str | Path, option: str = "--video") -> Path:
    """``path`` if it can be written: a ``.gif``, or an ``.mp4`` with ffmpeg on the PATH;
    raises :class:`ConfigError` naming ``option``."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(option, f"must end in .gif or .mp4, not {p.name!r}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ConfigError(option, "an .mp4 needs ffmpeg on the PATH (not found); use a .gif")
    if not p.parent.is_dir() and p.parent != Path():
        raise ConfigError(option, f"no folder {str(p.parent)!r}")
    return p


def check_fps(fps: float, option: str = "--video-fps") -> float:
    if not (math.isfinite(fps) and 0.0 < fps <= 200.0):
        raise ConfigError(option, "must be a frame rate in (0, 200] per second")
    return fps


def frame_steps(t: list[float] | np.ndarray, fps: float) -> np.ndarray:
    """Indices into ``t`` of the frames: one every ``1 / fps`` s from the first step on."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=int)
    count = math.floor((t[-1] - t[0]) * fps + 1e-6) + 1
    times = t[0] + np.arange(count) / fps
    return np.minimum(np.searchsorted(t, times - 1e-9), t.size - 1)


class SceneRenderer:
    """The scene of ``rec`` in one figure; :meth:`draw` moves its artists to step ``k``."""

    def __init__(self, rec: RunRecord, style: VideoStyle = VideoStyle()) -> None:
        if not rec.t:
            raise ValueError("the run recorded no step: nothing to render")
        self.scene = sc = _Report(rec, Figure())
        (x0, x1), (y0, y1) = sc._map_limits()
        width = style.size_in[0]
        height = min(max(width * 0.87 / 0.84 * (y1 - y0) / (x1 - x0), 3.0), style.size_in[1])
        even = 2.0 / style.dpi
        self.fig = Figure(figsize=(width, round(height / even) * even), dpi=style.dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = ax = self.fig.add_axes((0.1, 0.08, 0.87, 0.84))
        sc._draw_static(ax)
        for j in range(len(sc.moving_local)):
            trace = np.array(
                [o[j] if np.shape(o)[0] > j else (np.nan, np.nan) for o in rec.obstacles],
                dtype=float,
            ).reshape(-1, 2)
            ax.plot(*trace.T, color="0.45", lw=0.9, ls=(0, (4, 3)), zorder=2)
        if sc.desired.size:
            ax.plot(*sc.desired.T, color=DESIRED_COLOR, lw=1.3, zorder=4)
        self.moving = LineCollection([], colors="black", linewidths=2.0, zorder=3)
        ax.add_collection(self.moving)
        self.hits = ax.scatter([], [], s=4, color=HIT_COLOR, lw=0, zorder=6)
        (self.path,) = ax.plot([], [], color=PATH_COLOR, lw=1.6, zorder=6)
        (self.target,) = ax.plot([], [], "o", color=DESIRED_COLOR, ms=4, zorder=6)
        self.load = Polygon(
            sc.outline, closed=True, fc=style.load_face, ec=style.load_edge, lw=1.4, zorder=5
        )
        ax.add_patch(self.load)
        self.agents = {}
        for name in sc.names:
            leader = sc.roles[name] == "leader"
            (self.agents[name],) = ax.plot(
                [], [], marker="^" if leader else "o", ms=7 if leader else 5.5, ls="none",
                color=sc.colors[name], mec="white", mew=0.6, zorder=7,
            )  # fmt: skip
        map_axes(ax, (x0, x1), (y0, y1))
        ax.set_title(rec.scenario.name, fontsize=11, loc="left")
        self.stamp = ax.text(
            0.99, 0.98, "", transform=ax.transAxes, ha="right", va="top", fontsize=10,
            family="monospace", bbox={"fc": "white", "ec": "0.7", "alpha": 0.85}, zorder=10,
        )  # fmt: skip
        self.canvas.draw()
        self.width, self.height = (int(v) for v in self.canvas.get_width_height())

    def draw(self, k: int) -> np.ndarray:
        """The frame of step ``k`` as an (H, W, 3) uint8 RGB array."""
        sc = self.scene
        ok = sc.pose_ok[: k + 1]
        path = np.where(ok[:, None], sc.states[: k + 1, :2], np.nan)
        self.path.set_data(path[:, 0], path[:, 1])
        if sc.pose_ok[k]:
            self.load.set_xy(sc._load_world(k))
            for name, marker in self.agents.items():
                p = sc._agent_world(k, name)
                marker.set_data([p[0]], [p[1]])
        self.load.set_visible(bool(sc.pose_ok[k]))
        self.moving.set_segments([s for segs in sc._moving_at(k) for s in segs])
        hits = sc.rec.hits[k] if k < len(sc.rec.hits) else np.zeros((0, 2))
        self.hits.set_offsets(np.asarray(hits, dtype=float).reshape(-1, 2))
        if k < sc.desired.shape[0] and np.all(np.isfinite(sc.desired[k])):
            self.target.set_data([sc.desired[k, 0]], [sc.desired[k, 1]])
        self.stamp.set_text(f"t = {sc.t[k]:6.2f} s")
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def to_pixel(self, x: float, y: float) -> tuple[float, float]:
        """Image column and row (from the top) of the world point (x, y) in a frame."""
        px, py = self.ax.transData.transform((x, y))
        return float(px), float(self.height - py)


def render_video(
    rec: RunRecord,
    path: str | Path,
    fps: float = DEFAULT_FPS,
    style: VideoStyle = VideoStyle(),
) -> int:
    """Write the video of ``rec`` to ``path`` (.gif or .mp4); returns the number of frames."""
    path = Path(path)
    renderer = SceneRenderer(rec, style)
    steps = frame_steps(rec.t, fps)
    if path.suffix.lower() == ".mp4":
        _write_mp4(renderer, steps, path, fps)
    else:
        _write_gif(renderer, steps, path, fps)
    return len(steps)


def _write_gif(renderer: SceneRenderer, steps: np.ndarray, path: Path, fps: float) -> None:
    frames = [
        Image.fromarray(renderer.draw(int(k))).quantize(colors=256, method=Image.Quantize.MEDIANCUT)
        for k in steps
    ]
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        frames[0].save(
            tmp, format="GIF", save_all=True, append_images=frames[1:],
            duration=round(1000.0 / fps), loop=0, disposal=1,
        )  # fmt: skip
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def ffmpeg_command(width: int, height: int, fps: float, path: Path) -> list[str]:
    """ffmpeg reading raw RGB frames on stdin, writing H.264 (yuv420p: even sizes, padded)."""
    return [
        shutil.which("ffmpeg") or "ffmpeg", "-y", "-loglevel", "error",
        "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-r", f"{fps:g}",
        "-i", "-", "-an", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
        "-c:v", "libx264", "-pix_fmt", "yuv420p", "-f", "mp4", str(path),
    ]  # fmt: skip


def _write_mp4(renderer: SceneRenderer, steps: np.ndarray, path: Path, fps: float) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    cmd = ffmpeg_command(renderer.width, renderer.height, fps, tmp)
    # its own session: a Ctrl-C at the terminal, meant for the command, which finishes its
    # outputs first, must not kill the encoder under it (its stdin's end stops it anyway)
    proc = subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        assert proc.stdin is not None
        try:
            for k in steps:
                proc.stdin.write(renderer.draw(int(k)).tobytes())
        except BrokenPipeError:
            pass
        _, err = proc.communicate()
        if proc.returncode != 0:
            msg = err.decode(errors="replace").strip().splitlines()
            raise RuntimeError(f"ffmpeg failed: {msg[-1] if msg else proc.returncode}")
        tmp.replace(path)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        tmp.unlink(missing_ok=True)
