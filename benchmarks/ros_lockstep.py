"""ROS 2 lockstep speed: the real system (``cotransport_sim.launch``) against the bare lockstep
skeleton (:mod:`benchmarks.skeleton`, the same DDS fan-out with no world and no controller),
both run here, one after the other, in a ROS domain of this invocation's own.

Every DDS process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the claimed
``ROS_DOMAIN_ID`` (1..101, from the pid, held with the same lock files as the test sessions),
runs under a timeout and is stopped in a ``finally`` (SIGINT, then SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.common import Row

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "default.yaml"
DOMAIN_LOCK = "/tmp/cotransport-ros-domain-{}.lock"
SKELETON = "bare lockstep skeleton (same fan-out)"
LEAN_SKELETON = "lean skeleton (the real nodes' transport)"
CONTROL_PERIOD_S = 0.01
LAUNCH_STOP = ((6.0, signal.SIGTERM), (8.0, signal.SIGKILL))
"""After SIGINT: the launcher itself stops its nodes within 5 s."""
NODE_STOP = ((2.0, signal.SIGTERM), (3.0, signal.SIGKILL))


@contextlib.contextmanager
def claim_domain() -> Iterator[int]:
    """A ROS domain id in 1..101 for this invocation, starting from one derived from the pid,
    locked for as long as the context lasts."""
    first = os.getpid() % 101
    for i in range(101):
        d = 1 + (first + i) % 101
        fh = open(DOMAIN_LOCK.format(d), "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        try:
            yield d
        finally:
            fh.close()
        return
    raise RuntimeError("no free ROS domain id in 1..101")


def ros_env(domain: int) -> dict[str, str]:
    """The environment of every DDS process started here."""
    env = dict(os.environ)
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_DOMAIN_ID=str(domain),
        PYTHONUNBUFFERED="1",
        COTRANSPORT_PARENT_PID=str(os.getpid()),
    )
    return env


@dataclass
class _Proc:
    label: str
    popen: subprocess.Popen
    log: Path
    escalation: tuple[tuple[float, int], ...]

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


class _Group:
    """Processes started together and stopped together."""

    def __init__(self, env: dict[str, str], logs: Path) -> None:
        self.env = env
        self.logs = logs
        self.procs: list[_Proc] = []

    def start(
        self, label: str, args: list[str], escalation: tuple[tuple[float, int], ...] = NODE_STOP
    ) -> _Proc:
        self.logs.mkdir(parents=True, exist_ok=True)
        log = self.logs / f"{label}.log"
        with log.open("w") as fh:
            popen = subprocess.Popen(
                [sys.executable, *args],
                cwd=REPO,
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        p = _Proc(label, popen, log, escalation)
        self.procs.append(p)
        return p

    def stop(self) -> None:
        """SIGINT to every running process, then each one's SIGTERM and SIGKILL deadlines."""
        start = time.monotonic()
        sent = {id(p): -1 for p in self.procs}
        for p in self.procs:
            if p.popen.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.popen.send_signal(signal.SIGINT)
        while running := [p for p in self.procs if p.popen.poll() is None]:
            elapsed = time.monotonic() - start
            for p in running:
                for k, (at, sig) in enumerate(p.escalation):
                    if elapsed >= at and sent[id(p)] < k:
                        with contextlib.suppress(ProcessLookupError):
                            p.popen.send_signal(sig)
                        sent[id(p)] = k
            time.sleep(0.02)


def _wait(p: _Proc, timeout_s: float, what: str) -> int:
    try:
        return p.popen.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"{what}: no result within {timeout_s:.0f} s\n{p.tail()}") from None


def launch_lockstep(
    domain: int,
    duration_s: float,
    out: Path,
    logs: Path,
    *,
    overrides: tuple[str, ...] = (),
    report: bool = False,
    timeout_s: float = 60.0,
    config: Path = CONFIG,
    env: dict[str, str] | None = None,
) -> tuple[int, _Proc, float]:
    """``python -m cotransport_sim.launch`` in lockstep, quiet, in ``domain`` (``env`` added to
    its environment), its output logged under ``logs``: the exit code, the process and the
    command's whole wall time (s)."""
    group = _Group({**ros_env(domain), **(env or {})}, logs)
    args = ["-m", "cotransport_sim.launch", "--config", str(config), "--mode", "lockstep"]
    args += ["--duration", f"{duration_s:g}", "--out", str(out), "--domain-id", str(domain)]
    args += ["--quiet"] + ["--no-report"] * (not report)
    for kv in overrides:
        args += ["--set", kv]
    try:
        t0 = time.perf_counter()
        p = group.start("launch", args, LAUNCH_STOP)
        rc = _wait(p, timeout_s, "cotransport_sim.launch")
        return rc, p, time.perf_counter() - t0
    finally:
        group.stop()


