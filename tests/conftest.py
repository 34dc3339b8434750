"""Session-wide isolation for tests that start DDS participants (see tests/ros_harness.py)."""

from __future__ import annotations

import os
import signal

import pytest

from tests.ros_harness import Processes, claim_domain_id

_LOCK = None


def _ros_extra_installed() -> bool:
    """Whether the ``ros`` extra (rclpy from the Jazzy wheels) is installed."""
    from importlib.metadata import PackageNotFoundError, distribution

    try:
        distribution("ros-jazzy-rclpy")
    except PackageNotFoundError:
        return False
    return True


_REQUIRE_ROS = _ros_extra_installed() or os.environ.get("COTRANSPORT_REQUIRE_ROS") == "1"


def pytest_configure(config: pytest.Config) -> None:
    """Give this session its own ROS domain (held by a lock) and localhost-only discovery,
    before any test initialises rclpy or starts a process. SIGINT gets Python's default
    handler: a shell starts background jobs with SIGINT ignored, and the processes the tests
    start (which must stop on Ctrl-C) would inherit that."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    global _LOCK
    domain, _LOCK = claim_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    if _REQUIRE_ROS:
        import importlib

        for module in ("rclpy", "geometry_msgs.msg", "nav_msgs.msg", "sensor_msgs.msg"):
            try:
                importlib.import_module(module)
            except ImportError as e:
                raise pytest.UsageError(
                    f"the ros extra is installed but {module} does not import ({e}): the ROS "
                    "tests would all be skipped"
                ) from None


@pytest.fixture
def processes():
    """Start processes with ``processes.start([...])``; every one of them (and every process
    they started) is stopped when the test ends, and the test fails if one survives."""
    procs = Processes()
    yield procs
    procs.stop_all()
    assert procs.running() == [], "processes survived the test"


@pytest.fixture
def rclpy_context():
    """An initialised rclpy context of its own, shut down after the test."""
    rclpy = pytest.importorskip("rclpy")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.shutdown(context=ctx)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """With the ``ros`` extra installed (CI) a skipped ROS test is a failure: the ROS layer
    must not silently drop out of the suite. A ``system_ros`` test needs packages that only a
    system install has (tf2_msgs, tf2_ros) and may skip, saying why."""
    outcome = yield
    report = outcome.get_result()
    if (
        _REQUIRE_ROS
        and report.skipped
        and item.get_closest_marker("ros") is not None
        and item.get_closest_marker("system_ros") is None
    ):
        report.outcome = "failed"
        report.longrepr = f"ROS test skipped although the ros extra is installed: {report.longrepr}"
