"""The commands benchmark reads the simulator's own log for when the run's first step began and
when the finished run was saved (benchmarks/commands.py): hand-written logs."""

from __future__ import annotations

from pathlib import Path

from benchmarks.commands import sim_log_stamps

LOG = """\
[INFO] [1797860584.957519836] [cotransport_sim]: tf2_msgs is not installed: /tf is not published
[INFO] [1797860585.098020642] [cotransport_sim]: fig3_default: 4 agents, 30 steps; waiting
[INFO] [1797860585.734472955] [cotransport_sim]: all agents connected: starting
[WARN] [1797860585.900000000] [leader.controller]: completed: 30 steps, not the simulator
[INFO] [1797860586.102505459] [cotransport_sim]: completed: 30 steps, 0.30 s simulated
"""


def test_the_first_step_and_the_save_are_read_from_the_simulators_lines(tmp_path: Path):
    log = tmp_path / "cotransport_sim.log"
    log.write_text(LOG)
    first, last = sim_log_stamps(log)
    assert first == 1797860585.734472955
    assert last == 1797860586.102505459


def test_a_namespaced_released_run_is_read_too(tmp_path: Path):
    log = tmp_path / "cotransport_sim.log"
    log.write_text(
        "[INFO] [10.5] [team_a.cotransport_sim]: all agents connected: holding at t = 0 until x\n"
        "[INFO] [12.25] [team_a.cotransport_sim]: released: starting\n"
        "[INFO] [13.0] [team_a.cotransport_sim]: aborted: 12 steps, 0.12 s simulated\n"
    )
    assert sim_log_stamps(log) == (12.25, 13.0)


def test_a_log_without_the_run_has_no_stamps(tmp_path: Path):
    log = tmp_path / "cotransport_sim.log"
    log.write_text("[INFO] [1.0] [cotransport_sim]: fig3_default: 4 agents; waiting\n")
    assert sim_log_stamps(log) == (None, None)
    assert sim_log_stamps(tmp_path / "missing.log") == (None, None)
