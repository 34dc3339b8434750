"""``ros2 launch cotransport bringup.launch.py [ARG:=VALUE ...]``: the simulator node and one
node per agent, as launch_ros ``Node`` actions, with the same params files and the same node
executables as ``python -m cotransport_sim.launch`` (both write the files with
:func:`cotransport_sim.launch.write_params`; the nodes are the ``cotransport-sim`` and
``cotransport-agent`` executables, whose entry points are the modules the launcher runs).

Arguments (``ros2 launch cotransport bringup.launch.py --show-args``) are the launcher's
options: ``config``, ``out``, ``duration``, ``mode``, ``seed``, ``set``, ``namespace``,
``record``, ``start_paused``; and ``use_sim_time``, ``params_file``, ``remappings``, ``rviz``.
Being Node actions, the nodes also take what a parent launch file sets: ``PushRosNamespace``
(the team's namespace goes under it), ``SetRemap`` and ``SetParameter``; a
``SetParameter(use_sim_time)`` reaches the agents unless ``use_sim_time:=`` is given.

The params files are written when the launch runs, into ``<out>/params/``, never while the
description is only evaluated (``--print``, ``--show-args``). The simulator writes the outputs
(metrics.json, trajectory.csv, report.png) into ``out`` itself. When it exits, whatever the
reason, the whole launch shuts down.
"""

from __future__ import annotations

from pathlib import Path

from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "cotransport"
SIM_EXECUTABLE = "cotransport-sim"
AGENT_EXECUTABLE = "cotransport-agent"
ARGUMENTS = {
    "config": ("", "scenario YAML (empty: config/default.yaml of the package)"),
    "out": ("", "output folder (empty: runs/<timestamp>, as the launcher)"),
    "duration": ("", "simulated seconds (empty: the scenario's timing.duration_s)"),
    "mode": ("", "lockstep or realtime (empty: the scenario's sim.mode)"),
    "seed": ("", "random seed (empty: the scenario's)"),
    "set": ("", "config overrides, KEY=VALUE separated by spaces (the launcher's --set)"),
    "namespace": ("", "the team's namespace, under any pushed one (/clock, /tf stay global)"),
    "record": ("", "record every topic into this new rosbag2 (MCAP) folder (empty: no bag)"),
    "start_paused": ("false", "hold the simulator at t = 0 until ~/resume (attach tools first)"),
    "use_sim_time": ("", "the agents' use_sim_time (empty: a parent's SetParameter, else true)"),
    "params_file": ("", "a ROS params file given to every node after its own (overrides)"),
    "remappings": ("", "remapping rules FROM:=TO separated by spaces, for every node"),
    "rviz": ("false", "also start RViz with config/cotransport.rviz (needs rviz2)"),
}


def _truth(value: object) -> bool:
    text = str(value).strip().lower()
    if text not in ("true", "false", "1", "0", "yes", "no"):
        raise ValueError(f"not a boolean: {value!r}")
    return text in ("true", "1", "yes")


def _team_namespace(pushed: str | None, namespace: str) -> tuple[str, str]:
    """(the team's absolute namespace, the same relative to the pushed namespace): Node
    actions take the relative one, so that a parent's PushRosNamespace applies to them."""
    relative = namespace.strip("/")
    parts = [p for p in ((pushed or "").strip("/"), relative) if p]
    return "/" + "/".join(parts), relative


def _use_sim_time(value: str, global_params: list | None) -> bool:
    """The launch argument if given, else a parent's ``SetParameter(use_sim_time)``, else
    true (the simulator publishes /clock)."""
    if value:
        return _truth(value)
    for param in global_params or []:
        if isinstance(param, tuple) and param[0] == "use_sim_time":
            return _truth(param[1])
    return True


def launcher_options(value: dict[str, str]) -> list[str]:
    """The launcher's command-line options (``python -m cotransport_sim.launch ...``) for these
    launch arguments."""
    argv = []
    for name in ("config", "out", "duration", "mode", "seed", "record"):
        if value[name]:
            argv += [f"--{name}", value[name]]
    for item in value["set"].split():
        argv += ["--set", item]
    return argv


