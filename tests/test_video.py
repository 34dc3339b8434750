"""--video: a short run rendered to a GIF, frame count, content and the load's position."""

from __future__ import annotations

import csv
import itertools
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cotransport_sim.run import main as run_main
from cotransport_sim.scenario import DEFAULT_CONFIG, ConfigError
from cotransport_sim.video import (
    SceneRenderer,
    VideoStyle,
    check_video_path,
    frame_steps,
    render_video,
)

ROOT = Path(__file__).resolve().parent.parent
MAGENTA = (1.0, 0.0, 1.0, 1.0)


def test_frame_steps_hand_worked():
    t = [0.01 * k for k in range(1, 51)]  # 0.5 s at 100 Hz
    assert frame_steps(t, 10).tolist() == [0, 10, 20, 30, 40]
    assert frame_steps(t, 100).tolist() == list(range(50))
    assert frame_steps(t, 1).tolist() == [0]
    assert frame_steps([], 20).size == 0


def test_bad_video_paths():
    with pytest.raises(ConfigError, match=r"--video: must end in \.gif or \.mp4"):
        check_video_path("out.avi")
    with pytest.raises(ConfigError, match="no folder"):
        check_video_path("/nonexistent/dir/out.gif")


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("video")
    gif = out / "run.gif"
    code = run_main(
        ["--config", str(DEFAULT_CONFIG), "--duration", "0.8", "--out", str(out / "run"),
         "--no-report", "--video", str(gif), "--video-fps", "10"]
    )  # fmt: skip
    assert code == 0
    return out


def _frames(path: Path) -> list[np.ndarray]:
    im = Image.open(path)
    frames = []
    for i in range(im.n_frames):
        im.seek(i)
        frames.append(np.asarray(im.convert("RGB"), dtype=float))
    return frames


def test_video_frames_are_counted_and_not_blank(short_run):
    frames = _frames(short_run / "run.gif")
    # 80 steps at 100 Hz, t = 0.01 ... 0.80: frames at 0.01, 0.11, ..., 0.71
    assert len(frames) == 8
    for f in frames:
        assert f.std() > 10.0
    # the time stamp (at least) changes from frame to frame
    assert all(np.any(a != b) for a, b in itertools.pairwise(frames))


def _trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    return t, xy


def test_load_is_drawn_where_trajectory_csv_puts_it(tmp_path):
    from cotransport_sim.recording import write_outputs
    from cotransport_sim.run import run_scenario
    from cotransport_sim.scenario import load_scenario

    sc = load_scenario(DEFAULT_CONFIG, {"load.initial.vx": 0.8, "load.initial.vy": 0.3})
    rec = run_scenario(sc, duration_s=1.0)
    write_outputs(rec, tmp_path, report=False)
    style = VideoStyle(load_face=MAGENTA, load_edge="magenta")
    gif = tmp_path / "load.gif"
    n = render_video(rec, gif, fps=5, style=style)
    frames = _frames(gif)
    assert n == len(frames) == 5
    t, xy = _trajectory(tmp_path / "trajectory.csv")
    renderer = SceneRenderer(rec, style)
    m_per_px = abs(renderer.to_pixel(1.0, 0.0)[0] - renderer.to_pixel(0.0, 0.0)[0]) ** -1
    for j, (frame, k) in enumerate(zip(frames, frame_steps(t, 5), strict=True)):
        r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
        mask = (r > 200) & (g < 80) & (b > 200)
        assert mask.sum() > 100, j
        rows, cols = np.nonzero(mask)
        col, row = renderer.to_pixel(*xy[k])
        err_px = np.hypot(cols.mean() - col, rows.mean() - row)
        assert err_px * m_per_px < 0.03, (j, err_px)
    # the load moved: the centroids of the first and last frames are apart
    assert np.hypot(*(xy[frame_steps(t, 5)[-1]] - xy[0])) > 0.5


def test_mp4_goes_through_ffmpeg(tmp_path, monkeypatch):
    """A stand-in ffmpeg on the PATH receives every frame as raw RGB on stdin."""
    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text(
        f"#!{sys.executable}\n"
        "import sys\n"
        "a = sys.argv\n"
        "w, h = map(int, a[a.index('-s') + 1].split('x'))\n"
        "data = sys.stdin.buffer.read()\n"
        "assert len(data) % (w * h * 3) == 0\n"
        "open(a[-1], 'w').write(str(len(data) // (w * h * 3)))\n"
    )
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}:{__import__('os').environ['PATH']}")
    from cotransport_sim.run import run_scenario
    from cotransport_sim.scenario import load_scenario

    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=0.3)
    out = check_video_path(tmp_path / "run.mp4")
    assert render_video(rec, out, fps=20) == 6
    assert out.read_text() == "6"


@pytest.mark.skipif(
    shutil.which("ffmpeg") is None,
    reason="needs an ffmpeg on the PATH: a system one, or the dev extra's imageio-ffmpeg "
    '(pip install -e ".[dev]"), whose binary conftest.py puts there',
)
def test_a_real_ffmpeg_writes_an_mp4_that_decodes_to_every_frame(tmp_path):
    """With a real ffmpeg (a system install, or the static binary of the imageio-ffmpeg wheel,
    which CI has): the .mp4 decodes without an error, H.264 at the asked rate, one frame per
    1/fps s."""
    from cotransport_sim.run import run_scenario
    from cotransport_sim.scenario import load_scenario

    rec = run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=1.0)
    out = check_video_path(tmp_path / "run.mp4")
    assert render_video(rec, out, fps=20) == 20
    probe = subprocess.run(
        ["ffmpeg", "-v", "error", "-i", str(out), "-f", "framemd5", "-"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert probe.returncode == 0 and probe.stderr == "", probe.stderr
    frames = [ln for ln in probe.stdout.splitlines() if ln and not ln.startswith("#")]
    assert len(frames) == 20
    info = subprocess.run(["ffmpeg", "-i", str(out)], capture_output=True, text=True, timeout=60)
    assert "h264" in info.stderr and "20 fps" in info.stderr


@pytest.mark.parametrize(
    "args, rule",
    [
        (["--video", "bad.xyz"], "--video: must end in .gif or .mp4"),
        (["--video", "x.gif", "--video-fps", "0"], "--video-fps:"),
    ],
)
@pytest.mark.parametrize("module", ["cotransport_sim.run", "cotransport_sim.launch"])
def test_bad_video_option_is_one_line_and_exit_2(tmp_path, module, args, rule):
    p = subprocess.run(
        [sys.executable, "-m", module, "--out", str(tmp_path / "o"), *args],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"config error: {rule}"), p.stderr
    assert not (tmp_path / "o").exists()
