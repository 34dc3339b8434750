"""In-process closed loop: the simulator core and every agent's controller in one process.

    python -m cotransport_sim.run --config config/default.yaml --out DIR [--duration S] [--seed N]

Each controller receives only its own :class:`~cotransport_agent.observation.Observation`, built
from its own sensor reading passed through the same wire encodings the ROS system uses, so the
two shells hand controllers identical numbers. Exit code 0 when the run went through (whatever
its safety status), 2 for a bad configuration.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cotransport_agent.config import AgentConfig
from cotransport_agent.controller import Controller, make_controller
from cotransport_agent.observation import Observation
from cotransport_msgs_py.odom_wire import through_odometry
from cotransport_msgs_py.scan_wire import through_laser_scan
from cotransport_msgs_py.types import Wrench
from cotransport_sim.episode import Episode
from cotransport_sim.oracle import CentralizedOracle
from cotransport_sim.recording import RunRecord, write_outputs
from cotransport_sim.scenario import (
    DEFAULT_CONFIG,
    ConfigError,
    Scenario,
    exit_config_error,
    load_scenario,
)
from cotransport_sim.world import SensorReading

ControllerFactory = Callable[[AgentConfig], Controller]


def observation_for(agent: str, reading: SensorReading, previous: Wrench | None) -> Observation:
    """What ``agent``'s controller is given: its own reading after the wire encodings."""
    return Observation(
        agent=agent,
        stamp_ns=reading.stamp_ns,
        odom=through_odometry(reading.odom),
        scans=tuple(through_laser_scan(s) for s in reading.scans),
        previous=previous,
    )