def nodes(context, *args, **kwargs) -> list:
    """Write the params files for the resolved arguments and return the node actions: the
    launcher's options, parsed and checked by the launcher's own parser, then its files."""
    import argparse

    import yaml

    from cotransport_msgs_py.topics import SIM_NODE
    from cotransport_sim.launch import SimOutputs, node_commands, write_params
    from cotransport_sim.run import add_run_arguments, default_out_dir, scenario_from_args
    from cotransport_sim.scenario import ConfigError

    value = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    parser = argparse.ArgumentParser(prog="bringup.launch.py", exit_on_error=False)
    add_run_arguments(parser)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    try:
        opts = parser.parse_args(launcher_options(value))
        scenario, duration = scenario_from_args(opts, {"sim.mode": opts.mode} if opts.mode else {})
        if opts.record is not None and Path(opts.record).exists():
            raise ConfigError("record", f"{opts.record} exists already: a bag needs a new folder")
    except (argparse.ArgumentError, ConfigError) as e:
        raise RuntimeError(f"bringup.launch.py: {e}") from None
    out = Path(opts.out) if opts.out else default_out_dir()
    team, relative = _team_namespace(
        context.launch_configurations.get("ros_namespace"), value["namespace"]
    )
    bag = SimOutputs(bag=Path(opts.record)) if opts.record else SimOutputs()
    try:
        start_paused = _truth(value["start_paused"])
    except ValueError as e:
        raise RuntimeError(f"bringup.launch.py: start_paused: {e}") from None
    files = write_params(
        scenario, out, scenario.sim.mode, duration,
        namespace=team, outputs=bag, start_paused=start_paused,
    )  # fmt: skip
    sim_time = _use_sim_time(
        value["use_sim_time"], context.launch_configurations.get("global_params")
    )
    for label, path in files.items():  # where they differ from the launcher's files
        doc = yaml.safe_load(path.read_text())
        (params,) = (entry["ros__parameters"] for entry in doc.values())
        if label == SIM_NODE:  # nobody converts a record under ros2 launch
            params.update({"out_dir": str(out.resolve()), "record_file": ""})
        elif params["use_sim_time"] != sim_time:
            params["use_sim_time"] = sim_time
        else:
            continue
        path.write_text(yaml.safe_dump(doc, sort_keys=False, width=100))
    extra = [value["params_file"]] if value["params_file"] else []
    remaps = [tuple(rule.split(":=", 1)) for rule in value["remappings"].split()]
    if any(len(rule) != 2 for rule in remaps):
        raise RuntimeError(f"remappings: not FROM:=TO rules: {value['remappings']!r}")
    actions: list = [LogInfo(msg=f"cotransport: params in {out / 'params'}, outputs in {out}")]
    for label in node_commands(files):  # the launcher's nodes, in its order
        if label == SIM_NODE:
            actions.append(
                Node(
                    package=PACKAGE,
                    executable=SIM_EXECUTABLE,
                    namespace=relative or None,
                    parameters=[str(files[label]), *extra],
                    remappings=remaps,
                    output="screen",
                    on_exit=Shutdown(reason="the simulator exited"),
                )
            )
        else:
            actions.append(
                Node(
                    package=PACKAGE,
                    executable=AGENT_EXECUTABLE,
                    namespace="/".join(p for p in (relative, label) if p),
                    parameters=[str(files[label]), *extra],
                    remappings=remaps,
                    output="screen",
                )
            )
    return actions


def generate_launch_description() -> LaunchDescription:
    from cotransport_sim.share import data_dir

    rviz = Node(
        package="rviz2",
        executable="rviz2",
        arguments=["-d", str(data_dir("config") / "cotransport.rviz")],
        parameters=[{"use_sim_time": True}],
        output="screen",
        condition=IfCondition(LaunchConfiguration("rviz")),
    )
    return LaunchDescription(
        [
            DeclareLaunchArgument(k, default_value=d, description=t)
            for k, (d, t) in ARGUMENTS.items()
        ]
        + [OpaqueFunction(function=nodes), rviz]
    )
