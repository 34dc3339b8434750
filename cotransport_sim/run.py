"""In-process closed loop: the simulator core and every agent's controller in one process.

    python -m cotransport_sim.run --config config/default.yaml --out DIR [--duration S] [--seed N]
    python -m cotransport_sim.run --compile-only     # numba's cache, once per machine or image

Each controller receives only its own :class:`~cotransport_agent.observation.Observation`, built
from its own sensor reading passed through the same wire encodings the ROS system uses, so the
two shells hand controllers identical numbers. Exit code 0 when the run went through (whatever
its safety status), 2 for a bad configuration.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cotransport_agent.config import AgentConfig
from cotransport_agent.controller import (
    Controller,
    agent_kind,
    make_controller,
    warm_up,
    warm_up_kinds,
)
from cotransport_agent.heap import frozen
from cotransport_agent.observation import Observation, Twist2D
from cotransport_agent.scripted_operator import ScriptedOperator
from cotransport_agent.stop import exit_now
from cotransport_msgs_py.odom_wire import through_odometry
from cotransport_msgs_py.scan_wire import through_laser_scan
from cotransport_msgs_py.types import Wrench
from cotransport_sim.episode import Episode, warm_up_world
from cotransport_sim.oracle import CentralizedOracle
from cotransport_sim.progress import progress_bar
from cotransport_sim.recording import RunRecord, path_deviation, write_outputs
from cotransport_sim.safety import safety_failures, verdict
from cotransport_sim.scenario import (
    DEFAULT_CONFIG,
    ConfigError,
    Scenario,
    exit_config_error,
    load_scenario,
    warn_authority,
)
from cotransport_sim.world import SensorReading

ControllerFactory = Callable[[AgentConfig], Controller]


def observation_for(
    agent: str, reading: SensorReading, previous: Wrench | None, cmd_vel: Twist2D | None = None
) -> Observation:
    """What ``agent``'s controller is given: its own reading after the wire encodings, and for
    a leader driven by an operator, that operator's newest command (the field the ROS node
    fills from ``/<leader>/cmd_vel``)."""
    return Observation(
        agent=agent,
        stamp_ns=reading.stamp_ns,
        odom=through_odometry(reading.odom),
        scans=tuple(through_laser_scan(s) for s in reading.scans),
        previous=previous,
        cmd_vel=cmd_vel,
    )


def run_scenario(
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    seed: int | None = None,
    factory: ControllerFactory = make_controller,
    progress: str | bool | None = False,
    bag: str | Path | None = None,
    observer: Callable[[Episode], None] | None = None,
) -> RunRecord:
    """Run the closed loop for ``duration_s`` (default: the scenario's) and record it; with
    ``bag``, also write every topic the ROS system would carry into a new rosbag2 folder
    (:mod:`cotransport_sim.bag`; raises :class:`ConfigError` if it cannot). ``observer`` is
    called with the episode after each step (the live view); it must only read it."""
    episode = Episode(scenario, seed)
    duration = scenario.timing.duration_s if duration_s is None else duration_s
    recorder = _InProcessBag(episode, bag, duration) if bag is not None else None
    episode.on_rejection = lambda message: print(f"warning: {message}", file=sys.stderr)
    oracle = None
    if scenario.controller.kind == "centralized_oracle":
        oracle = CentralizedOracle(episode.scenario)
    configs = episode.scenario.agent_configs()
    controllers = {
        name: factory(cfg)
        for name, cfg in configs.items()
        if oracle is None or name not in oracle.followers
    }
    # the scripted operator stands in for the human at a cmd_vel leader's input, nowhere else
    operators = {
        n: ScriptedOperator(cfg.leader.cmd_vel_script)
        for n, cfg in configs.items()
        if cfg.takes_cmd_vel and n in controllers
    }
    previous: dict[str, Wrench | None] = dict.fromkeys(controllers)
    steps = round(duration * scenario.timing.control_hz)
    bar = progress_bar(steps, unit="step", desc="run", show=progress)
    t0 = time.perf_counter()
    with frozen():  # the start-up objects out of the collector's full passes (heap.py)
        try:
            for _ in range(steps):
                readings = episode.readings
                if recorder is not None:
                    recorder.step_start()
                wrenches = {}
                for n, c in controllers.items():
                    op = operators.get(n)
                    cmd_vel = op.command(readings[n].stamp_ns) if op is not None else None
                    cmd = c.step(observation_for(n, readings[n], previous[n], cmd_vel))
                    episode.note_diagnostics(n, readings[n].stamp_ns, cmd.diagnostics)
                    wrenches[n] = cmd.wrench
                    if recorder is not None:
                        recorder.command(n, cmd, readings[n].stamp_ns)
                if oracle is not None:
                    truth = episode.world.state()
                    answers = oracle.step(truth, episode.t_ns, readings, dict(wrenches))
                    for n, cmd in answers.items():
                        episode.note_diagnostics(n, episode.t_ns, cmd.diagnostics)
                        wrenches[n] = cmd.wrench
                episode.step(wrenches)
                if observer is not None:
                    observer(episode)
                previous = wrenches
                if episode.done:
                    break
                bar.update(1)
        except KeyboardInterrupt:
            episode.abort("interrupted")
        finally:
            bar.close()
            if recorder is not None:
                recorder.close()
    return episode.record(time.perf_counter() - t0)


_AGENT_DIR = Path(warm_up.__code__.co_filename).parent
_SIM_DIR = Path(__file__).parent


def _compiled_marker() -> Path:
    """Where :func:`precompile_kernels` notes what it compiled: beside numba's cache."""
    cache = os.environ.get("NUMBA_CACHE_DIR")
    root = Path(cache) if cache else _AGENT_DIR / "__pycache__"
    return root / "cotransport-kernels.json"


def _cache_present() -> bool:
    """Whether numba's cache holds kernels of both packages (it is per source directory, or
    under ``NUMBA_CACHE_DIR``)."""
    cache = os.environ.get("NUMBA_CACHE_DIR")
    if cache:
        return any(Path(cache).rglob("*.nbi"))
    return all(any((d / "__pycache__").glob("*.nbi")) for d in (_AGENT_DIR, _SIM_DIR))


def _sources_stamp() -> dict[str, Any]:
    """What numba's cached kernels depend on: numba, Python, the CPU that numba compiles for
    (its cache is keyed by it) and every module's source (numba recompiles a changed file)."""
    import numba
    from numba.core.registry import cpu_target

    files = sorted(f for d in (_AGENT_DIR, _SIM_DIR) for f in d.glob("*.py"))
    return {
        "numba": numba.__version__,
        "python": sys.version,
        "cpu": [str(x) for x in cpu_target.target_context.codegen().magic_tuple()],
        "sources": [[str(f), f.stat().st_mtime_ns, f.stat().st_size] for f in files],
    }


def _noted_kinds(stamp: dict[str, Any]) -> list[list[Any]]:
    """The kinds of agent noted as done for ``stamp``; none if the note is missing, for other
    sources, or not one (any content is read safely)."""
    try:
        noted = json.loads(_compiled_marker().read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(noted, dict) or {k: v for k, v in noted.items() if k != "kinds"} != stamp:
        return []
    kinds = noted.get("kinds")
    if not isinstance(kinds, list):
        return []
    return [k for k in kinds if isinstance(k, list) and len(k) == 3]


def _done_kinds(scenario: Scenario, force: bool) -> tuple[dict[str, Any], list[list[Any]]] | None:
    """``(stamp, kinds of agent already done)`` when :func:`precompile_kernels` has work for
    ``scenario`` (numba's cache lacks the kernels, or the note beside it is for other sources,
    another CPU or other kinds of agent; always with ``force``), else ``None``."""
    stamp = _sources_stamp()
    done = [] if force or not _cache_present() else _noted_kinds(stamp)
    if all(agent_kind(c) in done for c in scenario.agent_configs().values()):
        return None
    return stamp, done


def kernels_to_compile(scenario: Scenario) -> bool:
    """Whether :func:`precompile_kernels` has work for ``scenario``."""
    return _done_kinds(scenario, force=False) is not None


def precompile_kernels(scenario: Scenario, *, force: bool = False) -> float:
    """Compile, or load from numba's on-disk cache, the kernels that ``scenario``'s nodes use:
    two steps of its world and lasers, and :func:`~cotransport_agent.controller.warm_up` of
    each kind of agent (role, lasers or none, operator input) not done before. Returns the
    seconds it took.

    The launcher calls it before it starts the nodes. On a machine's first run compiling takes
    seconds; done here once, the nodes then load the cache, instead of each compiling the same
    kernels at once with the simulator's first lockstep steps waiting past their timeouts.
    A note beside the cache (the sources, numba and CPU it was done for, and the kinds of
    agent done) makes a call return at once when it has nothing new to do, unless ``force``."""
    t0 = time.perf_counter()
    plan = _done_kinds(scenario, force)
    if plan is None:
        return time.perf_counter() - t0
    stamp, done = plan
    warm_up_world(scenario)
    path_deviation(np.zeros((1, 2)), np.zeros((2, 2)))  # the outputs' metrics
    _note(stamp, warm_up_kinds(scenario.agent_configs().values(), done))
    return time.perf_counter() - t0


def _note(stamp: dict[str, Any], kinds: list[list[Any]]) -> None:
    """Write the note atomically, merged with what another launch noted meanwhile; with a
    read-only cache, nothing is noted (the next launch does the step again)."""
    marker = _compiled_marker()
    merged = kinds + [k for k in _noted_kinds(stamp) if k not in kinds]
    tmp = marker.with_name(f".{marker.name}.{os.getpid()}.tmp")
    with contextlib.suppress(OSError):
        marker.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps({**stamp, "kinds": merged}))
        os.replace(tmp, marker)
    tmp.unlink(missing_ok=True)


class _InProcessBag:
    """The in-process run's bag: the messages the ROS system would carry, step by step."""

    def __init__(self, episode: Episode, path: str | Path, duration_s: float) -> None:
        try:
            from cotransport_sim.bag import StepMessages, open_bag
        except ImportError as e:
            raise ConfigError(
                "--record", f"recording needs the ros and record extras ({e.name} is missing)"
            ) from None

        self.episode = episode
        self.messages = StepMessages(episode, duration_s)
        sc = episode.scenario
        self.bag = open_bag(path, "--record", sc.sim.mode, sc.sim.liveliness_lease_s)
        self.names = sc.agent_names()
        self.bag.write_tf(self.messages.static_transform_poses(), 0, static=True)
        if not episode.world.kinematic:
            self.bag.write_all([self.messages.obstacles()], 0)

    def step_start(self) -> None:
        self.bag.write_tf(self.messages.transform_poses(), self.episode.t_ns)
        self.bag.write_all(self.messages.step(self.names), self.episode.t_ns)

    def command(self, agent: str, cmd, stamp_ns: int) -> None:
        from cotransport_msgs_py.convert import diagnostics_to_msg
        from cotransport_msgs_py.step_cdr import WRENCH_STAMPED, Serialized, wrench_bytes
        from cotransport_msgs_py.topics import diagnostics_topic, wrench_topic

        w = cmd.wrench
        msg = Serialized(WRENCH_STAMPED, wrench_bytes(Wrench(w.fx, w.fy, w.mz, stamp_ns)))
        self.bag.write(wrench_topic(agent), msg, stamp_ns)
        diag = diagnostics_to_msg(agent, stamp_ns, cmd.summary_diagnostics())
        self.bag.write(diagnostics_topic(agent), diag, stamp_ns)

    def close(self) -> None:
        ep = self.episode
        self.bag.write_tf(self.messages.transform_poses(), ep.t_ns)
        self.bag.write_all([self.messages.truth(), self.messages.clock()], ep.t_ns)
        self.bag.close()


def default_out_dir(prefix: str = "") -> Path:
    """A new folder ``runs/<prefix><YYYYmmdd-HHMMSS>`` (``-2``, ``-3``... if that one exists)."""
    base = Path("runs") / (prefix + time.strftime("%Y%m%d-%H%M%S"))
    out, k = base, 1
    while out.exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``key.path=value`` pairs; values are parsed as YAML (numbers, lists, booleans...)."""
    import yaml

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(item, "an override is written key.path=value")
        out[key] = yaml.safe_load(value)
    return out


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options every runner shares (``run`` and ``launch``)."""
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="scenario YAML")
    p.add_argument("--out", default=None, help="output folder (default runs/<timestamp>)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set controller.follower.c1=3",
    )
    p.add_argument("--no-report", action="store_true", help="skip report.png")
    p.add_argument(
        "--progress",
        choices=("auto", "on", "off"),
        default="auto",
        help="a progress bar on standard error (auto: on a terminal)",
    )
    p.add_argument(
        "--record",
        default=None,
        metavar="DIR",
        help="also write a rosbag2 (MCAP) bag of every topic into DIR (a new folder)",
    )
    p.add_argument(
        "--video",
        default=None,
        metavar="FILE",
        help="also render the run to FILE (.gif, or .mp4 with ffmpeg) after it ends",
    )
    p.add_argument(
        "--video-fps", type=float, default=20.0, help="frames per simulated second (default 20)"
    )
    p.add_argument(
        "--view", action="store_true", help="serve a live Foxglove view (needs the view extra)"
    )
    p.add_argument(
        "--view-port", type=int, default=8765, help="port of --view on localhost (default 8765)"
    )
    p.add_argument(
        "--view-rate", type=float, default=20.0, help="--view frames per simulated second (20)"
    )


