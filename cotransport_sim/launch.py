"""Launch the ROS 2 system: the simulator node and one OS process per agent, supervised.

    python -m cotransport_sim.launch [--config PATH] [--out DIR] [--duration S]
                                     [--mode lockstep|realtime] [--seed N] [--domain-id N]
                                     [--start-paused]

Writes one ROS params file per node into ``<out>/params/`` (an agent's file holds only what that
agent may know: its role, attachment points, lasers, the load model, the team size, its own
role's gains and, for the leader, the trajectory), starts ``cotransport_sim.sim_node`` and
``cotransport_agent.node`` as separate processes (``--ros-args -r __ns:=/<agent> --params-file
...``), forwards their output prefixed with the node's name (and logs it to ``<out>/logs/``) and
supervises them: the run ends when the simulator finishes; a child that dies first ends it with
a message and exit code 1. Ctrl-C or SIGTERM is forwarded to the simulator, then (once it
has saved the run as interrupted) to every agent, each child stopped within 5 s of its first
signal (SIGINT, then SIGTERM, then SIGKILL). ``metrics.json``, ``trajectory.csv`` and
``report.png`` are written from the ground truth the simulator recorded, exactly as ``python -m
cotransport_sim.run`` writes them: for a completed run from the moment the simulator has saved
it, while the nodes stop; for any other once they have stopped. With ``--start-paused`` the
simulator holds at t = 0, once every agent is connected, until ``/cotransport_sim/resume`` (or
``~/step``): attach RViz, Foxglove or a bag first, and they see the run from its first message.

DDS discovery is limited to this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless
the variable is already set; ``--domain-id`` sets ``ROS_DOMAIN_ID`` to isolate parallel runs.
Exit code: 0 when the run went through (whatever its safety status), 1 when a node failed,
2 for a bad configuration, 128 + the signal number when interrupted.
"""

from __future__ import annotations

import os
import signal
import sys

if __name__ == "__main__":  # a signal before the handler below exists: exit quietly at once
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, lambda signum, frame: os._exit(128 + signum))

from cotransport_agent.stop import flush_stdio  # light (os, signal, ctypes): the handler needs it


def _ignore_stop_signals() -> None:
    """SIGINT and SIGTERM ignored, process-wide: a mask would cover only the calling thread,
    and at interpreter exit Python puts the default action back for the signals it handled, so
    a signal then delivered to an output-forwarding thread would kill the process."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def _exit_on_signal(signum: int, frame: object) -> None:
    """Outside :func:`launch` (while the modules load, the scenario is read, or once the run's
    outputs are written) a stop signal ends the process at once with 128 + the signal: no
    child runs then, and nothing is half written. ``os._exit``, not ``SystemExit``: a handler
    runs wherever the main thread is, a weakref callback or a finaliser included, where an
    exception is printed as a traceback and swallowed instead of ending the process."""
    _ignore_stop_signals()
    flush_stdio()
    os._exit(128 + signum)


if __name__ == "__main__":  # a signal while the modules below load: exit quietly, no traceback
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _exit_on_signal)

import argparse
import dataclasses
import pickle
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from cotransport_agent.params import to_parameters
from cotransport_agent.stop import PARENT_PID_VAR, StopSignals, exit_now
from cotransport_msgs_py.topics import AGENT_NODE, SIM_NODE, check_namespace
from cotransport_sim.progress import StepFileProgress
from cotransport_sim.recording import RunRecord, write_outputs
from cotransport_sim.run import (
    add_run_arguments,
    default_out_dir,
    kernels_to_compile,
    precompile_kernels,
    scenario_from_args,
    summary,
    write_video,
)
from cotransport_sim.scenario import (
    ConfigError,
    Scenario,
    exit_config_error,
)
from cotransport_sim.spawn import (
    SPAWN_METHODS,
    ForkedProcess,
    default_spawn,
    fork_is_safe,
    preload,
)

STOP_GRACE_S = 5.0
"""Every child is gone this long after the stop request."""
SIGNAL_STEPS = ((0.0, signal.SIGINT), (2.5, signal.SIGTERM), (4.5, signal.SIGKILL))
"""Seconds after the stop request at which each signal is sent to a child still running."""
RECORD_FILE = "record.pkl"
PROGRESS_FILE = ".progress"
"""Where the simulator node keeps its step count for the launcher's progress bar."""
IN_PROCESS_ONLY = {
    "centralized_oracle": "centralized_oracle breaks the no-communication rule and runs "
    "in-process only (python -m cotransport_sim.run)"
}
"""Controller kinds the ROS system refuses, with the reason."""


