"""The launcher's pieces: params files (read by rcl's own parser: one test starts rclpy),
process stopping, the environment, ``--start-paused``."""

from __future__ import annotations

import signal
import sys
import threading
import time

import pytest
import yaml

from cotransport_agent.params import from_parameters
from cotransport_msgs_py.topics import AGENT_NODE, SIM_NODE
from cotransport_sim.launch import (
    SIGNAL_STEPS,
    STOP_GRACE_S,
    Child,
    ros_env,
    stop_all,
    write_params,
)
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario
from tests.extras import need
from tests.ros_harness import wait_until


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_CONFIG)


@pytest.fixture
def files(scenario, tmp_path):
    return write_params(scenario, tmp_path, "lockstep", 5.0)


def ros_values(path, node):
    """The parameters as ROS itself parses the file (rcl's YAML rules)."""
    rclpy_parameter = need("ros", "rclpy.parameter")
    Parameter = rclpy_parameter.Parameter

    parsed = rclpy_parameter.parameter_dict_from_yaml_file(str(path), target_nodes=[node])
    return {k: Parameter.from_parameter_msg(v).value for k, v in parsed.items()}


def test_one_params_file_per_node(scenario, files):
    assert set(files) == {SIM_NODE, *scenario.agent_names()}
    for label, path in files.items():
        doc = yaml.safe_load(path.read_text())
        node = f"/{SIM_NODE}" if label == SIM_NODE else f"/{label}/{AGENT_NODE}"
        assert list(doc) == [node]
        assert list(doc[node]) == ["ros__parameters"]


@pytest.mark.ros
def test_rcl_accepts_every_params_file(files):
    """rcl's own YAML parser (not PyYAML) reads each file (rclpy.init starts DDS)."""
    rclpy = need("ros", "rclpy")

    for path in files.values():
        ctx = rclpy.Context()
        rclpy.init(args=["--ros-args", "--params-file", str(path)], context=ctx)
        rclpy.shutdown(context=ctx)


def test_agent_files_parse_with_ros_rules_into_the_same_config(scenario, files):
    for name, cfg in scenario.agent_configs().items():
        values = ros_values(files[name], f"/{name}/{AGENT_NODE}")
        assert values.pop("use_sim_time") is True
        assert values.pop("mode") == "lockstep"
        assert values.pop("liveliness_lease_s") == scenario.sim.liveliness_lease_s
        if cfg.takes_cmd_vel:
            assert values.pop("cmd_vel_stamped") is scenario.sim.cmd_vel_stamped
        values = {k: list(v) if isinstance(v, list | tuple) else v for k, v in values.items()}
        assert from_parameters(name, values) == cfg


def test_an_agent_file_holds_only_what_that_agent_may_know(scenario, files):
    names = scenario.agent_names()
    attachments = {n: spec.attachments for n, spec in zip(names, scenario.agents, strict=True)}
    for name in names:
        text = files[name].read_text()
        params = yaml.safe_load(text)[f"/{name}/{AGENT_NODE}"]["ros__parameters"]
        for other in names:
            if other != name:
                assert other not in text, (name, other)
        flat_own = [v for p in attachments[name] for v in p]
        assert params["attachments"] == flat_own
        role = params["role"]
        assert not any(k.startswith("follower." if role == "leader" else "leader.") for k in params)
        if role == "follower":
            assert "trajectory" not in text
        # nothing of the world (obstacles, noise, seed): only these groups of keys
        own = ("use_sim_time", "mode", "liveliness_lease_s", "cmd_vel_stamped", "role",
               "team_size", "control_hz", "attachments")  # fmt: skip
        groups = ("lasers.", "load.", f"{role}.")
        assert all(k in own or k.startswith(groups) for k in params), sorted(params)
        n_lasers = len(scenario.agents[names.index(name)].lasers)
        assert params["lasers.count"] == n_lasers


def test_sim_file_points_at_the_resolved_scenario(scenario, files, tmp_path):
    values = ros_values(files[SIM_NODE], f"/{SIM_NODE}")
    resolved = load_scenario(values["scenario_file"])
    assert resolved == scenario
    assert values["seed"] == scenario.seed and values["duration_s"] == 5.0
    assert values["mode"] == "lockstep"
    assert values["record_file"].startswith(str(tmp_path.resolve()))
    assert "start_paused" not in values  # the node's default: it starts at once


def test_start_paused_reaches_the_simulators_params_file_only(scenario, tmp_path):
    """``--start-paused``: the simulator's file says ``start_paused: true``; the agents' files
    are those of a run that starts at once (an agent knows nothing of it)."""
    plain = write_params(scenario, tmp_path / "plain", "lockstep", 5.0)
    held = write_params(scenario, tmp_path / "held", "lockstep", 5.0, start_paused=True)
    assert ros_values(held[SIM_NODE], f"/{SIM_NODE}")["start_paused"] is True
    for name in scenario.agent_names():
        assert held[name].read_text() == plain[name].read_text()


