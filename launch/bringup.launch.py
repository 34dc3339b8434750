"""``ros2 launch cotransport bringup.launch.py [config:=PATH] [out:=DIR] [duration:=S]
[mode:=lockstep|realtime] [seed:=N] [namespace:=/team]``: the same processes, with the same
params files, as
``python -m cotransport_sim.launch`` (both take their command lines from
:func:`cotransport_sim.launch.node_commands`). ros2 launch supervises them; the outputs
(metrics.json, trajectory.csv, report.png) are written by the simulator node into ``out``.
"""

from __future__ import annotations

from pathlib import Path

from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from launch import LaunchDescription

ARGUMENTS = {
    "config": ("", "scenario YAML (empty: config/default.yaml)"),
    "out": ("runs/ros2-launch", "output folder"),
    "duration": ("0", "simulated seconds (0: the scenario's)"),
    "mode": ("", "lockstep or realtime (empty: the scenario's sim.mode)"),
    "seed": ("-1", "random seed (-1: the scenario's)"),
    "namespace": ("/", "the team's ROS namespace (/clock, /tf, /diagnostics stay global)"),
}


def processes(context, *args, **kwargs) -> list[ExecuteProcess]:
    """The node processes for the resolved arguments (the simulator writes the outputs)."""
    from cotransport_sim.launch import node_commands, write_params
    from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario_or_exit

    value = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    overrides = {"seed": int(value["seed"])} if int(value["seed"]) >= 0 else {}
    scenario = load_scenario_or_exit(value["config"] or DEFAULT_CONFIG, overrides)
    mode = value["mode"] or scenario.sim.mode
    duration = float(value["duration"]) or scenario.timing.duration_s
    out = Path(value["out"])
    ns = value["namespace"]
    files = write_params(scenario, out, mode, duration, namespace=ns)
    _point_sim_at(files, out)
    return [
        ExecuteProcess(cmd=cmd, name=label, output="screen")
        for label, cmd in node_commands(files, namespace=ns).items()
    ]


def _point_sim_at(files: dict[str, Path], out: Path) -> None:
    """Under ros2 launch nobody converts the record: the simulator writes the outputs itself."""
    import yaml

    from cotransport_msgs_py.topics import SIM_NODE

    path = files[SIM_NODE]
    doc = yaml.safe_load(path.read_text())
    (params,) = doc.values()
    params["ros__parameters"].update({"out_dir": str(out.resolve()), "record_file": ""})
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [
            DeclareLaunchArgument(k, default_value=d, description=t)
            for k, (d, t) in ARGUMENTS.items()
        ]
        + [OpaqueFunction(function=processes)]
    )
