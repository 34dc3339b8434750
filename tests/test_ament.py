"""The ament metadata (package.xml, the launch file) checked without a system ROS."""

from __future__ import annotations

import importlib.util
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


def _fake_launch_modules(monkeypatch, values: dict[str, str]) -> None:
    launch = types.ModuleType("launch")
    actions = types.ModuleType("launch.actions")
    subs = types.ModuleType("launch.substitutions")
    launch.LaunchDescription = _Recorded
    actions.DeclareLaunchArgument = actions.ExecuteProcess = actions.OpaqueFunction = _Recorded

    class LaunchConfiguration:
        def __init__(self, name: str) -> None:
            self.name = name

        def perform(self, context) -> str:
            return values[self.name]

    subs.LaunchConfiguration = LaunchConfiguration
    for name, mod in (
        ("launch", launch),
        ("launch.actions", actions),
        ("launch.substitutions", subs),
    ):
        monkeypatch.setitem(sys.modules, name, mod)


def test_the_launch_file_starts_the_launchers_command_lines(monkeypatch, tmp_path):
    """bringup.launch.py, evaluated with stand-ins for the launch package, starts exactly the
    processes the launcher starts for the same arguments."""
    out = tmp_path / "run"
    values = {"config": str(DEFAULT_CONFIG), "out": str(out), "duration": "4", "mode": "lockstep",
              "seed": "-1", "namespace": "/team_a"}  # fmt: skip
    _fake_launch_modules(monkeypatch, values)
    spec = importlib.util.spec_from_file_location("bringup", REPO / "launch" / "bringup.launch.py")
    bringup = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bringup)
    description = bringup.generate_launch_description()
    declared = {a.args[0] for a in description.args[0] if "default_value" in a.kwargs}
    assert declared == {"config", "out", "duration", "mode", "seed", "namespace"}
    started = bringup.processes(context=None)
    got = {p.kwargs["name"]: p.kwargs["cmd"] for p in started}
    files = write_params(
        load_scenario(DEFAULT_CONFIG), tmp_path / "ref", "lockstep", 4.0, namespace="/team_a"
    )
    expected = node_commands(files, namespace="/team_a")
    assert list(got) == list(expected)
    for label in expected:
        assert [a.replace(str(out), "X") for a in got[label]] == [
            a.replace(str(tmp_path / "ref"), "X") for a in expected[label]
        ]
    assert "__ns:=/team_a/follower_1" in got["follower_1"]
    assert "__ns:=/team_a" in got[SIM_NODE]
    for label, path in files.items():  # each params file is keyed by its node's full name
        name = "/team_a/cotransport_sim" if label == SIM_NODE else f"/team_a/{label}/controller"
        assert list(yaml.safe_load(path.read_text())) == [name]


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
