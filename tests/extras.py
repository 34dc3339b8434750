"""Skips that cannot hide: what each pip extra brings to the tests, and the hooks that turn a
skip into a failure where the extra is known to be installed.

* :func:`need` imports a module of an extra or skips the test (or the module, at collection)
  with a reason that names the extra to install.
* ``.ci/run`` declares the extras it installed in :data:`EXTRAS_VAR` (``ros,dev,cluster,record,
  view``). Then (*strict*) the session checks at start-up that every module of
  :data:`MODULES` of those extras imports (a usage error names the one that does not), and
  any skip fails the run: at collection (a module-level ``importorskip``) as in a test. The
  one skip allowed is a test marked ``system_ros``, which needs packages that no pip wheel has
  (tf2_msgs, tf2_ros, simulation_interfaces); the summary says how many skipped and why.
* Without the variable, a skipped test marked ``ros`` still fails when the ``ros`` extra is
  installed (its wheels found), as before: the ROS layer must not drop out of a developer's
  run either.

conftest.py imports the hooks (``pytest_sessionstart``, ``pytest_collectreport``,
``pytest_runtest_makereport``, ``pytest_terminal_summary``); tests/test_extras.py runs them in
pytest sessions of their own, on made-up tests and on the real ones with a module removed.
"""

from __future__ import annotations

import importlib
import os
from importlib.metadata import PackageNotFoundError, distribution

import pytest

EXTRAS_VAR = "COTRANSPORT_EXTRAS"
"""Comma-separated extras that the environment is known to have (``.ci/run`` sets it)."""

MODULES: dict[str, tuple[str, ...]] = {
    "ros": (
        "rclpy",
        "rclpy.serialization",
        "builtin_interfaces.msg",
        "diagnostic_msgs.msg",
        "geometry_msgs.msg",
        "nav_msgs.msg",
        "rcl_interfaces.msg",
        "rcl_interfaces.srv",
        "rosgraph_msgs.msg",
        "sensor_msgs.msg",
        "std_msgs.msg",
        "std_srvs.srv",
        "visualization_msgs.msg",
    ),
    "record": ("rosbags.rosbag2", "rosbags.typesys", "rosbags.interfaces"),
    "view": ("foxglove",),
    "cluster": ("distributed",),
    "dev": (
        "pytest_timeout",
        "xdist",
        "hypothesis",
        "quadprog",
        "jsonschema",
        "websockets.sync.client",
        "catkin_pkg.package",
        "imageio_ffmpeg",
    ),
}
"""The modules the tests import from each extra (every message package the tests use, for
``ros``)."""

SYSTEM_ROS = "system_ros"
SYSTEM_ROS_WHY = "needs tf2_msgs, tf2_ros or simulation_interfaces (a system ROS 2 install)"


def declared() -> set[str]:
    """The extras :data:`EXTRAS_VAR` declares (empty: not strict)."""
    return {e.strip() for e in os.environ.get(EXTRAS_VAR, "").split(",") if e.strip()}


def strict() -> bool:
    return bool(declared())


def ros_wheels_installed() -> bool:
    """Whether the ``ros`` extra (rclpy from the Jazzy wheels) is installed."""
    try:
        distribution("ros-jazzy-rclpy")
    except PackageNotFoundError:
        return False
    return True


def extra_of(module: str) -> str | None:
    top = module.split(".")[0]
    for extra, modules in MODULES.items():
        if any(m.split(".")[0] == top for m in modules):
            return extra
    return None


def why(extra: str) -> str:
    """The reason of a skip for want of ``extra``: at the top of a module whose imports follow,
    ``pytest.importorskip(module, reason=why(extra), exc_type=ImportError)``."""
    return f'needs the {extra!r} extra (pip install -e ".[{extra}]")'


def need(extra: str, module: str):
    """``module`` imported, or the test (at module level: the module) skipped, saying which
    extra brings it and why it did not import. A module that is there but fails to import (a
    wheel without its native libraries) skips too."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        pytest.skip(
            f"{why(extra)}: {module}: {e}",
            allow_module_level=True,
        )


def check_imports() -> None:
    """Strict: every module of every declared extra imports; else a usage error that names
    it. Not strict, with the ros wheels installed: the ``ros`` modules."""
    extras = declared()
    unknown = extras - set(MODULES)
    if unknown:
        raise pytest.UsageError(
            f"{EXTRAS_VAR}: unknown extras {sorted(unknown)} (known: {sorted(MODULES)})"
        )
    if not extras and ros_wheels_installed():
        extras = {"ros"}
    for extra in sorted(extras):
        for module in MODULES[extra]:
            try:
                importlib.import_module(module)
            except ImportError as e:
                said = os.environ.get(EXTRAS_VAR, "")
                raise pytest.UsageError(
                    f"the {extra!r} extra is installed ({EXTRAS_VAR}={said!r} or its wheels) but "
                    f"{module} does not import ({e}): its tests would be skipped"
                ) from None


# -- the hooks (imported by conftest.py) ------------------------------------------------------
@pytest.hookimpl(hookwrapper=True)
def pytest_collectreport(report: pytest.CollectReport):
    """Strict: a module (or class) skipped at collection is a failed collection (changed
    before any other plugin sees the report: the session counts it, the run stops)."""
    if strict() and report.skipped:
        reason = report.longrepr[-1] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = (
            f"{report.nodeid} skipped at collection although {EXTRAS_VAR}="
            f"{os.environ[EXTRAS_VAR]!r} says its extras are installed: {reason}"
        )
    yield


_allowed: list[str] = []


def pytest_sessionstart(session: pytest.Session) -> None:
    _allowed.clear()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """A skipped test fails where it may not skip: strict, any test not marked ``system_ros``;
    otherwise, with the ros wheels installed, a test marked ``ros``."""
    outcome = yield
    report = outcome.get_result()
    if not report.skipped or hasattr(report, "wasxfail"):
        return
    if item.get_closest_marker(SYSTEM_ROS) is not None:
        if report.when != "teardown":
            _allowed.append(item.nodeid)
        return
    if strict():
        why = f"{EXTRAS_VAR}={os.environ[EXTRAS_VAR]!r}: only a {SYSTEM_ROS} test may skip"
    elif ros_wheels_installed() and item.get_closest_marker("ros") is not None:
        why = "the ros extra is installed, so a ros test may not skip"
    else:
        return
    report.outcome = "failed"
    report.longrepr = f"skipped, but {why}: {report.longrepr}"


def pytest_terminal_summary(terminalreporter) -> None:
    """Say which skips were allowed, and the rule."""
    rule = (
        f"{EXTRAS_VAR}={os.environ[EXTRAS_VAR]!r}: any skip but a {SYSTEM_ROS} one fails"
        if strict()
        else f"{EXTRAS_VAR} not set: skips are allowed (but of a ros test with the ros wheels)"
    )
    terminalreporter.write_line(
        f"skips: {len(_allowed)} {SYSTEM_ROS} ({SYSTEM_ROS_WHY}, allowed); {rule}"
    )