def scenario_from_args(args: argparse.Namespace, overrides: dict[str, Any] | None = None):
    """The validated scenario of :func:`add_run_arguments`' options (``--seed`` included) and
    the duration to run; raises :class:`ConfigError`."""
    if args.video is not None:
        from cotransport_sim.video import check_fps, check_video_path

        check_video_path(args.video)
        check_fps(args.video_fps)
    if args.view:
        from cotransport_sim.view import check_view_args

        check_view_args(args)
    values = {**parse_overrides(args.set), **(overrides or {})}
    if args.seed is not None:
        values["seed"] = args.seed
    scenario = load_scenario(args.config, values)
    warn_authority(scenario)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError("--duration", "must be a positive number of seconds")
    duration = scenario.timing.duration_s if args.duration is None else args.duration
    return scenario, duration


def write_video(rec: RunRecord, args: argparse.Namespace) -> None:
    """Render ``rec`` to ``--video`` (if given)."""
    if args.video is not None:
        from cotransport_sim.video import render_video

        render_video(rec, args.video, args.video_fps)


def paced(observer: Callable[[Episode], None], speed: float) -> Callable[[Episode], None]:
    """``observer``, then a wait until the wall clock has caught up with the simulated time
    divided by ``speed`` (0: no wait): an in-process run watched live runs at a pace a person
    can follow. The run itself is unchanged."""
    start = time.monotonic()

    def step(episode: Episode) -> None:
        observer(episode)
        if speed > 0:
            ahead = episode.t_ns * 1e-9 / speed - (time.monotonic() - start)
            if ahead > 0:
                time.sleep(ahead)

    return step


