"""The ament metadata (package.xml, the launch file) checked without a system ROS."""

from __future__ import annotations

import configparser
import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest
import yaml

from cotransport_msgs_py.topics import SIM_NODE
from cotransport_sim.launch import node_commands, write_params
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario

REPO = Path(__file__).resolve().parent.parent


def test_package_xml_is_a_valid_format_3_ament_python_package():
    catkin_pkg = pytest.importorskip("catkin_pkg.package")
    pkg = catkin_pkg.parse_package(REPO / "package.xml")
    pkg.validate()
    assert pkg.package_format == 3 and pkg.name == "cotransport"
    assert pkg.get_build_type() == "ament_python"
    deps = {d.name for d in pkg.exec_depends}
    assert {"rclpy", "geometry_msgs", "nav_msgs", "sensor_msgs", "tf2_msgs"} <= deps
    assert (REPO / "resource" / "cotransport").exists()  # the ament index marker


class _Recorded:
    """Stands in for a launch action: keeps its arguments."""

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class _Context:
    """Stands in for launch's LaunchContext: the launch configurations (the arguments, and
    what a parent's PushRosNamespace and SetParameter leave there)."""

    def __init__(self, configurations: dict) -> None:
        self.launch_configurations = configurations


def _fake_launch_modules(monkeypatch) -> None:
    """launch and launch_ros as far as bringup.launch.py uses them (neither is on the package
    index): every action records its arguments; LaunchConfiguration reads the context as
    launch's does."""
    modules = {name: types.ModuleType(name) for name in (
        "launch", "launch.actions", "launch.conditions", "launch.substitutions", "launch_ros",
        "launch_ros.actions",
    )}  # fmt: skip
    modules["launch"].LaunchDescription = _Recorded
    for name in ("DeclareLaunchArgument", "LogInfo", "OpaqueFunction", "Shutdown"):
        setattr(modules["launch.actions"], name, type(name, (_Recorded,), {}))
    modules["launch.conditions"].IfCondition = type("IfCondition", (_Recorded,), {})
    modules["launch_ros.actions"].Node = type("Node", (_Recorded,), {})

    class LaunchConfiguration:
        def __init__(self, name: str) -> None:
            self.name = name

        def perform(self, context) -> str:
            return context.launch_configurations[self.name]

    modules["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    for name, mod in modules.items():
        monkeypatch.setitem(sys.modules, name, mod)


def _bringup(monkeypatch):
    _fake_launch_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location("bringup", REPO / "launch" / "bringup.launch.py")
    bringup = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bringup)
    return bringup


def _arguments(bringup, **given: str) -> dict:
    """Every launch argument: its default unless given (as ros2 launch fills them in)."""
    return {k: given.pop(k, default) for k, (default, _) in bringup.ARGUMENTS.items()} | given


def _entry_points() -> dict[str, str]:
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    lines = cfg["options.entry_points"]["console_scripts"].strip().splitlines()
    return dict(tuple(part.strip() for part in line.split("=")) for line in lines)


def test_evaluating_the_launch_description_writes_nothing(monkeypatch, tmp_path):
    """What ``ros2 launch --print`` and ``--show-args`` do: build the description. Every
    argument is declared with a description; RViz is there under its condition; no file is
    written and no node is made until the launch runs."""
    bringup = _bringup(monkeypatch)
    monkeypatch.chdir(tmp_path)
    description = bringup.generate_launch_description()
    assert list(tmp_path.iterdir()) == []
    (entities,) = description.args
    declared = [e for e in entities if type(e).__name__ == "DeclareLaunchArgument"]
    assert [d.args[0] for d in declared] == list(bringup.ARGUMENTS)
    assert {"namespace", "use_sim_time", "params_file", "remappings", "rviz", "record"} <= {
        d.args[0] for d in declared
    }
    assert all(d.kwargs["description"] for d in declared)
    (opaque,) = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    assert opaque.kwargs["function"] is bringup.nodes
    (rviz,) = [e for e in entities if type(e).__name__ == "Node"]
    assert rviz.kwargs["package"] == "rviz2" and rviz.kwargs["condition"].args[0].name == "rviz"
    rviz_config = Path(rviz.kwargs["arguments"][1])
    assert rviz_config.name == "cotransport.rviz" and rviz_config.is_file()


