"""Sweeps: planning, resuming, error rows, a dying worker, Ctrl-C, plots, local vs Dask.

Bad input goes through the real CLI in subprocesses: exit code 2 and exactly one stderr line
``sweep error: ...`` or ``config error: ...``, with nothing run.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cotransport_agent.config import AgentConfig
from cotransport_agent.controller import Controller, make_controller
from cotransport_sim.safety import is_collision_free, is_safe
from cotransport_sim.sweep import (
    Axis,
    Job,
    Outcome,
    SweepError,
    SweepInterrupted,
    parse_grid,
    parse_seeds,
    parse_sets,
    plan_jobs,
    run_sweep,
)

REPO = Path(__file__).resolve().parent.parent
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DURATION = 0.3
C1 = "controller.follower.c1"
C2 = "controller.follower.c2"
GRID = {C1: [2.0, 4.0], C2: [8.0, 16.0]}


def raising_factory(cfg: AgentConfig) -> Controller:
    """The built-in controllers, but a follower with c1 = 8 raises."""
    if cfg.role == "follower" and cfg.follower.c1 == 8:
        raise RuntimeError("boom at c1=8")
    return make_controller(cfg)


def crashing_factory(cfg: AgentConfig) -> Controller:
    """The built-in controllers, but a follower with c1 = 8 segfaults its process."""
    if cfg.role == "follower" and cfg.follower.c1 == 8:
        os.kill(os.getpid(), signal.SIGSEGV)
    return make_controller(cfg)


def sweep(out: Path, **kw):
    kw.setdefault("grid", GRID)
    kw.setdefault("seeds", [1, 2])
    kw.setdefault("duration_s", DURATION)
    kw.setdefault("jobs", 2)
    kw.setdefault("plots", False)
    return run_sweep(out=out, **kw)


def read_csv(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cotransport_sim.sweep", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# -- planning -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("spec", "seeds"),
    [
        ("3", (1, 2, 3)),
        ("1", (1,)),
        ("3,5,7-9", (3, 5, 7, 8, 9)),
        (" 4 , 2 ", (4, 2)),
        ("0-2", (0, 1, 2)),
        ("5-5", (5,)),
    ],
)
def test_seed_specs(spec, seeds):
    assert parse_seeds(spec) == seeds


@pytest.mark.parametrize(
    "spec", ["0", "3-1", "a", "", " ", "1,,2", "1,1", "2-", "-2", "1.5", "1-2-3"]
)
def test_bad_seed_specs(spec):
    with pytest.raises(SweepError, match=r"^--seeds"):
        parse_seeds(spec)


@given(
    st.lists(st.integers(0, 50), min_size=2, max_size=6, unique=True),
    st.lists(st.integers(0, 5), min_size=6, max_size=6),
)
def test_seed_list_is_the_concatenation_of_its_items(starts, lengths):
    blocks = [list(range(10 * s, 10 * s + n + 1)) for s, n in zip(starts, lengths, strict=False)]
    spec = ",".join(f"{b[0]}-{b[-1]}" if len(b) > 1 else str(b[0]) for b in blocks)
    assert parse_seeds(spec) == tuple(s for b in blocks for s in b)


@given(st.integers(1, 500))
def test_seed_count(n):
    assert parse_seeds(str(n)) == tuple(range(1, n + 1))


def test_grid_values_are_yaml_with_brackets_and_quotes():
    (axis,) = parse_grid(["a.b=1,2.5,1e-3,x,'c,d',[1,2],{k: 3},true,null"])
    assert axis == Axis("a.b", (1, 2.5, 0.001, "x", "c,d", [1, 2], {"k": 3}, True, None))
    assert parse_sets(["a.b=[1, 2]", "c=1,2", "d="]) == {"a.b": [1, 2], "c": "1,2", "d": None}


@pytest.mark.parametrize(
    "items",
    [["k="], ["k"], ["=1,2"], ["k=1,,2"], ["k=1,"], ["k=[1,2"], ["k=1,1"], ["k=1", "k=2"]],
)
def test_bad_grids(items):
    with pytest.raises(SweepError, match=r"^--grid"):
        parse_grid(items)


def test_jobs_are_grid_order_times_seeds_with_stable_ids():
    axes = parse_grid([f"{C1}=2,4", "name=a,b"])
    jobs = plan_jobs(axes, [3, 1])
    assert [(j.point[C1], j.point["name"], j.seed) for j in jobs] == [
        (2, "a", 3), (2, "a", 1), (2, "b", 3), (2, "b", 1),
        (4, "a", 3), (4, "a", 1), (4, "b", 3), (4, "b", 1),
    ]  # fmt: skip
    assert jobs[0].id.startswith("c1=2_name=a_s3-")
    assert len({j.id for j in jobs}) == len(jobs)
    assert [j.id for j in plan_jobs(parse_grid([f"{C1}=2,4", "name=a,b"]), [3, 1])] == [
        j.id for j in jobs
    ]
    two, two_float = (plan_jobs(parse_grid([f"{C1}={v}"]), [1])[0].id for v in ("2", "2.0"))
    assert two != two_float and two.startswith("c1=2_s1-") and two_float.startswith("c1=2.0_s1-")
    assert plan_jobs((), [1])[0].id.startswith("s1-")


# -- running --------------------------------------------------------------------------------------
def test_results_rows_columns_and_outputs(tmp_path):
    out = tmp_path / "sweep"
    res = sweep(out, keep_trajectories=True)
    rows = read_csv(out / "results.csv")
    assert res.ran == len(rows) == 8
    assert [(float(r[C1]), float(r[C2]), int(r["seed"])) for r in rows] == [
        (c1, c2, s) for c1 in GRID[C1] for c2 in GRID[C2] for s in (1, 2)
    ]
    header = list(rows[0])
    assert header[:9] == [
        "run_id", C1, C2, "seed", "status", "safe", "collision_free", "failures", "error"
    ]  # fmt: skip
    assert len(header) == len(set(header))  # the metrics' own collision_free is that column
    assert "agents.follower_1.peak_force_n" in header
    assert "min_clearance_m" in header
    # the verdicts' inputs on the truth, the tracking, the backup and the verdicts themselves
    for column in (
        "min_h_d", "h_d_violation_s", "h_d_longest_violation_s", "min_h_v", "h_v_violation_s",
        "min_h_omega", "h_omega_violation_s", "barriers.d.min", "perceived_min_h_d",
        "tracking_rmse_m", "path_deviation_max_m", "backup_steps", "agents.follower_1.backup_s",
        "barrier_safe", "safety_failures",
    ):  # fmt: skip
        assert column in header, column
    assert not [c for c in header if "wall_time" in c or "step_time_s" in c]
    for row, r in zip(rows, res.rows, strict=True):
        run = out / "runs" / row["run_id"]
        metrics = json.loads((run / "metrics.json").read_text())
        assert "wall_time_s" in metrics
        assert (run / "trajectory.csv").stat().st_size > 0
        assert row["safe"] == str(is_safe(metrics)) == str(r["safe"]) == "True"
        assert row["safe"] == str(metrics["barrier_safe"]) == row["barrier_safe"]
        assert row["collision_free"] == str(is_collision_free(metrics)) == "True"
        assert row["collision_free"] == str(metrics["collision_free"]) == str(r["collision_free"])
        assert row["failures"] == "" and row["safety_failures"] == "[]"
        assert row["status"] == "completed"
    assert not list(out.rglob("*.tmp"))


@pytest.mark.slow
def test_local_and_dask_give_identical_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = sweep(tmp_path / "local")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        dask = sweep(tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert local.ran == dask.ran == 8
    a = (tmp_path / "local" / "results.csv").read_bytes()
    assert a == (tmp_path / "dask" / "results.csv").read_bytes()
    assert a.count(b"\n") == 9


def test_interrupted_sweep_resumes_only_the_missing_runs(tmp_path):
    out = tmp_path / "sweep"
    ran: list[str] = []

    def stop_after_3(job: Job, outcome: Outcome) -> None:
        ran.append(job.id)
        if len(ran) == 3:
            raise KeyboardInterrupt

    with pytest.raises(SweepInterrupted) as info:
        sweep(out, jobs=1, on_run=stop_after_3)
    assert (info.value.finished, info.value.total, info.value.ran) == (3, 8, 3)
    assert len(read_csv(out / "results.csv")) == 3
    first = set(ran)
    again: list[str] = []
    res = sweep(out, on_run=lambda job, outcome: again.append(job.id))
    assert res.ran == 5 and len(res.rows) == 8
    assert first.isdisjoint(again) and len(set(again)) == 5

    removed = [r["run_id"] for r in res.rows[1:3]]
    for run_id in removed:
        (out / "runs" / run_id / "metrics.json").unlink()
    again.clear()
    assert sweep(out, on_run=lambda job, outcome: again.append(job.id)).ran == 2
    assert sorted(again) == sorted(removed)
    assert sweep(out).ran == 0

    fresh = tmp_path / "fresh"
    sweep(fresh)
    assert (out / "results.csv").read_bytes() == (fresh / "results.csv").read_bytes()


def test_seeds_may_be_extended_but_not_the_spec(tmp_path):
    out = tmp_path / "sweep"
    sweep(out, grid={C1: [2.0]}, seeds=[1, 2])
    res = sweep(out, grid={C1: [2.0]}, seeds=[1, 2, 3, 4])
    assert res.ran == 2
    assert [r["seed"] for r in res.rows] == [1, 2, 3, 4]
    for kw, what in (
        ({"grid": {C1: [2.0, 4.0]}}, "grid"),
        ({"grid": {C1: [2.0]}, "duration_s": 0.2}, "duration"),
        ({"grid": {C1: [2.0]}, "sets": {C2: 9.0}}, "--set"),
    ):
        with pytest.raises(SweepError, match=f"different {what}"):
            sweep(out, **kw)


def test_a_run_that_raises_becomes_an_error_row(tmp_path):
    out = tmp_path / "sweep"
    grid = {C1: [4.0, 8.0]}
    res = sweep(out, grid=grid, factory=raising_factory)
    rows = read_csv(out / "results.csv")
    assert [r["status"] for r in rows] == ["completed", "completed", "error", "error"]
    bad = rows[2]
    assert bad["safe"] == "False" and "RuntimeError: boom at c1=8" in bad["error"]
    assert bad["collision_free"] == "False"
    assert bad["min_clearance_m"] == ""
    assert "boom" in (out / "runs" / bad["run_id"] / "error.json").read_text()
    assert res.errors == 2 and res.safe == 2
    assert sweep(out, grid=grid, factory=raising_factory).ran == 0
    assert sweep(out, grid=grid, factory=raising_factory, retry_errors=True).ran == 2
    assert sweep(out, grid=grid, retry_errors=True).errors == 0


def test_a_dying_worker_becomes_an_error_row(tmp_path):
    out = tmp_path / "sweep"
    res = sweep(out, grid={C1: [4.0, 8.0, 2.0]}, seeds=[1], factory=crashing_factory)
    assert [r["status"] for r in res.rows] == ["completed", "error", "completed"]
    assert "worker process died" in res.rows[1]["error"]
    assert "SIGSEGV" in res.rows[1]["error"]


def test_plots_for_two_axes_one_categorical(tmp_path):
    out = tmp_path / "sweep"
    grid = {C1: [2.0, 4.0, 8.0], "controller.follower.trust.apply_to": ["input", "correction"]}
    res = sweep(out, grid=grid, seeds=[1], plots=True)
    names = sorted(p.name for p in res.plots)
    assert names == [
        "axis_controller.follower.c1.png",
        "axis_controller.follower.trust.apply_to.png",
        "heatmap_controller.follower.c1__controller.follower.trust.apply_to.png",
    ]
    for p in res.plots:
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000


def test_seeds_only_gives_a_summary_plot(tmp_path):
    res = sweep(tmp_path / "sweep", grid={}, seeds=[1, 2, 3], plots=True)
    assert [p.name for p in res.plots] == ["summary.png"]
    assert res.plots[0].read_bytes()[:8] == PNG_MAGIC
    assert [r["seed"] for r in res.rows] == [1, 2, 3]


# -- the command line -----------------------------------------------------------------------------
BAD_INPUT = {
    "unknown key": (["--grid", "controller.follower.nope=1,2"], "config error: controller."),
    "schema rejects a grid value": (
        ["--grid", f"{C1}=2,-1"],
        rf"config error: {C1}: .*\(grid point {C1}=-1\)",
    ),
    "schema rejects a set": (["--set", "timing.control_hz=-5"], "config error: timing.control_hz"),
    "empty axis": (["--grid", f"{C1}="], f"sweep error: --grid {C1}=: an axis needs"),
    "empty value": (["--grid", f"{C1}=2,,4"], "sweep error: --grid"),
    "grid without =": (["--grid", C1], "sweep error: --grid"),
    "set without =": (["--set", C1], "sweep error: --set"),
    "seeds 0": (["--seeds", "0"], "sweep error: --seeds 0:"),
    "seeds 3-1": (["--seeds", "3-1"], "sweep error: --seeds 3-1:"),
    "seeds a": (["--seeds", "a"], "sweep error: --seeds a:"),
    "seeds empty": (["--seeds", ""], "sweep error: --seeds:"),
    "duplicate axis": (["--grid", f"{C1}=2", "--grid", f"{C1}=4"], "sweep error: --grid"),
    "swept and set": (["--grid", f"{C1}=2", "--set", f"{C1}=4"], "sweep error: --set"),
    "seed swept": (["--grid", "seed=1,2"], "sweep error: --grid seed=1,2: .*--seeds"),
    "bad duration": (["--duration", "-1"], "config error: --duration:"),
    "bad jobs": (["--jobs", "0"], "sweep error: --jobs 0:"),
    "jobs not a number": (["--jobs", "x"], "sweep error: argument --jobs"),
    "missing config": (["--config", "nope.yaml"], "config error: nope.yaml: cannot read"),
    "unreachable scheduler": (
        ["--scheduler", f"tcp://127.0.0.1:{free_port()}"],
        r"sweep error: --scheduler tcp://127\.0\.0\.1:\d+: cannot connect \(.+\)$",
    ),
}


@pytest.fixture(scope="module")
def bad_input_results(tmp_path_factory):
    """Every bad-input case, run at once in its own subprocess."""
    root = tmp_path_factory.mktemp("bad")

    def one(name: str):
        args, _ = BAD_INPUT[name]
        out = root / re.sub(r"\W+", "_", name)
        duration = [] if "--duration" in args else ["--duration", "0.3"]
        return cli(*args, *duration, "--out", str(out)), out

    with ThreadPoolExecutor(4) as pool:
        return dict(zip(BAD_INPUT, pool.map(one, BAD_INPUT), strict=True))


@pytest.mark.parametrize("name", list(BAD_INPUT))
def test_bad_input_is_one_line_and_exit_2(bad_input_results, name):
    proc, out = bad_input_results[name]
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert re.match(BAD_INPUT[name][1], lines[0]), lines[0]
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""
    assert not out.exists()


def test_cli_refuses_a_folder_of_another_sweep(tmp_path):
    out = tmp_path / "sweep"
    sweep(out, grid={C1: [2.0]}, seeds=[1])
    proc = cli("--grid", f"{C1}=4", "--seeds", "1", "--duration", "0.3", "--out", str(out))
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"sweep error: --out {out}: holds a sweep with a different grid: rerun it as it was or "
        "use a new --out"
    )
    assert len(list((out / "runs").iterdir())) == 1


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_the_rerun_finishes_the_rest(tmp_path):
    out = tmp_path / "sweep"
    args = ["--seeds", "16", "--duration", "0.5", "--jobs", "2", "--out", str(out), "--no-plots"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "cotransport_sim.sweep", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob("runs/*/metrics.json"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    done = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/metrics.json")}
    m = re.fullmatch(
        r"sweep interrupted: (\d+) of 16 runs finished \((\d+) in this session\); "
        r"rerun the same command to resume -> .+",
        lines[0],
    )
    assert m and int(m[1]) == int(m[2]) == len(done) < 16, lines[0]
    assert len(read_csv(out / "results.csv")) == len(done)

    rerun = cli(*args)
    assert rerun.returncode == 0, rerun.stderr
    assert rerun.stdout.startswith(f"sweep: 16 runs ({16 - len(done)} run now), ")
    assert {p: p.stat().st_mtime_ns for p in done} == done
    assert len(read_csv(out / "results.csv")) == 16
