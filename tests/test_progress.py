"""Progress bars (tqdm): in-process run, the launcher's step file, on a terminal only."""

from __future__ import annotations

from cotransport_sim.progress import StepFileProgress, enabled
from cotransport_sim.run import main as run_main


def test_the_in_process_run_shows_its_steps_when_asked(tmp_path, capsys):
    args = ["--out", str(tmp_path / "run"), "--duration", "0.2", "--no-report"]
    assert run_main([*args, "--progress", "on"]) == 0
    err = capsys.readouterr().err
    assert "run: 100%" in err and "20/20" in err, err
    assert run_main(args) == 0
    assert "run:" not in capsys.readouterr().err  # auto, and pytest's stderr is no terminal


def test_the_step_file_moves_the_bar_and_is_removed(tmp_path, capsys):
    path = tmp_path / ".progress"
    bar = StepFileProgress(path, "on")
    bar.poll()  # no file yet: nothing
    assert bar.bar is None
    path.write_text("30 120\n")
    bar.poll()
    assert bar.bar.total == 120 and bar.bar.n == 30
    path.write_text("not a number")  # a torn read is skipped
    bar.poll()
    assert bar.bar.n == 30
    path.write_text("120 120\n")
    (tmp_path / ".progress.tmp").write_text("")
    bar.close()
    assert bar.bar.n == 120
    assert not list(tmp_path.iterdir())
    assert "launch: 100%" in capsys.readouterr().err
    assert not enabled("off") and enabled("on") and enabled(True) and not enabled(False)