def test_discovery_defaults_to_localhost_and_domain_is_set(monkeypatch):
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    env = ros_env(42)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_DOMAIN_ID"] == "42"
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert ros_env(None)["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


STUBBORN = """
import signal, sys, time
for name in sys.argv[1:]:
    signal.signal(getattr(signal, name), signal.SIG_IGN)
print("ready", flush=True)
time.sleep(60)
"""


def _stubborn(argv: list[str]) -> int:
    """STUBBORN, for a forked child (argv: [the script, signals to ignore...])."""
    for name in argv[1:]:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    print("ready", flush=True)
    time.sleep(60)
    return 0


@pytest.mark.parametrize("spawn", ["exec", "fork"])
def test_stop_all_escalates_sigint_sigterm_sigkill_on_its_schedule_until_every_child_is_gone(
    tmp_path, spawn
):
    """SIGINT at once, SIGTERM at 2.5 s, SIGKILL at 4.5 s, within the 5 s of STOP_GRACE_S, to
    each child still running: each dies of the first signal it does not ignore, never before
    that signal's time, and stop_all returns once every one is gone. The same for children
    executed and forked (cotransport_sim.spawn), whose output reaches their logs alike."""
    assert [sig for _, sig in SIGNAL_STEPS] == [signal.SIGINT, signal.SIGTERM, signal.SIGKILL]
    assert SIGNAL_STEPS[-1][0] < STOP_GRACE_S
    children = [
        Child(label, [sys.executable, "-c", STUBBORN, *ignored], tmp_path / f"{label}.log")
        for label, ignored in (
            ("polite", []),
            ("ignores_int", ["SIGINT"]),
            ("ignores_both", ["SIGINT", "SIGTERM"]),
        )
    ]
    for c in children:
        c.start({}, _stubborn if spawn == "fork" else None)
        c.follow(None)

    def ready(c: Child) -> bool:
        return c.log.exists() and "ready" in c.log.read_text()

    assert wait_until(lambda: all(ready(c) for c in children), 60)
    died: dict[str, float] = {}

    def watch(c: Child) -> None:
        c.proc.wait()
        died[c.label] = time.monotonic()

    watchers = [threading.Thread(target=watch, args=(c,), daemon=True) for c in children]
    for w in watchers:
        w.start()
    t0 = time.monotonic()
    stop_all(children)
    for w in watchers:
        w.join(timeout=30)
    codes = {c.label: c.poll() for c in children}
    assert codes == {
        "polite": -signal.SIGINT,
        "ignores_int": -signal.SIGTERM,
        "ignores_both": -signal.SIGKILL,
    }
    at = dict((sig, t) for t, sig in SIGNAL_STEPS)
    assert died["ignores_int"] - t0 >= at[signal.SIGTERM]  # not before its signal was due
    assert died["ignores_both"] - t0 >= at[signal.SIGKILL]
    assert died["polite"] <= died["ignores_int"] <= died["ignores_both"]


@pytest.fixture(scope="module")
def short_record():
    from cotransport_sim.run import run_scenario

    return run_scenario(load_scenario(DEFAULT_CONFIG), duration_s=0.05)


def _saved(record, path):
    import pickle

    with path.open("wb") as fh:
        pickle.dump(record, fh)
    return path


def test_a_completed_run_is_written_while_the_nodes_stop(short_record, tmp_path):
    """The launcher writes a completed run's outputs in a thread from the moment the
    simulator saved it (``_OutputsWhileStopping``); ``on_record`` runs after them, and
    ``join`` gives the metrics the files hold."""
    import json

    from cotransport_sim.launch import _OutputsWhileStopping

    assert short_record.status == "completed"
    seen = []
    out = tmp_path / "out"
    early = _OutputsWhileStopping(out, False, lambda rec: seen.append(rec.status))
    early.start(_saved(short_record, tmp_path / "record.pkl"))
    assert early.thread is not None
    metrics = early.join()
    assert seen == ["completed"]
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    assert (out / "trajectory.csv").exists() and not (out / "report.png").exists()


def test_a_run_that_did_not_complete_is_left_to_the_launcher(short_record, tmp_path):
    """An aborted record is not written early: the launcher, which knows why the run ended
    (an agent's exit, a signal), writes it once the nodes have stopped."""
    import copy

    from cotransport_sim.launch import _OutputsWhileStopping

    rec = copy.copy(short_record)
    rec.status = "aborted"
    early = _OutputsWhileStopping(tmp_path / "out", True, None)
    early.start(_saved(rec, tmp_path / "record.pkl"))
    assert early.thread is None and early.join() is None
    assert not (tmp_path / "out").exists()


def test_an_error_while_writing_is_raised_by_join(short_record, tmp_path):
    from cotransport_sim.launch import _OutputsWhileStopping

    def fail(rec):
        raise RuntimeError("the video failed")

    early = _OutputsWhileStopping(tmp_path / "out", False, fail)
    early.start(_saved(short_record, tmp_path / "record.pkl"))
    with pytest.raises(RuntimeError, match="the video failed"):
        early.join()
