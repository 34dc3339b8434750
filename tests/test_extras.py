"""Skips that cannot hide (tests/extras.py), in pytest sessions of their own: with the extras
declared as ``.ci/run`` declares them, a module of one that does not import fails the run at
start (rosbags, foxglove-sdk, websockets removed: here shadowed by a package of that name that
raises ImportError, first on the path), a module skipped at collection fails it, and so does a
skipped test, but one marked ``system_ros``; without the declaration, the same skips are skips
that name the extra to install."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from tests.extras import EXTRAS_VAR

REPO = Path(__file__).resolve().parents[1]
CI_EXTRAS = "ros,dev,cluster,record,view"
"""What .ci/run installs and declares."""

HOOKS = (
    "from tests.extras import (pytest_collectreport, pytest_runtest_makereport,\n"
    "    pytest_sessionstart, pytest_terminal_summary)\n"
)
INI = "[pytest]\nmarkers =\n    ros: r\n    system_ros: s\n"


def removed(pytester: pytest.Pytester, module: str) -> str:
    """A folder with a package ``module`` that raises ImportError: first on PYTHONPATH, it
    stands for the distribution removed from the venv."""
    pkg = pytester.path / "removed" / module
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text(f"raise ImportError('{module} was removed from the venv')\n")
    return str(pkg.parent)


def run_real(pytester, monkeypatch, module: str, test_file: str, extras: str | None):
    """``pytest --collect-only tests/<test_file>`` of this checkout, its conftest included, with
    ``module`` removed and ``COTRANSPORT_EXTRAS=extras`` (None: unset)."""
    path = os.pathsep.join([removed(pytester, module), str(REPO)])
    monkeypatch.setenv("PYTHONPATH", path)
    if extras is None:
        monkeypatch.delenv(EXTRAS_VAR, raising=False)
    else:
        monkeypatch.setenv(EXTRAS_VAR, extras)
    return pytester.run(
        sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
        "--rootdir", str(REPO), "-c", str(REPO / "pyproject.toml"), str(REPO / "tests" / test_file),
        timeout=240,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("module", "extra", "test_file"),
    [("rosbags", "record", "test_bag.py"), ("foxglove", "view", "test_view.py"),
     ("websockets", "dev", "test_view.py")],
)  # fmt: skip
def test_under_ci_a_removed_extra_fails_the_run_instead_of_skipping(
    pytester, monkeypatch, module, extra, test_file
):
    result = run_real(pytester, monkeypatch, module, test_file, CI_EXTRAS)
    out = result.stdout.str() + result.stderr.str()
    assert result.ret == pytest.ExitCode.USAGE_ERROR, out
    assert f"the {extra!r} extra is installed" in out and f"{module} was removed" in out, out
    # declared without that extra, the module-level skip itself fails the collection
    others = ",".join(e for e in CI_EXTRAS.split(",") if e != extra)
    result = run_real(pytester, monkeypatch, module, test_file, others)
    out = result.stdout.str() + result.stderr.str()
    assert result.ret == pytest.ExitCode.INTERRUPTED, out  # a collection error
    assert "skipped at collection although COTRANSPORT_EXTRAS" in out, out
    assert f"{module} was removed" in out, out


def test_without_the_declaration_a_removed_extra_is_a_skip_that_names_it(pytester, monkeypatch):
    result = run_real(pytester, monkeypatch, "rosbags", "test_bag.py", None)
    out = result.stdout.str() + result.stderr.str()
    assert result.ret in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED), out
    assert "SKIPPED" in out and "needs the 'record' extra" in out, out
    assert "rosbags was removed" in out, out


SKIPPING = """
import pytest

@pytest.mark.ros
def test_ros_skip():
    pytest.skip("no DDS here")

def test_plain_skip():
    pytest.skip("no tool here")

@pytest.mark.system_ros
def test_system_skip():
    pytest.skip("no tf2_msgs here")

@pytest.mark.xfail(strict=True, reason="known")
def test_expected_failure():
    assert False

def test_passes():
    pass
"""


def test_under_ci_every_skip_fails_but_a_system_ros_one(pytester, monkeypatch):
    pytester.makeconftest(HOOKS)
    pytester.makeini(INI)
    pytester.makepyfile(test_skips=SKIPPING)
    monkeypatch.setenv(EXTRAS_VAR, CI_EXTRAS)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=2, skipped=1, xfailed=1)
    out = result.stdout.str()
    assert "skips: 1 system_ros" in out and "any skip but a system_ros one fails" in out, out
    failed = {line.split("::")[1].split()[0] for line in out.splitlines() if "FAILED" in line}
    assert failed == {"test_ros_skip", "test_plain_skip"}, out


def test_without_the_declaration_only_a_ros_skip_fails_and_only_with_the_ros_wheels(
    pytester, monkeypatch
):
    from tests.extras import ros_wheels_installed

    pytester.makeconftest(HOOKS)
    pytester.makeini(INI)
    pytester.makepyfile(test_skips=SKIPPING)
    monkeypatch.delenv(EXTRAS_VAR, raising=False)
    result = pytester.runpytest("-p", "no:cacheprovider")
    if ros_wheels_installed():
        result.assert_outcomes(passed=1, failed=1, skipped=2, xfailed=1)
    else:
        result.assert_outcomes(passed=1, skipped=3, xfailed=1)
    assert "COTRANSPORT_EXTRAS not set: skips are allowed" in result.stdout.str()


def test_a_module_skipped_at_collection_fails_under_ci(pytester, monkeypatch):
    pytester.makeconftest(HOOKS)
    pytester.makeini(INI)
    pytester.makepyfile(
        test_gone="import pytest\npytest.importorskip('no_such_module_here')\n"
        "def test_never():\n    pass\n"
    )
    monkeypatch.setenv(EXTRAS_VAR, CI_EXTRAS)
    result = pytester.runpytest("-p", "no:cacheprovider")
    assert result.ret == pytest.ExitCode.INTERRUPTED
    result.stdout.fnmatch_lines(["*skipped at collection although COTRANSPORT_EXTRAS*"])
    monkeypatch.delenv(EXTRAS_VAR)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(skipped=1)