class Progress:
    """A one-line progress bar on a terminal; silent otherwise."""

    def __init__(self, total_s: float, enabled: bool | None = None) -> None:
        self.total = total_s
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._last = -1

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        pct = int(100 * min(1.0, t / self.total))
        if pct != self._last:
            self._last = pct
            bar = "#" * (pct // 4)
            print(f"\r[{bar:<25}] {pct:3d}%  t={t:6.2f} s", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def run_scenario(
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    seed: int | None = None,
    factory: ControllerFactory = make_controller,
    progress: bool | None = False,
    bag: str | Path | None = None,
) -> RunRecord:
    """Run the closed loop for ``duration_s`` (default: the scenario's) and record it; with
    ``bag``, also write every topic the ROS system would carry into a new rosbag2 folder
    (:mod:`cotransport_sim.bag`; raises :class:`ConfigError` if it cannot)."""
    episode = Episode(scenario, seed)
    recorder = _InProcessBag(episode, bag) if bag is not None else None
    episode.on_rejection = lambda message: print(f"warning: {message}", file=sys.stderr)
    oracle = None
    if scenario.controller.kind == "centralized_oracle":
        oracle = CentralizedOracle(episode.scenario)
    controllers = {
        name: factory(cfg)
        for name, cfg in episode.scenario.agent_configs().items()
        if oracle is None or name not in oracle.followers
    }
    previous: dict[str, Wrench | None] = dict.fromkeys(controllers)
    duration = scenario.timing.duration_s if duration_s is None else duration_s
    steps = round(duration * scenario.timing.control_hz)
    bar = Progress(duration, progress)
    t0 = time.perf_counter()
    try:
        for _ in range(steps):
            readings = episode.readings
            if recorder is not None:
                recorder.step_start()
            wrenches = {}
            for n, c in controllers.items():
                cmd = c.step(observation_for(n, readings[n], previous[n]))
                episode.note_diagnostics(n, readings[n].stamp_ns, cmd.diagnostics)
                wrenches[n] = cmd.wrench
                if recorder is not None:
                    recorder.command(n, cmd, readings[n].stamp_ns)
            if oracle is not None:
                truth = episode.world.state()
                for n, cmd in oracle.step(truth, episode.t_ns, readings, dict(wrenches)).items():
                    episode.note_diagnostics(n, episode.t_ns, cmd.diagnostics)
                    wrenches[n] = cmd.wrench
            episode.step(wrenches)
            previous = wrenches
            if episode.done:
                break
            bar.update(episode.t_ns * 1e-9)
    except KeyboardInterrupt:
        episode.abort("interrupted")
    finally:
        bar.close()
        if recorder is not None:
            recorder.close()
    return episode.record(time.perf_counter() - t0)


class _InProcessBag:
    """The in-process run's bag: the messages the ROS system would carry, step by step."""

    def __init__(self, episode: Episode, path: str | Path) -> None:
        try:
            from cotransport_sim.bag import StepMessages, open_bag
        except ImportError as e:
            raise ConfigError(
                "--record", f"recording needs the ros and record extras ({e.name} is missing)"
            ) from None

        self.episode = episode
        self.messages = StepMessages(episode)
        self.bag = open_bag(path, "--record")
        self.names = episode.scenario.agent_names()
        if not episode.world.kinematic:
            self.bag.write_all([self.messages.obstacles()], 0)

    def step_start(self) -> None:
        self.bag.write_all(self.messages.step(self.names), self.episode.t_ns)

    def command(self, agent: str, cmd, stamp_ns: int) -> None:
        from cotransport_msgs_py.convert import diagnostics_to_msg, wrench_to_msg
        from cotransport_msgs_py.topics import diagnostics_topic, wrench_topic

        w = cmd.wrench
        msg = wrench_to_msg(Wrench(w.fx, w.fy, w.mz, stamp_ns))
        self.bag.write(wrench_topic(agent), msg, stamp_ns)
        diag = diagnostics_to_msg(agent, stamp_ns, cmd.summary_diagnostics())
        self.bag.write(diagnostics_topic(agent), diag, stamp_ns)

    def close(self) -> None:
        ep = self.episode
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


def scenario_from_args(args: argparse.Namespace, overrides: dict[str, Any] | None = None):
    """The validated scenario of :func:`add_run_arguments`' options (``--seed`` included) and
    the duration to run; raises :class:`ConfigError`."""
    if args.video is not None:
        from cotransport_sim.video import check_fps, check_video_path

        check_video_path(args.video)
        check_fps(args.video_fps)
    values = {**parse_overrides(args.set), **(overrides or {})}
    if args.seed is not None:
        values["seed"] = args.seed
    scenario = load_scenario(args.config, values)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError("--duration", "must be a positive number of seconds")
    duration = scenario.timing.duration_s if args.duration is None else args.duration
    return scenario, duration


def write_video(rec: RunRecord, args: argparse.Namespace) -> None:
    """Render ``rec`` to ``--video`` (if given)."""
    if args.video is not None:
        from cotransport_sim.video import render_video

        render_video(rec, args.video, args.video_fps)


def summary(m: dict[str, Any], out: Path, mode: str = "") -> str:
    """The one line a run prints at the end."""
    how = f" ({mode})" if mode else ""
    return (
        f"{m['status']}: {m['sim_time_s']:.2f} s simulated in {m['wall_time_s']:.2f} s{how}, "
        f"collisions {m['collisions']}, min clearance {m['min_clearance_m']:.3f} m, "
        f"peak force {m['peak_force_n']:.1f} N -> {out}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cotransport_sim.run", description=__doc__.split("\n")[0]
    )
    add_run_arguments(p)
    args = p.parse_args(argv)
    try:
        scenario, duration = scenario_from_args(args)
    except ConfigError as e:
        exit_config_error(e)
    try:
        rec = run_scenario(scenario, duration_s=duration, progress=None, bag=args.record)
    except ConfigError as e:
        exit_config_error(e)
    out = Path(args.out) if args.out else default_out_dir()
    metrics = write_outputs(rec, out, report=not args.no_report)
    write_video(rec, args)
    print(summary(metrics, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
