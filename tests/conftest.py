"""Session-wide settings of the test suite.

* Every test that starts DDS participants (marked ``ros``: one that uses the ``rclpy_context``
  fixture without the mark is a usage error; a file whose tests start the ROS processes is
  marked as a whole) runs in this session's own ROS domain (held by a lock) with
  localhost-only discovery (tests/ros_harness.py).
* Skips cannot hide (tests/extras.py): the extras ``.ci/run`` declares in
  ``COTRANSPORT_EXTRAS`` must import, and under it any skip but a ``system_ros`` one fails.
* numba compiles into a cache of this session's own (``NUMBA_CACHE_DIR``, inherited by every
  process a test starts): never the checkout's ``__pycache__``, which a benchmark run beside
  the tests would share. ``COTRANSPORT_TEST_NUMBA_CACHE`` names a lasting one instead. With
  ``-n N`` the controller fills it with the default scenario's kernels before the workers start.
* ``ffmpeg``: where none is on the PATH, the static binary of the imageio-ffmpeg wheel (the
  ``dev`` extra) is put there, so that the .mp4 path of the video runs.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
from pathlib import Path

import pytest

from tests.extras import (  # noqa: F401 (hooks, registered by being here)
    check_imports,
    pytest_collectreport,
    pytest_runtest_makereport,
    pytest_sessionstart,
    pytest_terminal_summary,
)
from tests.ros_harness import Processes, claim_domain_id

pytest_plugins = ["pytester"]  # tests/test_extras.py runs pytest sessions of its own

_LOCK = None
_TEMP: list[str] = []


def _ffmpeg_on_path() -> None:
    if shutil.which("ffmpeg") is not None:
        return
    try:
        import imageio_ffmpeg
    except ImportError:
        return  # the mp4 test skips, naming the dev extra
    exe = Path(imageio_ffmpeg.get_ffmpeg_exe())
    bin_dir = Path(tempfile.mkdtemp(prefix="cotransport-ffmpeg-"))
    _TEMP.append(str(bin_dir))
    (bin_dir / "ffmpeg").symlink_to(exe)
    os.environ["PATH"] = f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"


_SESSION_CACHE_VAR = "COTRANSPORT_TEST_SESSION_NUMBA_CACHE"
"""The numba cache this session made (its pytest-xdist workers inherit it)."""


def pytest_configure(config: pytest.Config) -> None:
    """Before any test initialises rclpy, imports numba or starts a process: this session's
    ROS domain and localhost discovery, its numba cache, ffmpeg, and the import check of the
    declared extras. SIGINT gets Python's default handler: a shell starts background jobs with
    SIGINT ignored, and the processes the tests start (which must stop on Ctrl-C) would
    inherit that."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    global _LOCK
    domain, _LOCK = claim_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    cache = os.environ.get("COTRANSPORT_TEST_NUMBA_CACHE")
    if not cache and os.environ.get("PYTEST_XDIST_WORKER"):
        # a pytest-xdist worker shares the cache its controller made (and removes)
        cache = os.environ.get(_SESSION_CACHE_VAR)
    if not cache:
        cache = tempfile.mkdtemp(prefix="cotransport-numba-")
        _TEMP.append(cache)
        os.environ[_SESSION_CACHE_VAR] = cache
    os.environ["NUMBA_CACHE_DIR"] = cache
    _ffmpeg_on_path()
    check_imports()
    _compile_once_for_the_workers(config)


def _compile_once_for_the_workers(config: pytest.Config) -> None:
    """With pytest-xdist workers, the controller compiles the default scenario's kernels into
    the session's cache before it starts them (~45 s of one core, once), instead of every
    worker compiling the same kernels at once in its first test that steps a controller. A
    single-process session compiles what its tests use, as before."""
    workers = getattr(config.option, "numprocesses", None)
    if os.environ.get("PYTEST_XDIST_WORKER") or not workers:
        return
    from cotransport_sim.run import precompile_kernels
    from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario

    precompile_kernels(load_scenario(DEFAULT_CONFIG))


def pytest_unconfigure(config: pytest.Config) -> None:
    for path in _TEMP:
        shutil.rmtree(path, ignore_errors=True)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test that starts DDS participants through the ``rclpy_context`` fixture must be
    marked ``ros`` (the mark the skip rules and ``-m`` read)."""
    unmarked = [
        item.nodeid
        for item in items
        if "rclpy_context" in getattr(item, "fixturenames", ())
        and item.get_closest_marker("ros") is None
    ]
    if unmarked:
        raise pytest.UsageError(
            "these tests start DDS participants (rclpy_context) but are not marked ros: "
            + ", ".join(unmarked)
        )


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
    from tests.extras import need

    rclpy = need("ros", "rclpy")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.shutdown(context=ctx)
