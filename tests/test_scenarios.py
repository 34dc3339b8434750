"""The paper's scenarios in closed loop: assert its qualitative claims, with margins."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cotransport_sim.recording import compute_metrics
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import CONFIG_DIR, load_scenario

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def metrics_of(name: str, **kw) -> dict:
    return compute_metrics(run_scenario(load_scenario(CONFIG_DIR / name), **kw))


@pytest.fixture(scope="module")
def default_metrics() -> dict:
    return metrics_of("default.yaml")


def test_default_completes_without_collision(default_metrics: dict) -> None:
    m = default_metrics
    assert m["status"] == "completed"
    assert m["collisions"] == 0
    assert m["sim_time_s"] == pytest.approx(30.0)
    assert m["first_intervention_s"] is not None, "the followers never had to act"


def test_default_is_barrier_safe(default_metrics: dict) -> None:
    """The verdict (cotransport_sim/safety.py): the truth's h_d < 0 for at most 0.2 s with
    min h_d >= -0.02 m^2, h_v and h_omega < 0 for at most 0.2 s each, no collision."""
    m = default_metrics
    assert m["barrier_safe"], m["safety_failures"]
    assert m["h_d_violation_s"] <= 0.2 and m["min_h_d"] >= -0.02
    assert m["h_v_violation_s"] <= 0.2 and m["h_omega_violation_s"] <= 0.2
    assert m["min_clearance_m"] > 0.9 * m["delta_p"]
    assert m["qp_failures"] == 0
    assert m["peak_force_n"] < 100.0


def test_default_no_worse_than_the_paper_reading(default_metrics: dict) -> None:
    """The defaults against config/paper.yaml on the same 30 s (docs/results.md): the paper's
    reading keeps delta_p lost for 4.9 s (min h_d -0.027 m^2) and tracks at 0.71 m RMSE with
    235 N/s of follower force variation; the defaults keep h_d >= 0, track within 0.65 m and
    vary their forces by at most 30 N/s."""
    m = default_metrics
    paper = metrics_of("paper.yaml")
    assert paper["collisions"] == 0 and not paper["barrier_safe"]
    assert paper["h_d_violation_s"] > 1.0
    assert m["h_d_violation_s"] < paper["h_d_violation_s"]
    assert m["min_h_d"] > paper["min_h_d"]
    assert m["tracking_rmse_m"] <= 0.65 and m["tracking_rmse_m"] < paper["tracking_rmse_m"]
    assert m["max_follower_force_tv_nps"] <= 30.0
    assert m["max_follower_force_tv_nps"] < 0.5 * paper["max_follower_force_tv_nps"]
    assert m["force_within_bound"] and m["saturation_s"] == 0.0


def test_no_trust_with_aggressive_gains_blows_up_soon_after_the_first_evasive_action() -> None:
    m = metrics_of("fig4a_no_trust.yaml", duration_s=6.0)
    assert m["status"] == "diverged"
    assert m["first_intervention_s"] is not None
    assert m["status_time_s"] - m["first_intervention_s"] < 1.5
    assert m["peak_force_n"] > 10 * 412.0


def test_timid_gains_under_react_near_obstacles() -> None:
    m = metrics_of("fig4b_timid.yaml", duration_s=12.0)
    assert m["min_clearance_m"] < m["delta_p"]
    assert m["min_h_d"] < -0.5 * m["delta_p"] ** 2


def test_low_control_rate_is_unstable_or_violates_badly() -> None:
    m = metrics_of("low_rate.yaml", duration_s=20.0)
    bad = (
        m["status"] == "diverged"
        or m["collisions"] > 0
        or m["min_clearance_m"] < 0.5 * m["delta_p"]
    )
    assert bad, m


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cotransport_sim.run", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_cli_writes_metrics_trajectory_and_report(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = _cli(
        "--config", "config/default.yaml", "--out", str(out), "--duration", "0.5", "--seed", "3"
    )
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "status sim_time_s wall_time_s steps control_hz collisions min_clearance_m min_h_d "
        "max_speed_mps max_omega_radps speed_violation_s omega_violation_s delta_p delta_v "
        "delta_omega peak_force_n tracking_rmse_m qp_failures agents"
    ).split():
        assert key in m
    assert m["steps"] == 50 and m["seed"] == 3
    assert set(m["agents"]) == {"leader", "follower_1", "follower_2", "follower_3"}
    for a in m["agents"].values():
        assert {"role", "peak_force_n", "mean_trust", "min_trust", "qp_failures"} <= set(a)
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0].startswith("t,x,y,theta,vx,vy,omega,Fx_leader,Fy_leader,Mz_leader")
    assert len(lines) == 51
    assert (out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert r.stdout.strip().startswith("completed")


def test_cli_bad_config_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: " + str(CONFIG_DIR / "default.yaml") + "\nload: {mass: -1}\n")
    r = _cli("--config", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert r.stderr.strip() == "config error: load.mass: Input should be greater than 0"
    r = _cli("--config", "config/default.yaml", "--set", "timing.control_hz=-5")
    assert r.returncode == 2 and r.stderr.startswith("config error: timing.control_hz:")


def test_divergence_ends_the_run_cleanly() -> None:
    sc = load_scenario(CONFIG_DIR / "default.yaml", {"run.divergence_force_n": 1.0})
    rec = run_scenario(sc, duration_s=2.0)
    m = compute_metrics(rec)
    assert m["status"] == "diverged"
    assert m["status_time_s"] is not None and m["status_time_s"] < 0.1
    assert "divergence_force_n" in m["status_reason"]