class _ParamsDumper(yaml.SafeDumper):
    """One line per parameter: block mappings, flow-style lists."""


_ParamsDumper.add_representer(
    list, lambda d, data: d.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)
)


def _dump_params(path: Path, node: str, params: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {node: {"ros__parameters": params}}
    path.write_text(
        yaml.dump(doc, Dumper=_ParamsDumper, sort_keys=False, width=100, default_flow_style=False)
    )


@dataclass(frozen=True)
class SimOutputs:
    """What the simulator node writes or serves besides its record."""

    bag: Path | None = None
    """A new folder for a rosbag2 (MCAP) bag of every topic."""
    view: tuple[int, float] | None = None
    """The live Foxglove view: (port, frames per simulated second)."""
    progress_file: Path | None = None
    """Where it keeps its step count (the launcher's progress bar)."""


def write_params(
    scenario: Scenario,
    out: Path,
    mode: str,
    duration_s: float,
    *,
    namespace: str = "/",
    outputs: SimOutputs = SimOutputs(),
    start_paused: bool = False,
) -> dict[str, Path]:
    """The resolved scenario and one params file per node, keyed by the node's full name under
    the team ``namespace``; returns ``{node label: file}``. ``start_paused``: the simulator holds
    at t = 0 until ``~/resume`` or ``~/step``."""
    bag, view, progress_file = outputs.bag, outputs.view, outputs.progress_file
    out.mkdir(parents=True, exist_ok=True)
    scenario_file = out / "scenario.yaml"
    scenario_file.write_text(
        yaml.safe_dump(scenario.model_dump(mode="json", exclude_none=True), sort_keys=False)
    )
    files = {}
    sim = out / "params" / f"{SIM_NODE}.yaml"
    _dump_params(
        sim,
        node_name(SIM_NODE, namespace),
        {
            "scenario_file": str(scenario_file.resolve()),
            "seed": int(scenario.seed),
            "duration_s": float(duration_s),
            "mode": mode,
            "record_file": str((out / RECORD_FILE).resolve()),
            "out_dir": "",
            "bag_dir": str(bag.resolve()) if bag is not None else "",
            **({"progress_file": str(progress_file.resolve())} if progress_file else {}),
            **({"view_port": view[0], "view_rate_hz": float(view[1])} if view else {}),
            **({"start_paused": True} if start_paused else {}),
        },
    )
    files[SIM_NODE] = sim
    lease = float(scenario.sim.liveliness_lease_s)
    for name, cfg in scenario.agent_configs().items():
        path = out / "params" / f"{name}.yaml"
        params = {"use_sim_time": True, "mode": mode, "liveliness_lease_s": lease}
        if cfg.takes_cmd_vel:
            params["cmd_vel_stamped"] = scenario.sim.cmd_vel_stamped
        params |= to_parameters(cfg)
        _dump_params(path, node_name(name, namespace), params)
        files[name] = path
    return files


@dataclass
class Child:
    """One supervised node process."""

    label: str
    cmd: list[str]
    log: Path
    proc: subprocess.Popen | ForkedProcess | None = None
    threads: list[threading.Thread] = field(default_factory=list)

    def start(
        self,
        env: dict[str, str],
        fork: Callable[[list[str]], int] | None = None,
        close_in_child: tuple[int, ...] = (),
    ) -> None:
        """Start the process: executed from :attr:`cmd`, or with ``fork`` forked from this
        one to run ``fork(argv)`` (:mod:`cotransport_sim.spawn`); its pid goes to
        ``<label>.pid`` beside its log. Its output is read once :meth:`follow` is called."""
        self.log.parent.mkdir(parents=True, exist_ok=True)
        if fork is not None:
            argv = [self.cmd[2], *self.cmd[3:]]  # [python, -m, module, args...]
            self.proc = ForkedProcess(fork, argv, env, self.label, close_in_child)
        else:
            self.proc = subprocess.Popen(
                self.cmd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                text=True,
                errors="replace",
                bufsize=1,
            )
        self.log.with_suffix(".pid").write_text(f"{self.proc.pid}\n")

    def follow(self, echo: IO[str] | None) -> None:
        """Forward the process's output to its log (and ``echo``), in a thread."""
        t = threading.Thread(target=self._pump, args=(echo,), daemon=True)
        t.start()
        self.threads.append(t)

    def _pump(self, echo: IO[str] | None) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        with self.log.open("w") as fh:
            for line in self.proc.stdout:  # keep draining whatever happens to the echo
                fh.write(line)
                fh.flush()
                if echo is not None:
                    try:
                        print(f"[{self.label}] {line}", end="", file=echo, flush=True)
                    except (OSError, ValueError):
                        echo = None

    def poll(self) -> int | None:
        """The exit code, ``None`` while running (a child never started counts as exited)."""
        return -1 if self.proc is None else self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def join_output(self) -> None:
        for t in self.threads:
            t.join(timeout=1.0)


def stop_all(children: list[Child]) -> None:
    """Signal every running child (SIGINT, then SIGTERM, then SIGKILL) until all are gone."""
    start = time.monotonic()
    sent = {c.label: -1 for c in children}
    while True:
        running = [c for c in children if c.poll() is None]
        if not running:
            break
        elapsed = time.monotonic() - start
        for c in running:
            for k, (at, sig) in enumerate(SIGNAL_STEPS):
                if elapsed >= at and sent[c.label] < k:
                    c.signal(sig)
                    sent[c.label] = k
        time.sleep(0.02)
    for c in children:
        c.join_output()


def ros_env(domain_id: int | None) -> dict[str, str]:
    """The children's environment: localhost discovery unless set, the domain id if given."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env["PYTHONUNBUFFERED"] = "1"
    env[PARENT_PID_VAR] = str(os.getpid())
    return env


class _OutputsWhileStopping:
    """The outputs of a completed run, written in a thread from the moment the simulator has
    saved it (its record file), while the simulator and the agents stop, instead of after
    they have stopped. A record that is not ``completed`` is left to :func:`launch`'s own
    path, which knows why the run ended (an agent's exit code, a signal)."""

    def __init__(
        self, out: Path, report: bool, on_record: Callable[[RunRecord], None] | None
    ) -> None:
        self.out, self.report, self.on_record = out, report, on_record
        self.thread: threading.Thread | None = None
        self.metrics: dict[str, Any] | None = None
        self.error: BaseException | None = None

    def start(self, rec_path: Path) -> None:
        with rec_path.open("rb") as fh:
            rec: RunRecord = pickle.load(fh)
        if rec.status != "completed":
            return
        self.thread = threading.Thread(target=self._write, args=(rec,), name="outputs")
        self.thread.start()

    def _write(self, rec: RunRecord) -> None:
        try:
            self.metrics = write_outputs(rec, self.out, report=self.report)
            if self.on_record is not None:
                self.on_record(rec)
        except BaseException as e:  # raised again in the launcher's thread by join()
            self.error = e

    def join(self) -> dict[str, Any] | None:
        """The metrics written, or ``None`` if nothing was started."""
        if self.thread is None:
            return None
        self.thread.join()
        if self.error is not None:
            raise self.error
        return self.metrics


def launch(
    scenario: Scenario,
    out: Path,
    *,
    mode: str,
    duration_s: float,
    domain_id: int | None = None,
    report: bool = True,
    echo: IO[str] | None = sys.stderr,
    bag: Path | None = None,
    namespace: str = "/",
    on_record: Callable[[RunRecord], None] | None = None,
    view: tuple[int, float] | None = None,
    progress: str | bool | None = None,
    start_paused: bool = False,
    spawn: str | None = None,
) -> tuple[int, dict[str, Any] | None]:
    """Run the system; returns (exit code, metrics). When the simulator left no record (stopped
    or failed before its first step) the outputs say so: ``status: aborted`` with no step.
    Raises :class:`ConfigError` for a controller kind that runs in-process only. ``progress``
    (auto: on a terminal) shows a bar of the simulator's steps. ``start_paused``: the simulator
    holds at t = 0 until ``~/resume`` or ``~/step``. ``spawn``: how the agents' processes
    start, ``fork`` or ``exec`` (:mod:`cotransport_sim.spawn`; default: fork where the OS has
    it)."""
    spawn = default_spawn() if spawn is None else spawn
    if spawn not in SPAWN_METHODS:
        raise ConfigError("--spawn", f"must be one of {', '.join(SPAWN_METHODS)}")
    if scenario.controller.kind in IN_PROCESS_ONLY:
        raise ConfigError("controller.kind", IN_PROCESS_ONLY[scenario.controller.kind])
    stop = StopSignals(grace_s=None).install(follow_parent=False)
    bar = StepFileProgress(out / PROGRESS_FILE, progress)
    early = _OutputsWhileStopping(out, report, on_record)
    try:
        try:
            code, failure = _run(
                scenario, out, mode, duration_s,
                domain_id=domain_id, echo=echo, stop=stop, namespace=namespace,
                outputs=SimOutputs(bag=bag, view=view), progress=bar, start_paused=start_paused,
                spawn=spawn, on_saved=early.start,
            )  # fmt: skip
        finally:
            bar.close()
            metrics = early.join()
        rec_path = out / RECORD_FILE
        if metrics is not None:
            rec_path.unlink()
            if code == 0 and stop.signum is not None:
                code = 128 + stop.signum
            return code, metrics
        if not rec_path.exists():
            rec = RunRecord(scenario, mode=mode)
            rec.status, rec.status_time_s = "aborted", 0.0
            if stop.signum is not None:
                rec.status_reason = f"{signal.Signals(stop.signum).name} before the first step"
            else:
                rec.status_reason = failure or "the simulator left no record"
            return code or 1, write_outputs(rec, out, report=False)
        with rec_path.open("rb") as fh:
            rec: RunRecord = pickle.load(fh)
        if failure and rec.status == "aborted":
            rec.status_reason = failure
        metrics = write_outputs(rec, out, report=report)
        if on_record is not None:
            on_record(rec)
        rec_path.unlink()
        if code == 0 and stop.signum is not None:
            code = 128 + stop.signum
        return code, metrics
    finally:
        stop.restore()


def node_name(label: str, namespace: str = "/") -> str:
    """The full name of a node by label under the team ``namespace``: ``/cotransport_sim`` or
    ``/<agent>/controller`` for the root namespace, ``/team_a/follower_1/controller`` under
    ``/team_a``."""
    ns = check_namespace(namespace).rstrip("/")
    return f"{ns}/{SIM_NODE}" if label == SIM_NODE else f"{ns}/{label}/{AGENT_NODE}"


def node_commands(
    files: dict[str, Path], python: str | None = None, namespace: str = "/"
) -> dict[str, list[str]]:
    """The command line of each node, by label, for the params files of :func:`write_params`:
    the simulator node in the team ``namespace``, then one agent node per agent in
    ``<namespace>/<agent>``. The launcher and ``launch/bringup.launch.py`` both start exactly
    these."""
    py = python or sys.executable
    ns = check_namespace(namespace)
    out = {}
    for label, path in files.items():
        if label == SIM_NODE:
            remap = ["-r", f"__ns:={ns}"] if ns != "/" else []
            out[label] = [py, "-m", "cotransport_sim.sim_node", "--ros-args", *remap,
                          "--params-file", str(path)]  # fmt: skip
        else:
            out[label] = [py, "-m", "cotransport_agent.node", "--ros-args",
                          "-r", f"__ns:={ns.rstrip('/')}/{label}",
                          "--params-file", str(path)]  # fmt: skip
    return out


def _precompile(scenario: Scenario, stop: StopSignals, echo: IO[str] | None) -> None:
    """Compile the kernels before the nodes start, when numba's cache lacks them
    (:func:`~cotransport_sim.run.precompile_kernels`), in a thread, so that a signal meanwhile
    stops the launch at once. A failure is a warning: the nodes compile what they use."""
    try:
        if not kernels_to_compile(scenario):
            return
    except Exception as e:
        print(f"launch: warning: the kernels were not precompiled ({e})", file=sys.stderr)
        return
    if echo is not None:
        print("launch: compiling the kernels (once per machine; about 20 s on 2 cores)", file=echo)
    done = threading.Event()
    took: list[float] = []

    def work() -> None:
        try:
            took.append(precompile_kernels(scenario))
        except Exception as e:
            print(f"launch: warning: the kernels were not precompiled ({e})", file=sys.stderr)
        finally:
            done.set()

    thread = threading.Thread(target=work, name="precompile", daemon=True)
    thread.start()
    while not done.wait(0.05) and stop.signum is None:
        pass
    if done.is_set():
        thread.join()  # gone before an agent is forked (spawn.fork_is_safe)
    if took and echo is not None:
        print(f"launch: compiled the kernels in {took[0]:.1f} s", file=echo)


def _fork_target(
    scenario: Scenario, spawn: str, stop: StopSignals, kind: str
) -> Callable[[list[str]], int] | None:
    """With ``spawn`` ``fork``: the entry point of one kind of node (``sim``, ``agent``), once
    its modules and kernels are loaded here (:func:`~cotransport_sim.spawn.preload`), for its
    nodes to be forked from this process; none (they are executed afresh) otherwise, or when
    loading fails or another thread runs (then with a warning)."""
    if spawn != "fork" or stop.signum is not None:
        return None
    try:
        target = preload(scenario, kind)
    except Exception as e:
        print(f"launch: warning: the {kind} nodes are executed, not forked ({e})", file=sys.stderr)
        return None
    if not fork_is_safe():
        print(
            f"launch: warning: the {kind} nodes are executed, not forked (another thread runs: "
            f"{[t.name for t in threading.enumerate()]})",
            file=sys.stderr,
        )
        return None
    return target


def _run(
    scenario: Scenario,
    out: Path,
    mode: str,
    duration_s: float,
    *,
    domain_id: int | None,
    echo: IO[str] | None,
    stop: StopSignals,
    namespace: str,
    outputs: SimOutputs,
    progress: StepFileProgress,
    start_paused: bool = False,
    spawn: str = "exec",
    on_saved: Callable[[Path], None] | None = None,
) -> tuple[int, str]:
    """Start, supervise and stop the nodes; returns the exit code and what failed, if any.
    ``on_saved(record file)`` is called once, as soon as the simulator has saved the run."""
    if progress.shown:
        outputs = dataclasses.replace(outputs, progress_file=progress.path)
    files = write_params(
        scenario, out, mode, duration_s,
        namespace=namespace, outputs=outputs, start_paused=start_paused,
    )  # fmt: skip
    (out / RECORD_FILE).unlink(missing_ok=True)
    env = ros_env(domain_id)
    children = [
        Child(label, cmd, out / "logs" / f"{label}.log")
        for label, cmd in node_commands(files, namespace=namespace).items()
    ]
    sim = next(c for c in children if c.label == SIM_NODE)
    agents = [c for c in children if c is not sim]
    code, failure = 0, ""
    _precompile(scenario, stop, echo)
    try:
        pipes: tuple[int, ...] = ()  # the children's output, which later children close
        # the simulator first (its DDS participant first, too): it sets up while the agents'
        # modules and kernels load here and the agents start
        for kind, group in (("sim", [sim]), ("agent", agents)):
            target = _fork_target(scenario, spawn, stop, kind)
            for c in group:
                if stop.signum is None:
                    c.start(env, target, pipes)
                    if c.proc is not None and c.proc.stdout is not None:
                        pipes += (c.proc.stdout.fileno(),)
        for c in children:
            if c.proc is not None:
                c.follow(echo)
        if start_paused and stop.signum is None:
            resume = f"{node_name(SIM_NODE, namespace)}/resume"
            print(
                f"launch: the simulator holds at t = 0 once the agents are connected: call "
                f"{resume} (std_srvs/Trigger) or ~/step to go on",
                file=sys.stderr,
            )
        while True:
            if stop.signum is not None:
                print(
                    f"launch: {signal.Signals(stop.signum).name}: stopping every node",
                    file=sys.stderr,
                )
                # the simulator first: it records the run as interrupted; an agent stopped
                # before it would be declared lost (nothing publishes its wrench) and the
                # run would end as that instead
                stop_all([sim])
                stop_all(agents)
                code = 128 + stop.signum
                break
            if on_saved is not None and (out / RECORD_FILE).exists():
                on_saved(out / RECORD_FILE)  # the outputs are written while the nodes stop
                on_saved = None
            rc = sim.poll()
            if rc is not None:
                stop_all(agents)
                if rc != 0:
                    print(f"launch: the simulator exited with code {rc}", file=sys.stderr)
                    code = 1 if rc != 2 else 2
                break
            dead = [(c.label, c.poll()) for c in agents if c.poll() is not None]
            if dead and scenario.sim.on_agent_lost == "continue":
                for label, rc in dead:
                    print(
                        f"launch: agent {label} exited with code {rc}; the run goes on with its "
                        f"wrench at zero (its log: {out / 'logs' / (label + '.log')})",
                        file=sys.stderr,
                    )
                    agents.remove(next(c for c in agents if c.label == label))
                dead = []
            if dead:
                for label, rc in dead:
                    print(
                        f"launch: error: agent {label} exited with code {rc} before the run "
                        f"ended (its log: {out / 'logs' / (label + '.log')})",
                        file=sys.stderr,
                    )
                failure = "; ".join(f"agent {label} exited with code {rc}" for label, rc in dead)
                stop_all([sim, *agents])
                code = 1
                break
            progress.poll()
            time.sleep(0.05)
    finally:
        stop_all(children)
    return code, failure


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cotransport_sim.launch", description=__doc__.split("\n")[0]
    )
    add_run_arguments(p)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                   help="timing mode (default: the scenario's sim.mode)")  # fmt: skip
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for this run")
    p.add_argument("--quiet", action="store_true", help="do not echo the nodes' output")
    p.add_argument(
        "--start-paused",
        action="store_true",
        help="hold the simulator at t = 0 until /cotransport_sim/resume (or ~/step): attach "
        "RViz, Foxglove or a bag first",
    )
    p.add_argument(
        "--namespace",
        default="/",
        help="run the whole team under this ROS namespace (/team_a: /team_a/cotransport_sim, "
        "/team_a/follower_1/odom ...; /clock, /tf and /diagnostics stay global)",
    )
    p.add_argument(
        "--on-agent-exit",
        choices=("abort", "continue"),
        default=None,
        help="an agent that exits or stops answering ends the run (abort, the default) or "
        "applies zero from then on (continue); sets sim.on_agent_lost",
    )
    p.add_argument(
        "--spawn",
        choices=SPAWN_METHODS,
        default=default_spawn(),
        help="start each agent's process forked from the launcher once the agent's modules "
        "and kernels are loaded (fork, the default: about 1.5 s of CPU less per agent) or "
        "executed afresh as python -m cotransport_agent.node (exec, as bringup.launch.py does)",
    )
    args = p.parse_args(argv)
    try:
        extra = {"sim.mode": args.mode} if args.mode is not None else {}
        if args.on_agent_exit is not None:
            extra["sim.on_agent_lost"] = args.on_agent_exit
        scenario, duration = scenario_from_args(args, extra)
        if args.domain_id is not None and not 0 <= args.domain_id <= 232:
            raise ConfigError("--domain-id", "must be between 0 and 232")
        try:
            namespace = check_namespace(args.namespace)
        except ValueError as e:
            raise ConfigError("--namespace", str(e)) from None
        if args.record is not None and Path(args.record).exists():
            raise ConfigError(
                "--record", f"{args.record} exists already: a bag goes into a new folder"
            )
    except ConfigError as e:
        exit_config_error(e)
    if scenario.controller.kind in IN_PROCESS_ONLY:
        reason = IN_PROCESS_ONLY[scenario.controller.kind]
        print(f"launch error: controller.kind: {reason}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_out_dir()
    code, m = launch(
        scenario,
        out,
        mode=scenario.sim.mode,
        duration_s=duration,
        domain_id=args.domain_id,
        report=not args.no_report,
        echo=None if args.quiet else sys.stderr,
        bag=Path(args.record) if args.record is not None else None,
        namespace=namespace,
        on_record=lambda rec: write_video(rec, args),
        view=(args.view_port, args.view_rate) if args.view else None,
        progress=args.progress,
        start_paused=args.start_paused,
        spawn=args.spawn,
    )
    if m is None:
        print(f"launch: no record was written -> {out}", file=sys.stderr)
        return code
    print(summary(m, out, scenario.sim.mode))
    return code


def cli() -> None:
    """The command: :func:`main`, then exit with its code. Once main is done a late SIGINT or
    SIGTERM is ignored, so a finished run never exits as "killed by a signal"."""
    try:
        code = main()
    finally:
        _ignore_stop_signals()
    exit_now(code)


if __name__ == "__main__":
    cli()