def summary(m: dict[str, Any], out: Path, mode: str = "") -> str:
    """The one line a run prints at the end: status, the verdict (barrier-safe,
    collision-free, or which rule broke), collisions, clearance, the barriers' time below zero
    and peak force."""
    how = f" ({mode})" if mode else ""
    failures = safety_failures(m)
    verdict_text = verdict(m)
    if failures and verdict_text != "unsafe":
        verdict_text += " (" + "; ".join(failures) + ")"
    elif failures:
        verdict_text = "unsafe (" + "; ".join(failures) + ")"
    return (
        f"{m['status']}: {m['sim_time_s']:.2f} s simulated in {m['wall_time_s']:.2f} s{how}, "
        f"{verdict_text}, collisions {m['collisions']}, "
        f"min clearance {m['min_clearance_m']:.3f} m, "
        f"h_d < 0 for {m['h_d_violation_s']:.2f} s, peak force {m['peak_force_n']:.1f} N -> {out}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cotransport_sim.run", description=__doc__.split("\n")[0]
    )
    add_run_arguments(p)
    p.add_argument(
        "--view-speed",
        type=float,
        default=1.0,
        help="with --view: simulated seconds per wall-clock second (default 1, so that it can "
        "be watched; 0: as fast as it runs)",
    )
    p.add_argument(
        "--compile-only",
        action="store_true",
        help="compile the scenario's numba kernels into their cache, and run nothing (an image "
        "build, or before the first launch on a machine)",
    )
    args = p.parse_args(argv)
    try:
        scenario, duration = scenario_from_args(args)
        if not (math.isfinite(args.view_speed) and args.view_speed >= 0):
            raise ConfigError("--view-speed", "must be a number >= 0")
    except ConfigError as e:
        exit_config_error(e)
    if args.compile_only:
        print(f"compiled the kernels in {precompile_kernels(scenario, force=True):.1f} s")
        return 0
    view = None
    try:
        if args.view:
            from cotransport_sim.view import open_view

            view = open_view(args, scenario, duration)
        observer = paced(view.publish, args.view_speed) if view is not None else None
        rec = run_scenario(
            scenario,
            duration_s=duration,
            progress=args.progress,
            bag=args.record,
            observer=observer,
        )
    except ConfigError as e:
        exit_config_error(e)
    finally:
        if view is not None:
            view.close()
    out = Path(args.out) if args.out else default_out_dir()
    metrics = write_outputs(rec, out, report=not args.no_report)
    write_video(rec, args)
    print(summary(metrics, out))
    return 0


def cli() -> None:
    """The command: :func:`main`, then exit with its code, without the interpreter's teardown
    (:func:`~cotransport_agent.stop.exit_now`)."""
    exit_now(main())


if __name__ == "__main__":
    cli()
