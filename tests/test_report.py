"""report.png: drawn from a real (short) closed loop, and robust to degenerate records."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from matplotlib.image import imread

from cotransport_sim.recording import RunRecord, compute_metrics, write_outputs
from cotransport_sim.report import DPI, FIGSIZE, plot_report
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario, scenario_from_dict

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def check_png(path: Path, min_bytes: int = 0) -> np.ndarray:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > min_bytes
    return imread(path)


@pytest.fixture(scope="module")
def short_run() -> RunRecord:
    return run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=1.0)


@pytest.mark.slow
def test_report_of_a_real_run(short_run: RunRecord, tmp_path: Path) -> None:
    assert len(short_run.t) == 100
    out = tmp_path / "report.png"
    plot_report(short_run, out)
    img = check_png(out, min_bytes=20_000)
    h, w = img.shape[:2]
    assert (w, h) == (round(FIGSIZE[0] * DPI), round(FIGSIZE[1] * DPI))
    assert img.shape[2] in (3, 4)
    assert np.std(img[..., :3]) > 0.05  # something was drawn, not a blank page


@pytest.mark.slow
def test_write_outputs_writes_the_report(short_run: RunRecord, tmp_path: Path) -> None:
    write_outputs(short_run, tmp_path)
    check_png(tmp_path / "report.png", min_bytes=20_000)


def test_zero_steps_says_no_data(tmp_path: Path) -> None:
    rec = RunRecord(load_scenario(DEFAULT_CONFIG))
    out = tmp_path / "empty.png"
    plot_report(rec, out)
    img = check_png(out)
    assert img.shape[0] > 100 and img.shape[1] > 100


@pytest.mark.slow
def test_diverged_looking_record(short_run: RunRecord, tmp_path: Path) -> None:
    rec = copy.deepcopy(short_run)
    del rec.t[12:], rec.states[12:], rec.clearance[12:], rec.desired[12:]
    del rec.obstacles[12:], rec.hits[12:]
    for tr in rec.agents.values():
        for name in ("forces", "trust", "h_v", "h_omega", "h_d_min"):
            del getattr(tr, name)[12:]
    for k in range(6, 12):
        rec.states[k] = (math.nan,) * 6
    rec.states[5] = (1e9, -1e9, 3.0, 1e12, 1e12, 1e9)
    f1 = rec.agents["follower_1"]
    f1.h_v[-3:] = [-1e12, math.nan, -math.inf]
    f1.h_omega[-1] = math.nan
    f1.h_d_min[:] = [math.inf] * len(f1.h_d_min)
    f1.trust[-1] = math.nan
    f1.forces[-2:] = [(1e9, 1e9, 0.0), (math.inf, math.nan, math.nan)]
    rec.agents["follower_2"].h_d_min[-1] = -1e6
    del rec.agents["follower_3"].h_v[4:]  # a diagnostics list shorter than the run
    rec.clearance[-1] = math.nan
    rec.status, rec.status_time_s = "diverged", rec.t[-1]
    rec.status_reason = "the load state is not finite"
    out = tmp_path / "diverged.png"
    plot_report(rec, out)
    check_png(out, min_bytes=20_000)


def test_leader_only_without_moving_obstacles(tmp_path: Path) -> None:
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data["agents"] = data["agents"][:1]
    data["world"]["moving_obstacles"] = []
    rec = run_scenario(scenario_from_dict(data), duration_s=0.2)
    assert not any(tr.role == "follower" for tr in rec.agents.values())
    out = tmp_path / "leader_only.png"
    plot_report(rec, out)
    check_png(out, min_bytes=20_000)


def test_followers_only_single_step(tmp_path: Path) -> None:
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data["agents"] = data["agents"][1:]
    data["world"]["obstacles"] = []
    rec = run_scenario(scenario_from_dict(data), duration_s=0.01)
    assert len(rec.t) == 1 and not rec.desired
    out = tmp_path / "one_step.png"
    plot_report(rec, out)
    check_png(out, min_bytes=20_000)


def test_metrics_of_a_run_aborted_before_its_first_step():
    """A launch whose agents never connect has no step: its metrics still compute."""
    rec = RunRecord(load_scenario("config/default.yaml", {}))
    rec.status, rec.status_reason = "aborted", "agents never connected"
    m = compute_metrics(rec)
    assert (m["status"], m["steps"], m["collisions"]) == ("aborted", 0, 0)
    assert m["peak_force_n"] == 0.0
    assert all(a["force_tv_nps"] == 0.0 for a in m["agents"].values())


def test_metrics_of_a_hand_built_record_have_the_hand_worked_values():
    """Ten steps at 100 Hz with known states, h_d, trust and forces."""
    from cotransport_msgs_py.types import LoadState, Wrench
    from cotransport_sim.world import Truth

    sc = load_scenario(DEFAULT_CONFIG)  # delta_v 1.0 m/s, delta_omega 0.6 rad/s
    rec = RunRecord(sc)
    speed = [0.5, 0.5, 1.5, 1.5, 1.5, 0.5, 0.5, 1.5, 0.5, 0.5]
    omega = [0.0, 0.0, 0.0, 0.0, 0.0, 0.7, 0.0, 0.0, 0.0, 0.0]
    h_d = [1.0, 1.0, -0.1, -0.1, -0.1, 1.0, -0.2, 1.0, 1.0, 1.0]
    psi = [3.0, 3.0, 2.0, 1.0, 1.0, 2.0, 3.0, 3.0, 3.0, 3.0]
    fx = [0.0, 10.0, 10.0, 40.0, 40.0, 40.0, 0.0, 0.0, 0.0, 0.0]
    clearance = [0.5, 0.5, 0.29, 0.29, 0.29, 0.5, 0.28, 0.5, 0.45, 0.41]  # delta_p = 0.3
    for k in range(10):
        state = LoadState(0.1 * k, 0.0, 0.0, speed[k], 0.0, omega[k])
        truth = Truth((k + 1) * 10_000_000, state, speed[k], omega[k], clearance[k], 0, False)
        applied = {"follower_1": Wrench(fx[k], 0.0, 0.0)}
        diag = {
            "leader": {"p_d": [0.1 * k, 0.3]},
            "follower_1": {"psi": psi[k], "h_v": 0.5, "h_omega": 0.3, "h_d_min": h_d[k]},
        }
        rec.add(truth, applied, diag)
    m = compute_metrics(rec)
    assert m["steps"] == 10 and m["sim_time_s"] == pytest.approx(0.1)
    assert m["speed_violation_s"] == pytest.approx(0.04)
    assert m["omega_violation_s"] == pytest.approx(0.01)
    assert m["max_speed_mps"] == 1.5 and m["max_omega_radps"] == 0.7
    # the barriers of the truth: h_d = clearance^2 - delta_p^2 < 0 at steps 2-4 and 6
    assert m["h_d_violation_s"] == pytest.approx(0.04)
    assert m["h_d_longest_violation_s"] == pytest.approx(0.03)
    assert m["min_h_d"] == pytest.approx(0.28**2 - 0.3**2)
    assert m["h_v_violation_s"] == pytest.approx(0.04)
    assert m["h_omega_violation_s"] == pytest.approx(0.01)
    # within the verdict's tolerances: 0.04 s <= 0.2 s below zero each, min h_d -0.0116 >= -0.02
    assert m["barrier_safe"] and m["collision_free"]
    # ... those the follower perceived (its h_d_min)
    assert m["perceived_h_d_violation_s"] == pytest.approx(0.04)
    assert m["perceived_min_h_d"] == -0.2
    # against the circle's p_d(t) = (3 cos phi, 3 + 3 sin phi), phi = -pi/2 + 2 pi t / 30, at
    # the step's start t = 0.01 k (the state is the one after it)
    t = 0.01 * np.arange(10)
    phi = -math.pi / 2 + 2 * math.pi * t / 30.0
    err = np.hypot(0.1 * np.arange(10) - 3 * np.cos(phi), -3 - 3 * np.sin(phi))
    assert m["tracking_rmse_m"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-9)
    assert m["min_clearance_m"] == pytest.approx(0.28)
    f1 = m["agents"]["follower_1"]
    assert f1["mean_trust"] == pytest.approx(2.4) and f1["min_trust"] == 1.0
    assert f1["peak_force_n"] == 40.0
    # total variation: |10 - 0| + |30| + |40| over 0.1 s
    assert f1["force_tv_nps"] == pytest.approx(800.0)


@pytest.mark.parametrize("followers", [3, 6, 16])
def test_the_legend_never_covers_a_panel_at_any_team_size(followers: int) -> None:
    """team.yaml with 3, 6 and 16 followers: the legend's box lies inside the figure and meets
    no other panel (its tick labels and titles included)."""
    from cotransport_sim.report import report_figure

    sc = load_scenario(Path("config/team.yaml"), {"team.followers": followers})
    rec = run_scenario(sc, duration_s=0.05)
    fig = report_figure(rec)
    renderer = fig.canvas.get_renderer()
    (legend,) = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    box = legend.get_window_extent(renderer)
    assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= fig.bbox.x1 and box.y1 <= fig.bbox.y1
    for ax in fig.axes:
        if ax.get_legend() is None:
            other = ax.get_tightbbox(renderer)
            assert not box.overlaps(other), (ax.get_title(), box, other)
    labels = [t.get_text() for t in legend.get_texts()]
    assert (f"{followers} followers" in labels) == (followers + 1 > 8)
    assert ("follower_2" in labels) == (followers + 1 <= 8)
    assert min(t.get_fontsize() for t in legend.get_texts()) >= 6.0  # still legible
