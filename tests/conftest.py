"""Session-wide isolation for tests that start DDS participants (see tests/ros_harness.py)."""

from __future__ import annotations

import os

import pytest

from tests.ros_harness import Processes, claim_domain_id

_LOCK = None


def pytest_configure(config: pytest.Config) -> None:
    """Give this session its own ROS domain (held by a lock) and localhost-only discovery,
    before any test initialises rclpy or starts a process."""
    global _LOCK
    domain, _LOCK = claim_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)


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
