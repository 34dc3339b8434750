"""What a user waits for: each command whole, from its start to its exit (the prompt coming
back), beside the step loop inside it and the bare lockstep skeleton's whole run with the same
processes and steps, all measured in this run.

* ``python -m cotransport_sim.run`` on config/default.yaml, 30 s, with its report (and without);
* ``python -m cotransport_sim.launch`` on config/default.yaml, 30 s, lockstep, with its report:
  also the time from the command's start to the simulator's first step and from its last step
  to the command's exit (the simulator's log stamps, ``logs/cotransport_sim.log``);
* config/team.yaml with ``team.followers=15`` (a team of 16), 10 s, launched the same way;
* the default launch on a fresh machine: an empty ``NUMBA_CACHE_DIR``, so every kernel is
  compiled (full run only: the compile alone takes about a minute of one core).

``--quick`` runs the first two with short durations (2 s and 1 s), to prove that they run.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.common import Row
from benchmarks.ros_lockstep import (
    CONFIG,
    CONTROL_PERIOD_S,
    REPO,
    SKELETON,
    claim_domain,
    launch_lockstep,
    run_skeleton,
)

TEAM = REPO / "config" / "team.yaml"
SIM_LOG = "cotransport_sim.log"
_STAMPED = re.compile(r"^\[\w+\] \[(\d+\.\d+)\] \[[^\]]*cotransport_sim\]: (.*)$")


def sim_log_stamps(log: Path) -> tuple[float | None, float | None]:
    """The wall-clock stamps (s since the epoch, the ROS logger's) at which the simulator
    started its first step ("... starting") and saved the finished run ("<status>: N steps");
    ``None`` for one the log lacks."""
    first = last = None
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return None, None
    for line in lines:
        m = _STAMPED.match(line)
        if m is None:
            continue
        stamp, text = float(m.group(1)), m.group(2)
        if first is None and text.endswith(": starting"):
            first = stamp
        elif re.match(r"^\w+: \d+ steps, ", text):
            last = stamp
    return first, last


def _compile(config: Path, *overrides: str) -> None:
    """``python -m cotransport_sim.run --compile-only``: the scenario's kernels into numba's
    cache and the note beside it, so that a timed command finds them as a user's second one
    does."""
    args = [sys.executable, "-m", "cotransport_sim.run", "--config", str(config), "--compile-only"]
    for kv in overrides:
        args += ["--set", kv]
    subprocess.run(args, cwd=REPO, capture_output=True, timeout=600, check=True)


def _metrics(out: Path, what: str, rc: int, tail: str) -> dict[str, Any]:
    path = out / "metrics.json"
    if rc != 0 or not path.exists():
        raise RuntimeError(f"{what} exited with code {rc}\n{tail}")
    m = json.loads(path.read_text())
    if m.get("status") != "completed":
        raise RuntimeError(f"{what}: {m.get('status')}: {m.get('status_reason')}")
    return m


def time_run(duration_s: float, out: Path, report: bool, timeout_s: float) -> dict[str, Any]:
    """``python -m cotransport_sim.run`` whole: its metrics plus ``whole_s``."""
    args = [sys.executable, "-m", "cotransport_sim.run", "--config", str(CONFIG)]
    args += ["--duration", f"{duration_s:g}", "--out", str(out)] + ["--no-report"] * (not report)
    t0 = time.perf_counter()
    proc = subprocess.run(
        args, cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False
    )
    whole = time.perf_counter() - t0
    m = _metrics(out, "cotransport_sim.run", proc.returncode, proc.stderr[-2000:])
    if report and not (out / "report.png").exists():
        raise RuntimeError("cotransport_sim.run wrote no report.png")
    return {**m, "whole_s": whole}


def time_launch(
    domain: int,
    duration_s: float,
    out: Path,
    overrides: tuple[str, ...] = (),
    timeout_s: float = 120.0,
    env: dict[str, str] | None = None,
    config: Path = CONFIG,
) -> dict[str, Any]:
    """``python -m cotransport_sim.launch`` whole, lockstep, with its report: its metrics plus
    ``whole_s``, ``to_first_step_s`` (start to the simulator's first step) and
    ``after_last_step_s`` (the simulator's save of the finished run to the command's exit)."""
    plain_log = {  # the simulator's log lines as sim_log_stamps reads them
        "RCUTILS_COLORIZED_OUTPUT": "0",
        "RCUTILS_CONSOLE_OUTPUT_FORMAT": "[{severity}] [{time}] [{name}]: {message}",
    }
    started = time.time()
    rc, p, whole = launch_lockstep(
        domain,
        duration_s,
        out,
        out.parent / f"{out.name}-logs",
        overrides=overrides,
        report=True,
        timeout_s=timeout_s,
        config=config,
        env={**plain_log, **(env or {})},
    )
    ended = started + whole
    m = _metrics(out, "cotransport_sim.launch", rc, p.tail())
    if not (out / "report.png").exists():
        raise RuntimeError("cotransport_sim.launch wrote no report.png")
    first, last = sim_log_stamps(out / "logs" / SIM_LOG)
    if first is None or last is None:
        raise RuntimeError(f"no start or end in {out / 'logs' / SIM_LOG}")
    return {
        **m,
        "whole_s": whole,
        "to_first_step_s": first - started,
        "after_last_step_s": ended - last,
    }


def _skeleton_whole(domain: int, agents: int, steps: int, logs: Path) -> float:
    """Wall seconds of the bare lockstep skeleton's whole run (its processes started, the
    steps, all stopped)."""
    t0 = time.perf_counter()
    run_skeleton(domain, agents, steps, logs, timeout_s=60.0 + 2.0 * agents)
    return time.perf_counter() - t0


def _launch_row(
    what: str,
    m: dict[str, Any],
    target: str,
    met: bool | None,
    skel: float,
):
    rtf = m["sim_time_s"] / m["whole_s"]
    return Row(
        what,
        m["whole_s"],
        "s",
        target=target,
        met=met,
        anchor=f"{SKELETON}, whole run",
        anchor_value=skel,
        note=f"{rtf:.2f}× real time whole; loop {m['wall_time_s']:.2f} s "
        f"({m['sim_time_s'] / m['wall_time_s']:.2f}×); start to the first step "
        f"{m['to_first_step_s']:.2f} s; the run's save to the prompt "
        f"{m['after_last_step_s']:.2f} s",
        extra={
            k: float(m[k])
            for k in ("whole_s", "wall_time_s", "to_first_step_s", "after_last_step_s")
        },
    )


def run(quick: bool) -> list[Row]:
    run_s, launch_s = (2.0, 1.0) if quick else (30.0, 30.0)
    rows = []
    with tempfile.TemporaryDirectory(prefix="commands-") as tmp:
        root = Path(tmp)
        _compile(CONFIG)  # the kernels, and the note the launcher's precompile step reads
        if not quick:
            _compile(TEAM, "team.followers=15")
        with_report = time_run(run_s, root / "run", report=True, timeout_s=120.0)
        bare = time_run(run_s, root / "run-bare", report=False, timeout_s=120.0)
        rtf = with_report["sim_time_s"] / with_report["whole_s"]
        rows.append(
            Row(
                f"python -m cotransport_sim.run, default.yaml {run_s:g} s, with report: whole",
                with_report["whole_s"],
                "s",
                target="30 s in ≤ 3.0 s whole (≥ 10×)",
                met=None if quick else with_report["whole_s"] <= 3.0,
                anchor="its own step loop",
                anchor_value=with_report["wall_time_s"],
                note=f"{rtf:.1f}× real time whole; {bare['whole_s']:.2f} s with --no-report",
                extra={"no_report_whole_s": bare["whole_s"]},
            )
        )
        with claim_domain() as domain:
            steps = round(launch_s / CONTROL_PERIOD_S)
            m = time_launch(domain, launch_s, root / "launch")
            skel = _skeleton_whole(domain, 4, steps, root / "skeleton")
            rows.append(
                _launch_row(
                    f"python -m cotransport_sim.launch, default.yaml {launch_s:g} s, lockstep, "
                    "with report: whole",
                    m,
                    "30 s in ≤ 10 s whole; ≤ 2.5 s to the first step",
                    None if quick else m["whole_s"] <= 10.0 and m["to_first_step_s"] <= 2.5,
                    skel,
                )
            )
            if not quick:
                team = time_launch(
                    domain, 10.0, root / "team16", ("team.followers=15",), 300.0, config=TEAM
                )
                skel16 = _skeleton_whole(domain, 16, 1000, root / "skeleton16")
                rows.append(
                    _launch_row(
                        "launch, team of 16 (team.followers=15), 10 s, lockstep: whole",
                        team,
                        "≤ 18 s whole, loop ≥ 1×",
                        team["whole_s"] <= 18.0 and team["sim_time_s"] >= team["wall_time_s"],
                        skel16,
                    )
                )
                cache = root / "empty-numba-cache"
                cache.mkdir()
                cold = time_launch(
                    domain, 30.0, root / "cold", (), 600.0, {"NUMBA_CACHE_DIR": str(cache)}
                )
                rows.append(
                    _launch_row(
                        "launch on a fresh machine (empty numba cache), default.yaml 30 s: whole",
                        cold,
                        "≤ 30 s whole",
                        cold["whole_s"] <= 30.0,
                        skel,
                    )
                )
    return rows
