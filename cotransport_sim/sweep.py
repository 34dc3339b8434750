"""Parameter sweeps: every grid point of config values times every seed, one run each.

Each run is in-process (:func:`cotransport_sim.run.run_scenario` then
:func:`cotransport_sim.recording.compute_metrics`), on local worker processes or a Dask cluster.

    python -m cotransport_sim.sweep --grid controller.follower.c1=2,4,8 --seeds 3 --out DIR

``DIR/results.csv`` has one row per run, ``DIR/runs/<id>/metrics.json`` each run's metrics,
``DIR/sweep.json`` the sweep's spec and ``DIR/*.png`` the plots. Rerunning the same command
runs only the runs that are missing. Exit code 0 when the sweep went through (whatever its runs'
safety), 2 for bad input (one line ``sweep error: ...`` or ``config error: ...``), 130 after
Ctrl-C, 1 when the Dask cluster is lost mid-sweep.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import importlib
import io
import itertools
import json
import math
import multiprocessing
import os
import re
import signal
import sys
import threading
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from cotransport_sim.progress import progress_bar
from cotransport_sim.safety import is_collision_free, safety_failures
from cotransport_sim.scenario import (
    DEFAULT_CONFIG,
    ConfigError,
    Scenario,
    exit_config_error,
    load_scenario,
)

if TYPE_CHECKING:
    from cotransport_agent.config import AgentConfig
    from cotransport_agent.controller import Controller
    from cotransport_sim.recording import RunRecord

    ControllerFactory = Callable[[AgentConfig], Controller]
    FactorySpec = str | ControllerFactory | None
    """``package.module:function``, a picklable callable, or ``None`` (built-in controllers)."""

_WORKER_MODULES = ("cotransport_sim.run", "cotransport_sim.recording")
"""Imported by a worker (and preloaded by the forkserver), not by the planning layer."""

MAX_SEEDS = 100_000
SEED_LIMIT = 2**63
CONNECT_TIMEOUT_S = 5.0
SPEC_VERSION = 1
FIXED_COLUMNS = ("run_id", "seed", "status", "safe", "collision_free", "failures", "error")
"""results.csv starts with ``run_id``, then one column per axis, then the rest of these:
``safe`` is the barrier-safe verdict, ``collision_free`` the weaker one beside it
(:mod:`cotransport_sim.safety`)."""

_NUMBER = re.compile(r"[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?")
_SLUG_CHARS = re.compile(r"[^A-Za-z0-9.+-]+")


class SweepError(ValueError):
    """Bad sweep input; ``str()`` is ``<what>: <rule>``."""

    def __init__(self, what: str, rule: str) -> None:
        super().__init__(f"{what}: {rule}")
        self.what = what
        self.rule = rule


class ClusterLost(SweepError):
    """The Dask cluster went away mid-sweep; the finished runs are saved."""


class SweepInterrupted(Exception):
    """Ctrl-C stopped the sweep; the finished runs are saved and results.csv holds them."""

    def __init__(self, out: Path, finished: int, total: int, ran: int) -> None:
        super().__init__(f"{finished} of {total} runs finished ({ran} in this session)")
        self.out = out
        self.finished = finished
        self.total = total
        self.ran = ran


# -- planning (pure) ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Axis:
    """One swept config key and its values, in order."""

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Job:
    """One run: its grid overrides (in axis order) and its seed."""

    id: str
    overrides: tuple[tuple[str, Any], ...]
    seed: int

    @property
    def point(self) -> dict[str, Any]:
        return dict(self.overrides)


def canonical(x: Any) -> str:
    """A stable JSON text of ``x`` (keys sorted; ``2`` and ``2.0`` stay different)."""
    return json.dumps(x, sort_keys=True, separators=(",", ":"), default=str)


def parse_seeds(spec: str) -> tuple[int, ...]:
    """``N`` (seeds 1..N) or a comma list of seeds and ranges ``a-b``: ``3,5,7-9``."""
    text = spec.strip()
    what = f"--seeds {spec}" if spec else "--seeds"
    if not text:
        raise SweepError(what, "give a count N or a list such as 3,5,7-9")
    if "," not in text and "-" not in text:
        if not text.isdigit():
            raise SweepError(what, "a seed count must be a positive integer")
        n = int(text)
        if not 1 <= n <= MAX_SEEDS:
            raise SweepError(what, f"a seed count must be between 1 and {MAX_SEEDS}")
        return tuple(range(1, n + 1))
    seeds: list[int] = []
    seen: set[int] = set()
    for item in text.split(","):
        item = item.strip()
        lo_text, dash, hi_text = item.partition("-")
        lo_text, hi_text = lo_text.strip(), hi_text.strip()
        if not lo_text.isdigit() or (dash and not hi_text.isdigit()):
            raise SweepError(what, f"{item!r} is not a seed (>= 0) or a range a-b")
        lo = int(lo_text)
        hi = int(hi_text) if dash else lo
        if hi < lo:
            raise SweepError(what, f"range {item} is empty (write low-high)")
        if hi >= SEED_LIMIT:
            raise SweepError(what, f"seeds must be below 2**63 ({item})")
        if len(seeds) + hi - lo + 1 > MAX_SEEDS:
            raise SweepError(what, f"at most {MAX_SEEDS} seeds")
        for s in range(lo, hi + 1):
            if s in seen:
                raise SweepError(what, f"seed {s} is given twice")
            seen.add(s)
            seeds.append(s)
    return tuple(seeds)


def parse_value(text: str) -> Any:
    """A YAML value; number-like text YAML leaves as a string (``1e-3``) becomes a float."""
    value = yaml.safe_load(text)
    if isinstance(value, str) and _NUMBER.fullmatch(text.strip()):
        return float(text)
    return value


def split_values(text: str) -> list[str]:
    """Split at commas outside brackets, braces and quotes: ``1,[2,3],'a,b'`` -> 3 items."""
    items, buf, depth, quote = [], [], 0, ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise ValueError("unbalanced brackets")
        elif ch == "," and depth == 0:
            items.append("".join(buf))
            buf = []
            continue
        buf.append(ch)
    if depth or quote:
        raise ValueError("unbalanced brackets or quotes")
    items.append("".join(buf))
    return items


def key_parts(key: str) -> tuple[str, ...]:
    """``a.b[2].c`` and ``a.b.2.c`` -> ``("a", "b", "2", "c")``."""
    return tuple(t for t in key.replace("]", "").replace("[", ".").split(".") if t)


def _check_key(option: str, key: str) -> None:
    if not key_parts(key) or any(ch.isspace() for ch in key):
        raise SweepError(option, "write it as KEY=VALUE with a dotted key path")
    if key_parts(key) == ("seed",):
        raise SweepError(option, "the seed is swept with --seeds")


def parse_axis(item: str) -> Axis:
    """``KEY=V1,V2,...``; each value a YAML value (lists in brackets: ``k=[1,2],[3,4]``)."""
    option = f"--grid {item}"
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep:
        raise SweepError(option, "write it as KEY=V1,V2,...")
    _check_key(option, key)
    if not text.strip():
        raise SweepError(option, "an axis needs at least one value")
    try:
        parts = split_values(text)
    except ValueError as e:
        raise SweepError(option, str(e)) from None
    values, seen = [], set()
    for part in parts:
        if not part.strip():
            raise SweepError(option, "empty value (two commas in a row, or a trailing comma)")
        try:
            value = parse_value(part)
        except yaml.YAMLError:
            raise SweepError(option, f"{part.strip()!r} is not a valid YAML value") from None
        c = canonical(value)
        if c in seen:
            raise SweepError(option, f"value {part.strip()} is given twice")
        seen.add(c)
        values.append(value)
    return Axis(key, tuple(values))


def parse_grid(items: Sequence[str]) -> tuple[Axis, ...]:
    """Every ``--grid`` option, in order; a key may be swept once."""
    return as_axes([parse_axis(item) for item in items])


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """Every ``--set KEY=VALUE`` (a YAML value, commas included); a later one wins."""
    out: dict[str, Any] = {}
    for item in items:
        option = f"--set {item}"
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise SweepError(option, "write it as KEY=VALUE")
        _check_key(option, key)
        try:
            out[key] = parse_value(text)
        except yaml.YAMLError:
            raise SweepError(option, f"{text.strip()!r} is not a valid YAML value") from None
    return out


def as_axes(grid: Sequence[Axis] | Mapping[str, Sequence[Any]]) -> tuple[Axis, ...]:
    """Axes from a mapping ``key -> values`` (or axes as they are); each non-empty, keys unique."""
    if isinstance(grid, Mapping):
        grid = [Axis(k, tuple(v)) for k, v in grid.items()]
    axes: list[Axis] = []
    for axis in grid:
        if not axis.values:
            raise SweepError(f"--grid {axis.key}=", "an axis needs at least one value")
        if any(key_parts(a.key) == key_parts(axis.key) for a in axes):
            raise SweepError(f"--grid {axis.key}", "this key is swept twice")
        axes.append(axis)
    return tuple(axes)


def check_seeds(seeds: Sequence[int] | None, default: int) -> tuple[int, ...]:
    """The seeds to run (``None``: ``default``, the scenario's); distinct, in [0, 2**63)."""
    out = (default,) if seeds is None else tuple(int(s) for s in seeds)
    if not out or len(set(out)) < len(out) or any(not 0 <= s < SEED_LIMIT for s in out):
        raise SweepError("--seeds", "give distinct seeds in [0, 2**63)")
    return out


def check_keys(axes: Sequence[Axis], sets: Mapping[str, Any]) -> None:
    """A key is either swept or fixed, not both; the seed is neither."""
    for key in [a.key for a in axes]:
        _check_key(f"--grid {key}", key)
    for key in sets:
        _check_key(f"--set {key}", key)
    for axis in axes:
        for key in sets:
            if key_parts(key) == key_parts(axis.key):
                raise SweepError(f"--set {key}", "this key is also swept with --grid")


def grid_points(axes: Sequence[Axis]) -> list[tuple[tuple[str, Any], ...]]:
    """The cartesian product of the axes (the first axis varies slowest); ``[()]`` if none."""
    return [
        tuple(zip((a.key for a in axes), values, strict=True))
        for values in itertools.product(*(a.values for a in axes))
    ]


def _slug_value(value: Any) -> str:
    text = value if isinstance(value, str) else canonical(value)
    return _SLUG_CHARS.sub("-", text).strip("-") or "_"


def job_id(overrides: Sequence[tuple[str, Any]], seed: int) -> str:
    """A readable slug (last key part = value, seed) and a hash of the exact overrides."""
    point = "_".join(f"{key_parts(k)[-1]}={_slug_value(v)}" for k, v in overrides)
    point = point[:48].rstrip("_-=")
    slug = f"{point}_s{seed}" if point else f"s{seed}"
    exact = canonical({"overrides": [[k, v] for k, v in overrides], "seed": seed})
    digest = hashlib.sha256(exact.encode()).hexdigest()[:10]
    return f"{slug}-{digest}"


def plan_jobs(axes: Sequence[Axis], seeds: Sequence[int]) -> list[Job]:
    """Every (grid point, seed), grid order then seeds."""
    return [Job(job_id(point, seed), point, seed) for point in grid_points(axes) for seed in seeds]


# -- one run (worker side) ------------------------------------------------------------------------
@dataclass(frozen=True)
class Task:
    """What a worker needs for one run: the validated scenario of the job's grid point."""

    job: Job
    scenario: Scenario
    duration_s: float | None
    factory: FactorySpec = None
    keep_trajectory: bool = False


@dataclass
class Outcome:
    """A run's metrics (and record, with ``--keep-trajectories``) or its error."""

    metrics: dict[str, Any] | None = None
    error: str | None = None
    detail: str = ""
    record: RunRecord | None = None


def load_factory(spec: FactorySpec) -> ControllerFactory:
    """``package.module:function`` (or a callable, or ``None``) -> the controller factory."""
    if spec is None or spec == "":
        from cotransport_agent.controller import make_controller

        return make_controller
    if callable(spec):
        return spec
    module, sep, attr = spec.partition(":")
    if not sep or not module or not attr:
        raise SweepError(f"factory {spec}", "write it as package.module:function")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise SweepError(f"factory {spec}", f"cannot load it ({e})") from None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def execute(task: Task) -> Outcome:
    """Run one job; whatever it raises becomes an error outcome."""
    from cotransport_sim.recording import compute_metrics
    from cotransport_sim.run import run_scenario

    try:
        record = run_scenario(
            task.scenario,
            duration_s=task.duration_s,
            seed=task.job.seed,
            factory=load_factory(task.factory),
        )
        metrics = compute_metrics(record)
    except (Exception, SystemExit) as e:
        return Outcome(error=_one_line(f"{type(e).__name__}: {e}"), detail=traceback.format_exc())
    return Outcome(metrics=metrics, record=record if task.keep_trajectory else None)


def _crash_outcome(how: str) -> Outcome:
    return Outcome(error=f"worker process died ({how})")


# -- runners --------------------------------------------------------------------------------------
Deliver = Callable[[Task, Outcome], None]


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _mp_context() -> multiprocessing.context.BaseContext:
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([*_WORKER_MODULES, __name__])
        return ctx
    return multiprocessing.get_context("spawn")


def _exit_text(codes: Sequence[int | None]) -> str:
    for code in codes:
        if code is not None and code < 0:
            try:
                return f"killed by {signal.Signals(-code).name}"
            except ValueError:
                return f"killed by signal {-code}"
        if code:
            return f"exit code {code}"
    return "it ended abruptly"


def _terminate(pool: ProcessPoolExecutor) -> None:
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()


def _pool_batch(pending: deque[Task], workers: int, deliver: Deliver, isolated: bool) -> list[Task]:
    """Run ``pending`` on a fresh pool; if a worker dies, return the tasks that were in flight
    (``isolated``: one worker, so the one in flight is the culprit and gets an error row)."""
    pool = ProcessPoolExecutor(workers, mp_context=_mp_context(), initializer=_init_worker)
    running: dict[Future[Outcome], Task] = {}
    procs: list[Any] = []
    suspects: list[Task] = []
    broken = False
    try:
        while pending or running:
            while pending and len(running) < workers and not broken:
                task = pending.popleft()
                try:
                    running[pool.submit(execute, task)] = task
                except BrokenProcessPool:
                    pending.appendleft(task)
                    broken = True
                if isolated and not procs:
                    procs = list((getattr(pool, "_processes", None) or {}).values())
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                task = running.pop(fut)
                try:
                    outcome = fut.result()
                except BrokenProcessPool:
                    suspects.append(task)
                    broken = True
                    continue
                except Exception as e:
                    outcome = Outcome(error=_one_line(f"{type(e).__name__}: {e}"))
                deliver(task, outcome)
            if broken:
                wait(running)
                for fut, task in running.items():
                    if fut.exception() is None:
                        deliver(task, fut.result())
                    else:
                        suspects.append(task)
                running.clear()
                break
    except BaseException:
        _terminate(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    if isolated:
        for task in suspects:
            deliver(task, _crash_outcome(_exit_text([p.exitcode for p in procs])))
        return []
    return suspects


def run_local(tasks: Sequence[Task], workers: int, deliver: Deliver) -> None:
    """Run ``tasks`` on ``workers`` local processes; a dying worker costs only its own run
    (the runs in flight when a worker dies are rerun one by one to find which one it was)."""
    pending = deque(tasks)
    while pending:
        for task in _pool_batch(pending, workers, deliver, isolated=False):
            _pool_batch(deque([task]), 1, deliver, isolated=True)


def connect(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address``; raises :class:`SweepError`."""
    what = f"--scheduler {address}"
    try:
        from distributed import Client
    except ImportError:
        raise SweepError(what, 'needs dask distributed: pip install -e ".[cluster]"') from None
    try:
        return Client(address, timeout=timeout_s, set_as_default=False)
    except Exception as e:
        raise SweepError(
            what, f"cannot connect ({_one_line(str(e)) or type(e).__name__})"
        ) from None


def run_dask(client: Any, tasks: Sequence[Task], deliver: Deliver) -> None:
    """Submit every task to the cluster and deliver the outcomes as they complete."""
    from distributed import KilledWorker, as_completed

    token = uuid.uuid4().hex[:8]
    futures = {
        client.submit(execute, t, key=f"cotransport-sweep-{t.job.id}-{token}", pure=False): t
        for t in tasks
    }
    try:
        for fut in as_completed(futures, loop=client.loop):
            task = futures[fut]
            try:
                outcome = fut.result()
            except KilledWorker as e:
                outcome = _crash_outcome(_one_line(str(e)))
            except Exception as e:
                raise ClusterLost(
                    f"--scheduler {client.scheduler.address}",
                    f"lost the cluster ({_one_line(str(e)) or type(e).__name__})",
                ) from None
            deliver(task, outcome)
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(list(futures))
        raise


# -- files ----------------------------------------------------------------------------------------
def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _write_text(path: Path, text: str) -> None:
    _atomic_write(path, lambda p: p.write_text(text))


def run_dir(out: Path, job: Job) -> Path:
    return out / "runs" / job.id


def load_run(out: Path, job: Job) -> tuple[dict[str, Any] | None, str | None] | None:
    """``(metrics, None)``, ``(None, error)`` or ``None`` if the run has not finished."""
    d = run_dir(out, job)
    for name in ("metrics.json", "error.json"):
        try:
            data = json.loads((d / name).read_text())
        except (OSError, ValueError):
            continue
        if name == "metrics.json" and isinstance(data, dict):
            return data, None
        if isinstance(data, dict) and isinstance(data.get("error"), str):
            return None, data["error"]
    return None


def needs_run(out: Path, job: Job, retry_errors: bool = False) -> bool:
    """No result yet (or an error, with ``retry_errors``)."""
    found = load_run(out, job)
    return found is None or (retry_errors and found[0] is None)


def save_outcome(out: Path, task: Task, outcome: Outcome) -> None:
    """Write a run's files; its metrics.json (or error.json) is written last, atomically."""
    from cotransport_sim.recording import write_metrics, write_trajectory

    d = run_dir(out, task.job)
    d.mkdir(parents=True, exist_ok=True)
    if outcome.metrics is None:
        info = {
            "id": task.job.id,
            "overrides": task.job.point,
            "seed": task.job.seed,
            "error": outcome.error or "unknown error",
            "traceback": outcome.detail,
        }
        _write_text(d / "error.json", json.dumps(info, indent=2, default=str) + "\n")
        return
    if outcome.record is not None:
        _atomic_write(d / "trajectory.csv", lambda p: write_trajectory(outcome.record, p))
    _atomic_write(d / "metrics.json", lambda p: write_metrics(outcome.metrics, p))
    with contextlib.suppress(FileNotFoundError):
        (d / "error.json").unlink()


def spec_of(
    config: Path,
    axes: Sequence[Axis],
    sets: Mapping[str, Any],
    duration_s: float | None,
    seeds: Sequence[int],
    scenarios: Sequence[Scenario],
) -> dict[str, Any]:
    """The sweep.json content: what identifies a sweep, and its seeds so far."""
    digest = hashlib.sha256()
    for sc in scenarios:
        digest.update(sc.model_dump_json().encode())
    return {
        "version": SPEC_VERSION,
        "config": str(config.resolve()),
        "scenarios_sha256": digest.hexdigest(),
        "grid": [{"key": a.key, "values": list(a.values)} for a in axes],
        "set": dict(sets),
        "duration_s": duration_s,
        "seeds": list(seeds),
    }


_IDENTITY = (
    ("grid", "grid"),
    ("set", "--set values"),
    ("duration_s", "duration"),
    ("version", "format version"),
    ("scenarios_sha256", "config (the scenarios it gives)"),
)


def check_out_dir(out: Path, spec: dict[str, Any]) -> list[int]:
    """The seeds a previous sweep in ``out`` ran; raises if ``out`` holds another sweep."""
    what = f"--out {out}"
    if out.exists() and not out.is_dir():
        raise SweepError(what, "is not a folder")
    path = out / "sweep.json"
    if not path.exists():
        if out.exists() and any(out.iterdir()):
            raise SweepError(what, "is not empty and holds no sweep.json: use a new folder")
        return []
    try:
        old = json.loads(path.read_text())
        old_seeds = [int(s) for s in old["seeds"]]
    except (OSError, ValueError, KeyError, TypeError):
        raise SweepError(what, "its sweep.json is unreadable") from None
    for key, name in _IDENTITY:
        if canonical(old.get(key)) != canonical(spec[key]):
            raise SweepError(
                what,
                f"holds a sweep with a different {name}: rerun it as it was or use a new --out",
            )
    return old_seeds


# -- results --------------------------------------------------------------------------------------
def is_wall_clock(column: str) -> bool:
    """Fields that differ between runs of the same config (kept in metrics.json only)."""
    last = column.rsplit(".", 1)[-1]
    return last == "wall_time_s" or "step_time_s" in last


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings -> dotted keys: ``agents.follower_1.peak_force_n``."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def result_row(job: Job, metrics: Mapping[str, Any] | None, error: str | None) -> dict[str, Any]:
    """One results.csv row (typed values): id, axis values, seed, verdict, flat metrics."""
    m: Mapping[str, Any] = metrics if metrics is not None else {"status": "error"}
    row: dict[str, Any] = {"run_id": job.id, **job.point, "seed": job.seed}
    row["status"] = m.get("status")
    row["safe"] = not safety_failures(m) if error is None else False
    row["collision_free"] = is_collision_free(m) if error is None else False
    row["failures"] = "; ".join(safety_failures(m))
    row["error"] = error or ""
    for k, v in flatten(metrics or {}).items():
        if k not in row and not is_wall_clock(k):
            row[k] = v
    return row


def collect_rows(out: Path, jobs: Sequence[Job]) -> list[dict[str, Any]]:
    """The rows of every finished run among ``jobs``, in their order."""
    rows = []
    for job in jobs:
        found = load_run(out, job)
        if found is not None:
            rows.append(result_row(job, *found))
    return rows


def cell(value: Any) -> str:
    """A CSV cell: exact float repr, empty for None, JSON for lists and mappings."""
    if value is None:
        return ""
    if isinstance(value, bool | int | str):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return canonical(value)


def results_csv(rows: Sequence[Mapping[str, Any]], axes: Sequence[Axis]) -> str:
    """results.csv text: fixed columns, then every other column in order of appearance."""
    columns = ["run_id", *(a.key for a in axes), *FIXED_COLUMNS[1:]]
    for row in rows:
        columns += [k for k in row if k not in columns]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([cell(row.get(c)) for c in columns])
    return buf.getvalue()


# -- the sweep ------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: ``rows`` are results.csv's rows (typed values)."""

    out: Path
    axes: tuple[Axis, ...]
    rows: list[dict[str, Any]]
    ran: int
    plots: list[Path] = field(default_factory=list)

    @property
    def safe(self) -> int:
        return sum(bool(r["safe"]) for r in self.rows)

    @property
    def errors(self) -> int:
        return sum(r["status"] == "error" for r in self.rows)

    def summary(self) -> str:
        return (
            f"sweep: {len(self.rows)} runs ({self.ran} run now), {self.safe} safe, "
            f"{self.errors} errors -> {self.out}"
        )


def default_jobs() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def validate_points(
    config: Path, axes: Sequence[Axis], sets: Mapping[str, Any]
) -> dict[str, Scenario]:
    """Every grid point's validated scenario, keyed by the point's canonical text (each
    distinct authority warning, :meth:`Scenario.authority_warnings`, printed once)."""
    scenarios = {}
    warned: set[str] = set()
    for point in grid_points(axes):
        try:
            scenarios[canonical(point)] = sc = load_scenario(config, {**sets, **dict(point)})
            for line in sc.authority_warnings():
                if line not in warned:
                    warned.add(line)
                    print(f"warning: {line}", file=sys.stderr)
        except ConfigError as e:
            if not point:
                raise
            where = ", ".join(f"{k}={cell(v)}" for k, v in point)
            raise ConfigError(e.path, f"{e.rule} (grid point {where})") from None
    return scenarios


@contextlib.contextmanager
def _no_interrupts() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextlib.contextmanager
def _deferred_interrupts() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[Any] = []
    old = signal.signal(signal.SIGINT, lambda *args: caught.append(args))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if caught and callable(old):
            old(*caught[0])


def _progress(total: int, enabled: bool | None) -> Any:
    show = "auto" if enabled is None else enabled
    return progress_bar(total, unit="run", desc="sweep", show=show)


def run_sweep(
    config: str | Path = DEFAULT_CONFIG,
    *,
    out: str | Path,
    grid: Sequence[Axis] | Mapping[str, Sequence[Any]] = (),
    sets: Mapping[str, Any] | None = None,
    seeds: Sequence[int] | None = None,
    duration_s: float | None = None,
    jobs: int | None = None,
    scheduler: str | Any | None = None,
    keep_trajectories: bool = False,
    retry_errors: bool = False,
    plots: bool = True,
    factory: FactorySpec = None,
    on_run: Callable[[Job, Outcome], None] | None = None,
    progress: bool | None = False,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> SweepResult:
    """Run every (grid point, seed) not yet finished in ``out`` and rebuild results.csv and the
    plots. ``scheduler``: a Dask address or ``distributed.Client`` (default: ``jobs`` local
    processes). ``factory``: the controllers (``package.module:function``; a test hook).
    ``on_run(job, outcome)`` is called after each run is saved. Bad input raises
    :class:`SweepError` or :class:`ConfigError` before anything runs; Ctrl-C raises
    :class:`SweepInterrupted` with the finished runs saved."""
    config, out = Path(config), Path(out)
    axes = as_axes(grid)
    sets = dict(sets or {})
    check_keys(axes, sets)
    if duration_s is not None and not (duration_s > 0 and math.isfinite(duration_s)):
        raise ConfigError("--duration", "must be a positive number of seconds")
    if jobs is not None and jobs < 1:
        raise SweepError(f"--jobs {jobs}", "must be at least 1")
    scenarios = validate_points(config, axes, sets)
    seeds = check_seeds(seeds, next(iter(scenarios.values())).seed)
    load_factory(factory)
    spec = spec_of(config, axes, sets, duration_s, seeds, list(scenarios.values()))
    old_seeds = check_out_dir(out, spec)
    spec["seeds"] = old_seeds + [s for s in seeds if s not in old_seeds]
    plan = plan_jobs(axes, spec["seeds"])
    todo = [job for job in plan if job.seed in seeds and needs_run(out, job, retry_errors)]

    client, own_client = None, False
    if todo and scheduler is not None:
        if isinstance(scheduler, str):
            client, own_client = connect(scheduler, connect_timeout_s), True
        else:
            client = scheduler
    ran = 0
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
        _write_text(out / "sweep.json", json.dumps(spec, indent=2, default=str) + "\n")
        tasks = [
            Task(job, scenarios[canonical(job.overrides)], duration_s, factory, keep_trajectories)
            for job in todo
        ]
        with _progress(len(tasks), progress) as bar:
            errors = unsafe = 0

            def deliver(task: Task, outcome: Outcome) -> None:
                nonlocal ran, errors, unsafe
                with _deferred_interrupts():
                    save_outcome(out, task, outcome)
                    ran += 1
                errors += outcome.metrics is None
                unsafe += outcome.metrics is not None and bool(safety_failures(outcome.metrics))
                bar.set_postfix(unsafe=unsafe, errors=errors, refresh=False)
                bar.update(1)
                if on_run is not None:
                    on_run(task.job, outcome)

            if tasks and client is not None:
                run_dask(client, tasks, deliver)
            elif tasks:
                run_local(tasks, min(jobs or default_jobs(), len(tasks)), deliver)
    except (KeyboardInterrupt, ClusterLost) as e:
        with _no_interrupts():
            rows = collect_rows(out, plan)
            _write_text(out / "results.csv", results_csv(rows, axes))
        if isinstance(e, ClusterLost):
            raise
        raise SweepInterrupted(out, len(rows), len(plan), ran) from None
    finally:
        if own_client:
            with contextlib.suppress(Exception):
                client.close()
    rows = collect_rows(out, plan)
    _write_text(out / "results.csv", results_csv(rows, axes))
    result = SweepResult(out, axes, rows, ran)
    if plots:
        from cotransport_sim.sweep_plots import plot_sweep

        result.plots = plot_sweep(rows, axes, out)
    return result


# -- command line ---------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"sweep error: {_one_line(message)}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m cotransport_sim.sweep", description=__doc__.split("\n")[0])
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="scenario YAML")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a swept axis (repeatable); values are YAML, lists in brackets",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="a fixed override"
    )
    p.add_argument(
        "--seeds",
        default=None,
        help="a count N (seeds 1..N) or a list: 3,5,7-9 (default: the scenario's seed)",
    )
    p.add_argument("--duration", type=float, default=None, help="simulated seconds per run")
    p.add_argument("--jobs", type=int, default=None, help="local worker processes (default: cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a Dask scheduler")
    p.add_argument("--out", default=None, help="output folder (default runs/sweep-<timestamp>)")
    p.add_argument("--keep-trajectories", action="store_true", help="write each trajectory.csv")
    p.add_argument("--retry-errors", action="store_true", help="rerun the runs that raised")
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    return p


def main(argv: list[str] | None = None) -> int:
    from cotransport_sim.run import default_out_dir

    args = build_parser().parse_args(argv)
    try:
        seeds = None if args.seeds is None else parse_seeds(args.seeds)
        result = run_sweep(
            args.config,
            out=Path(args.out) if args.out else default_out_dir("sweep-"),
            grid=parse_grid(args.grid),
            sets=parse_sets(args.set),
            seeds=seeds,
            duration_s=args.duration,
            jobs=args.jobs,
            scheduler=args.scheduler,
            keep_trajectories=args.keep_trajectories,
            retry_errors=args.retry_errors,
            plots=not args.no_plots,
            progress=None,
        )
    except ConfigError as e:
        exit_config_error(e)
    except SweepError as e:
        print(f"sweep error: {e}", file=sys.stderr)
        return 1 if isinstance(e, ClusterLost) else 2
    except SweepInterrupted as e:
        print(
            f"sweep interrupted: {e}; rerun the same command to resume -> {e.out}", file=sys.stderr
        )
        return 130
    except KeyboardInterrupt:
        print("sweep interrupted: rerun the same command to resume", file=sys.stderr)
        return 130
    print(result.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