def test_the_launch_file_starts_the_launchers_nodes_with_its_params_files(monkeypatch, tmp_path):
    """bringup.launch.py, run with stand-ins for launch and launch_ros, writes the params files
    the launcher writes for the same options (the simulator's pointed at the outputs) and
    starts one Node per node of the launcher: the executable whose entry point is the module
    the launcher runs, in the namespace it gives, with that params file; the launch shuts
    down when the simulator exits."""
    bringup = _bringup(monkeypatch)
    out = tmp_path / "run"
    args = _arguments(bringup, out=str(out), duration="4", seed="3", namespace="team_a",
                      set="controller.follower.c1=3.5")  # fmt: skip
    actions = bringup.nodes(_Context(args))
    started = [a for a in actions if type(a).__name__ == "Node"]
    scenario = load_scenario(DEFAULT_CONFIG, {"controller.follower.c1": 3.5, "seed": 3})
    files = write_params(scenario, tmp_path / "ref", "lockstep", 4.0, namespace="/team_a")
    expected = node_commands(files, namespace="/team_a")
    scripts = _entry_points()
    assert len(started) == len(expected)
    for node, (label, cmd) in zip(started, expected.items(), strict=True):
        kw = node.kwargs
        assert kw["package"] == "cotransport"
        assert scripts[kw["executable"]] == f"{cmd[2]}:main"  # python -m <module> in the launcher
        ns = [a[len("__ns:=") :] for a in cmd if a.startswith("__ns:=")]
        assert "/" + (kw["namespace"] or "") == (ns[0] if ns else "/")
        (params_file,) = kw["parameters"]
        mine, ref = Path(params_file), files[label]
        assert mine == out / "params" / ref.name
        if label == SIM_NODE:
            got = yaml.safe_load(mine.read_text())["/team_a/cotransport_sim"]["ros__parameters"]
            want = yaml.safe_load(ref.read_text())["/team_a/cotransport_sim"]["ros__parameters"]
            assert got.pop("out_dir") == str(out.resolve()) and got.pop("record_file") == ""
            assert got.pop("scenario_file") == str((out / "scenario.yaml").resolve())
            for key in ("out_dir", "record_file", "scenario_file"):
                want.pop(key)
            assert got == want
            assert type(kw["on_exit"]).__name__ == "Shutdown"
        else:
            assert mine.read_text() == ref.read_text()  # byte for byte
            assert "on_exit" not in kw
        assert kw["remappings"] == []
    assert (out / "scenario.yaml").read_text() == (tmp_path / "ref" / "scenario.yaml").read_text()


def test_a_parent_launchs_namespace_and_use_sim_time_reach_the_nodes(monkeypatch, tmp_path):
    """Under a parent's PushRosNamespace('/robots') the team goes under it (the Nodes get
    namespaces relative to it, and the params files the full names); a parent's
    SetParameter(use_sim_time, False) reaches the agents' files, unless use_sim_time:= says
    otherwise."""
    bringup = _bringup(monkeypatch)
    pushed = {"ros_namespace": "/robots", "global_params": [("use_sim_time", False)]}
    for given, sim_time in (("", False), ("true", True)):
        out = tmp_path / f"run-{given or 'parent'}"
        args = _arguments(bringup, out=str(out), duration="1", namespace="/team_a",
                          use_sim_time=given)  # fmt: skip
        started = [a for a in bringup.nodes(_Context(args | pushed)) if type(a).__name__ == "Node"]
        assert [n.kwargs["namespace"] for n in started] == [
            "team_a", "team_a/leader", "team_a/follower_1", "team_a/follower_2", "team_a/follower_3"
        ]  # fmt: skip
        doc = yaml.safe_load((out / "params" / "follower_1.yaml").read_text())
        assert doc["/robots/team_a/follower_1/controller"]["ros__parameters"]["use_sim_time"] is (
            sim_time
        )
        assert list(yaml.safe_load((out / "params" / "cotransport_sim.yaml").read_text())) == [
            "/robots/team_a/cotransport_sim"
        ]


