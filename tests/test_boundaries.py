"""Architecture boundaries, checked statically (AST, nothing imported) and in a fresh
interpreter: the agent never sees the simulator, ROS stays in the node/convert modules, and
the harnesses are not imported by library code."""

from __future__ import annotations

import ast
import importlib.util
from functools import cache
from pathlib import Path

import pytest
from test_wire import ros_modules_after_import

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("cotransport_agent", "cotransport_sim", "cotransport_msgs_py")
ROS_ALLOWED = {
    "cotransport_agent/node.py",
    "cotransport_agent/cmd_vel_script.py",
    "cotransport_sim/sim_node.py",
    "cotransport_sim/sim_control.py",  # simulation_interfaces, imported where it exists
    "cotransport_msgs_py/convert.py",
    "cotransport_msgs_py/qos.py",
    "cotransport_msgs_py/lean.py",  # the nodes' base class
}
HARNESSES = (
    "cotransport_sim.run",
    "cotransport_sim.launch",
    "cotransport_sim.sweep",
    "cotransport_sim.deploy",
)
ROS_EXACT = {"rclpy", "rcl_interfaces", "builtin_interfaces", "rosgraph_msgs", "rpyutils"}


def is_ros(module: str) -> bool:
    top = module.split(".")[0]
    return (
        top in ROS_EXACT
        or top.startswith("rosidl")
        or top.endswith(("_msgs", "_srvs", "_interfaces"))
    )


def within(module: str, target: str) -> bool:
    """``module`` is ``target`` or a submodule/attribute of it (whole dotted components)."""
    return module == target or module.startswith(target + ".")