def run_launch(
    domain: int,
    duration_s: float,
    out: Path,
    overrides: tuple[str, ...] = (),
    timeout_s: float = 60.0,
) -> dict[str, Any]:
    """One lockstep run of the real system; its ``metrics.json`` plus ``launch_wall_s`` (the
    launcher's whole wall time) and the derived ``rtf`` and ``per_step_ms`` of the loop."""
    rc, p, launch_wall = launch_lockstep(
        domain, duration_s, out, out / "bench-logs", overrides=overrides, timeout_s=timeout_s
    )
    metrics_file = out / "metrics.json"
    if rc != 0 or not metrics_file.exists():
        raise RuntimeError(f"cotransport_sim.launch exited with code {rc}\n{p.tail()}")
    m = json.loads(metrics_file.read_text())
    if m.get("status") == "aborted" or not m.get("steps") or not m.get("wall_time_s"):
        raise RuntimeError(f"cotransport_sim.launch: {m.get('status')}: {m.get('status_reason')}")
    m["launch_wall_s"] = launch_wall
    m["rtf"] = m["sim_time_s"] / m["wall_time_s"]
    m["per_step_ms"] = 1e3 * m["wall_time_s"] / m["steps"]
    return m


def run_skeleton(
    domain: int,
    agents: int,
    steps: int,
    logs: Path,
    lasers: int | None = None,
    beams: int = 360,
    timeout_s: float = 60.0,
    lean: bool = False,
) -> dict[str, Any]:
    """One skeleton run (``agents`` agent processes and the sim); the sim's JSON result. With
    ``lean`` its nodes have the real nodes' endpoints (``--lean``: LeanNode, LeanExecutor, the
    step's messages as CDR bytes)."""
    from benchmarks.skeleton import team  # rclpy only when a skeleton runs

    group = _Group(ros_env(domain), logs)
    flags = ["--lean"] * lean
    try:
        for name, laser in team(agents, lasers):
            args = ["-m", "benchmarks.skeleton", "agent", "--name", name, *(["--laser"] * laser)]
            group.start(name, [*args, *flags])
        args = ["-m", "benchmarks.skeleton", "sim", "--agents", str(agents), "--steps", str(steps)]
        args += flags
        args += ["--beams", str(beams), "--startup-timeout", f"{max(5.0, timeout_s - 10.0):g}"]
        if lasers is not None:
            args += ["--lasers", str(lasers)]
        sim = group.start("sim", args)
        rc = _wait(sim, timeout_s, "skeleton sim")
    finally:
        group.stop()
    lines = [ln for ln in sim.tail(5).splitlines() if ln.startswith("{")]
    result = json.loads(lines[-1]) if lines else {}
    if rc != 0 or "per_step_ms" not in result:
        raise RuntimeError(f"skeleton sim exited with code {rc}\n{sim.tail()}")
    return result


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the median ``per_step_ms`` (the upper middle of an even count)."""
    return sorted(runs, key=lambda r: r["per_step_ms"])[len(runs) // 2]


def run(quick: bool) -> list[Row]:
    """The real system on config/default.yaml in lockstep against the skeleton, same steps:
    rounds of (real, skeleton, lean skeleton) one after the other, so that a drift of the
    machine's speed touches all three alike; each row is the median round's run, each ratio
    the median of the rounds' ratios (quick: one round). The lean skeleton moves the same
    messages the way the real nodes do (LeanNode, LeanExecutor, CDR bytes) with the stand-in
    work: the transport floor of the real system's design on this machine."""
    duration = 3.0 if quick else 10.0
    rounds = 1 if quick else 5
    steps = round(duration / CONTROL_PERIOD_S)
    reals, skels, leans = [], [], []
    with claim_domain() as domain, tempfile.TemporaryDirectory(prefix="ros-lockstep-") as tmp:
        for k in range(rounds):
            out = Path(tmp) / f"round{k}"
            reals.append(
                run_launch(domain, duration, out / "launch", timeout_s=30.0 if quick else 90.0)
            )
            skels.append(
                run_skeleton(domain, 4, steps, out / "skeleton", timeout_s=20.0 if quick else 60.0)
            )
            leans.append(
                run_skeleton(
                    domain, 4, steps, out / "lean", timeout_s=20.0 if quick else 60.0, lean=True
                )
            )
    real, skel, lean = _median_run(reals), _median_run(skels), _median_run(leans)
    ratios = [r["per_step_ms"] / s["per_step_ms"] for r, s in zip(reals, skels, strict=True)]
    rounds_note = ", ".join(f"{x:.2f}" for x in ratios)
    rtfs = ", ".join(f"{r['rtf']:.2f}×" for r in reals)
    ratio = statistics.median(ratios)
    lean_ratio = statistics.median(
        [r["per_step_ms"] / x["per_step_ms"] for r, x in zip(reals, leans, strict=True)]
    )
    extra = {
        k: float(real[k])
        for k in ("sim_time_s", "wall_time_s", "steps", "launch_wall_s", "per_step_ms")
    }
    return [
        Row(
            "ROS lockstep default.yaml: loop real-time factor",
            real["rtf"],
            "×",
            target="≥ 3×",
            met=real["rtf"] >= 3.0,
            anchor=SKELETON,
            anchor_value=skel["rtf"],
            note=f"the median of {rounds} round(s) ({rtfs}); {real['sim_time_s']:g} s simulated "
            f"in a {real['wall_time_s']:.2f} s step loop; the whole launch (start-up, shutdown, "
            f"outputs) took {real['launch_wall_s']:.1f} s",
            extra={**extra, "rounds_rtf": [r["rtf"] for r in reals]},
        ),
        Row(
            "ROS lockstep: per step",
            real["per_step_ms"],
            "ms",
            target="≤ 1.2× skeleton",
            met=ratio <= 1.2,
            anchor=SKELETON,
            anchor_value=skel["per_step_ms"],
            note=f"{ratio:.2f}× the skeleton: the median of {rounds} round(s) of "
            f"{real['steps']} steps, each against the skeleton run after it ({rounds_note})"
            + f"; {lean_ratio:.2f}× the lean skeleton (the transport floor)",
            extra={"ratio": ratio, "lean_ratio": lean_ratio},
        ),
        Row(
            f"{SKELETON}: real-time factor",
            skel["rtf"],
            "×",
            note=f"4 agents, 3 lasers × {skel['beams']} beams, 100 µs work per step, "
            f"{skel['steps']} steps: {skel['per_step_ms']:.2f} ms per step "
            f"(median {skel['median_ms']:.2f}, p95 {skel['p95_ms']:.2f})",
            extra={k: float(skel[k]) for k in ("per_step_ms", "median_ms", "p95_ms", "wall_s")},
        ),
        Row(
            f"{LEAN_SKELETON}: per step",
            lean["per_step_ms"],
            "ms",
            anchor=SKELETON,
            anchor_value=skel["per_step_ms"],
            note="the real nodes' transport (LeanNode, LeanExecutor, CDR bytes), 100 µs work "
            f"per agent: {lean['per_step_ms'] / skel['per_step_ms']:.2f}× the skeleton's time, "
            f"{lean['rtf']:.2f}× real time",
            extra={k: float(lean[k]) for k in ("per_step_ms", "median_ms", "p95_ms", "rtf")},
        ),
    ]