def test_the_launch_files_record_remappings_and_params_file_arguments(monkeypatch, tmp_path):
    bringup = _bringup(monkeypatch)
    extra = tmp_path / "override.yaml"
    extra.write_text("/**:\n  ros__parameters: {}\n")
    bag = tmp_path / "bag"
    args = _arguments(bringup, out=str(tmp_path / "run"), duration="1", record=str(bag),
                      remappings="/leader/odom:=/robot_1/odom /clock:=/sim/clock",
                      params_file=str(extra))  # fmt: skip
    started = [a for a in bringup.nodes(_Context(args)) if type(a).__name__ == "Node"]
    for node in started:
        assert node.kwargs["remappings"] == [("/leader/odom", "/robot_1/odom"),
                                             ("/clock", "/sim/clock")]  # fmt: skip
        assert node.kwargs["parameters"][1:] == [str(extra)]  # after the node's own file
    sim = yaml.safe_load((tmp_path / "run/params/cotransport_sim.yaml").read_text())
    assert sim["/cotransport_sim"]["ros__parameters"]["bag_dir"] == str(bag.resolve())


def test_start_paused_reaches_the_simulator_alone(monkeypatch, tmp_path):
    """``start_paused:=true``: the simulator's params file holds it (the run waits for
    ~/resume); the agents' files are those of a run without it."""
    bringup = _bringup(monkeypatch)
    files = {}
    for given in ("false", "true"):
        out = tmp_path / given
        bringup.nodes(_Context(_arguments(bringup, out=str(out), start_paused=given)))
        files[given] = {p.name: yaml.safe_load(p.read_text()) for p in (out / "params").iterdir()}
    sim = {k: f["cotransport_sim.yaml"]["/cotransport_sim"]["ros__parameters"]
           for k, f in files.items()}  # fmt: skip
    assert "start_paused" not in sim["false"] and sim["true"]["start_paused"] is True
    agents = {
        k: {n: d for n, d in f.items() if n != "cotransport_sim.yaml"} for k, f in files.items()
    }
    assert agents["true"] == agents["false"]


@pytest.mark.parametrize(
    "given, message",
    [
        ({"start_paused": "maybe"}, "start_paused"),
        ({"mode": "fast"}, "--mode"),
        ({"duration": "-1"}, "--duration"),
        ({"set": "timing.control_hz=-1"}, "timing.control_hz"),
        ({"remappings": "/a"}, "remappings"),
        ({"record": "{tmp}"}, "exists already"),
    ],
)
def test_bad_launch_arguments_fail_before_anything_starts(monkeypatch, tmp_path, given, message):
    bringup = _bringup(monkeypatch)
    given = {k: v.replace("{tmp}", str(tmp_path)) for k, v in given.items()}
    with pytest.raises(RuntimeError, match=re.escape(message)):
        bringup.nodes(_Context(_arguments(bringup, out=str(tmp_path / "run"), **given)))


def test_the_rviz_config_shows_the_systems_topics_in_the_world_frame():
    """config/cotransport.rviz: fixed frame world, every display's topic one the system
    publishes for config/default.yaml (every laser's scan among them), /obstacles read
    transient local (it is latched) and every topic reliable (the sensors are published so)."""
    from cotransport_msgs_py.topics import (
        LOAD_ODOM_TOPIC,
        OBSTACLES_TOPIC,
        SCENE_TOPIC,
        scan_topic,
    )

    doc = yaml.safe_load((REPO / "config" / "cotransport.rviz").read_text())
    manager = doc["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "world"
    topics = {d["Topic"]["Value"]: d["Topic"] for d in manager["Displays"] if "Topic" in d}
    sc = load_scenario(DEFAULT_CONFIG)
    scans = {
        scan_topic(a) for a, spec in zip(sc.agent_names(), sc.agents, strict=True) if spec.lasers
    }
    assert set(topics) == {OBSTACLES_TOPIC, SCENE_TOPIC, LOAD_ODOM_TOPIC} | scans
    assert topics[OBSTACLES_TOPIC]["Durability Policy"] == "Transient Local"
    assert all(t["Reliability Policy"] == "Reliable" for t in topics.values())
    classes = {d["Class"] for d in manager["Displays"]}
    assert {"rviz_default_plugins/TF", "rviz_default_plugins/LaserScan"} <= classes