def imports_of(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module (and ``module.name`` for ``from module import name``) that ``source``
    imports anywhere, relative imports resolved; constant ``importlib.import_module`` /
    ``__import__`` calls count too."""
    package = module if is_package else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".") if package else []
                keep = len(parts) - (node.level - 1)
                if keep < 0:
                    raise ValueError(f"{module}: relative import beyond the top level")
                base = ".".join(parts[:keep] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base:
                out.add(base)
            out.update(f"{base}.{a.name}" if base else a.name for a in node.names if a.name != "*")
        elif isinstance(node, ast.Call) and node.args:
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", None)
            arg = node.args[0]
            if (
                name in ("import_module", "__import__")
                and isinstance(arg, ast.Constant)
                and isinstance(arg.value, str)
            ):
                out.add(arg.value)
    return out


@cache
def source_modules() -> dict[str, tuple[str, set[str]]]:
    """``relative/path.py -> (module name, imports)`` for every file of the three packages."""
    out: dict[str, tuple[str, set[str]]] = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO)
            parts = list(rel.with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            name = ".".join(parts)
            out[rel.as_posix()] = (name, imports_of(path.read_text(), name, is_package))
    return out


# -- the checker itself ----------------------------------------------------------------------------
def test_imports_of_sees_every_form() -> None:
    src = """
import cotransport_sim.world as w
from cotransport_sim import scenario
from . import run
from .launch import main
from ..cotransport_msgs_py.types import Scan
import importlib
importlib.import_module("rclpy.node")
__import__("nav_msgs.msg")

def late():
    from std_srvs.srv import Trigger
"""
    got = imports_of(src, "cotransport_sim.sub.mod")
    for expected in (
        "cotransport_sim.world",
        "cotransport_sim",
        "cotransport_sim.scenario",
        "cotransport_sim.sub.run",
        "cotransport_sim.sub.launch",
        "cotransport_sim.sub.launch.main",
        "cotransport_sim.cotransport_msgs_py.types.Scan",
        "rclpy.node",
        "nav_msgs.msg",
        "std_srvs.srv.Trigger",
    ):
        assert expected in got, expected
    assert "cotransport_sim.run" in imports_of("from . import run", "cotransport_sim.launch")
    pkg = imports_of("from .types import Scan", "cotransport_msgs_py", is_package=True)
    assert "cotransport_msgs_py.types" in pkg


def test_is_ros_and_within() -> None:
    for name in (
        "rclpy",
        "rclpy.node",
        "diagnostic_msgs.msg",
        "std_srvs.srv",
        "rcl_interfaces.msg",
        "builtin_interfaces.msg",
        "rosgraph_msgs.msg",
        "rosidl_runtime_py",
    ):
        assert is_ros(name), name
    for name in ("cotransport_msgs_py.convert", "numpy", "msgs", "pydantic", "yaml"):
        assert not is_ros(name), name
    assert within("cotransport_sim.run", "cotransport_sim.run")
    assert within("cotransport_sim.run.main", "cotransport_sim.run")
    assert not within("cotransport_sim.runner", "cotransport_sim.run")


def test_source_tree_is_found() -> None:
    files = source_modules()
    for rel in (*ROS_ALLOWED, "cotransport_agent/params.py", "cotransport_sim/launch.py"):
        assert rel in files
    assert files["cotransport_msgs_py/__init__.py"][0] == "cotransport_msgs_py"
    assert sum(rel.startswith("cotransport_agent/") for rel in files) >= 10


# -- (a) the agent never imports the simulator -----------------------------------------------------
def test_agent_does_not_import_sim() -> None:
    offenders = {
        rel: sorted(m for m in imports if within(m, "cotransport_sim"))
        for rel, (_, imports) in source_modules().items()
        if rel.startswith("cotransport_agent/")
    }
    assert {rel: mods for rel, mods in offenders.items() if mods} == {}


# -- (b) ROS is imported exactly where allowed -----------------------------------------------------
def test_ros_imports_only_in_allowed_modules() -> None:
    offenders = {rel for rel, (_, imports) in source_modules().items() if any(map(is_ros, imports))}
    assert offenders == ROS_ALLOWED
    assert "cotransport_sim/launch.py" not in offenders
    launch_imports = source_modules()["cotransport_sim/launch.py"][1]
    assert not any(within(m, "rclpy") for m in launch_imports)


def test_allowed_ros_modules_really_use_ros() -> None:
    files = source_modules()
    assert any(within(m, "rclpy") for m in files["cotransport_agent/node.py"][1])
    assert any(within(m, "rclpy") for m in files["cotransport_sim/sim_node.py"][1])
    assert any(within(m, "rclpy") for m in files["cotransport_msgs_py/qos.py"][1])
    assert any(within(m, "rclpy") for m in files["cotransport_msgs_py/lean.py"][1])
    assert "diagnostic_msgs.msg" in files["cotransport_msgs_py/convert.py"][1]


# -- (c) the harnesses are leaves ------------------------------------------------------------------
def test_harnesses_not_imported_by_library_code() -> None:
    edges = {
        (rel, harness)
        for rel, (name, imports) in source_modules().items()
        for harness in HARNESSES
        if name != harness and any(within(m, harness) for m in imports)
    }
    assert edges == {
        ("cotransport_sim/launch.py", "cotransport_sim.run"),
        ("cotransport_sim/sweep.py", "cotransport_sim.run"),
        ("cotransport_sim/deploy.py", "cotransport_sim.launch"),  # the launcher's params files
        ("cotransport_sim/deploy.py", "cotransport_sim.run"),
        ("cotransport_sim/tracking_floor.py", "cotransport_sim.run"),  # its --set parser
    }


# -- (d) importing the pure core loads no ROS ------------------------------------------------------
PURE_CORE = (
    "cotransport_agent.controller",
    "cotransport_agent.params",
    "cotransport_sim.episode",
    "cotransport_sim.world",
)


def test_pure_core_imports_no_ros() -> None:
    assert ros_modules_after_import(*PURE_CORE) == []


@pytest.mark.skipif(importlib.util.find_spec("rclpy") is None, reason="rclpy not installed")
def test_ros_probe_detects_ros() -> None:
    found = ros_modules_after_import("cotransport_msgs_py.qos")
    assert "rclpy" in found