def run_scaling(quick: bool) -> list[Row]:
    """Generated teams over ROS in lockstep (``--set team.followers=N`` on default.yaml): the
    loop's per-step cost for n = 2, 4, 8, 16 agents (quick: 2 and 4), each against the skeleton
    with the same n."""
    sizes = (2, 4) if quick else (2, 4, 8, 16)
    duration = 1.0 if quick else 2.0
    rows = []
    with claim_domain() as domain, tempfile.TemporaryDirectory(prefix="ros-scaling-") as tmp:
        for n in sizes:
            out = Path(tmp) / f"n{n}"
            real = run_launch(
                domain,
                duration,
                out / "launch",
                (f"team.followers={n - 1}",),
                timeout_s=60.0 + 10.0 * n,
            )
            skel = run_skeleton(
                domain, n, int(real["steps"]), out / "skeleton", timeout_s=30.0 + 4.0 * n
            )
            ms = real["per_step_ms"]
            rows.append(
                Row(
                    f"ROS lockstep team n={n}: per step",
                    ms,
                    "ms",
                    anchor=f"{SKELETON}, n={n}",
                    anchor_value=skel["per_step_ms"],
                    note=f"{ms / n:.2f} ms per agent per step; {ms / skel['per_step_ms']:.2f}× "
                    f"the skeleton; {n + 1} processes on {os.cpu_count()} cores; "
                    f"loop RTF {real['rtf']:.2f}",
                    extra={
                        "per_agent_ms": ms / n,
                        "rtf": real["rtf"],
                        "steps": float(real["steps"]),
                        "launch_wall_s": real["launch_wall_s"],
                        "skeleton_per_agent_ms": skel["per_step_ms"] / n,
                    },
                )
            )
    return rows
