"""The ROS package built the way a ROS user builds it: colcon (pip's colcon-common-extensions)
in a temporary workspace, with and without ``--symlink-install``, then used through the
workspace's own ``install/setup.bash``, from outside the checkout: what ``ros2 run`` and
``ros2 launch`` look for is there, the executables run, and the installed package finds its
config in its share directory."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from tests.deploy_tools import REPO, clean_env, colcon

MODES = {"copy": [], "symlink": ["--symlink-install"]}
EXECUTABLES = ("cotransport-sim", "cotransport-agent", "cotransport-launch")
SHARE_FILES = ("package.xml", "launch/bringup.launch.py", "config/default.yaml",
               "config/cotransport.rviz")  # fmt: skip


@dataclass
class Workspace:
    mode: str
    root: Path
    env: dict[str, str]
    """The environment after ``source install/setup.bash``."""

    @property
    def prefix(self) -> Path:
        return self.root / "install" / "cotransport"

    @property
    def share(self) -> Path:
        return self.prefix / "share" / "cotransport"

    def run(self, args: list[str], **kw) -> subprocess.CompletedProcess:
        """``args`` in the sourced environment, from a folder outside the checkout."""
        return subprocess.run(
            args, env=self.env, cwd=self.root, capture_output=True, text=True, timeout=120, **kw
        )


def _build(root: Path, mode: str) -> Workspace:
    cmd = [*colcon(), "--log-base", str(root / "log"), "build", "--base-paths", str(REPO),
           "--build-base", str(root / "build"), "--install-base", str(root / "install"),
           *MODES[mode]]  # fmt: skip
    env = clean_env(COLCON_HOME=str(root / "colcon-home"))  # no user's colcon defaults
    built = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stdout + built.stderr
    assert "Finished <<< cotransport" in built.stdout, built.stdout
    sourced = subprocess.run(
        ["bash", "-c", f'source "{root}/install/setup.bash" && env -0'],
        env=clean_env(),
        capture_output=True,
        check=True,
    )
    env = dict(line.split("=", 1) for line in sourced.stdout.decode().split("\0") if "=" in line)
    return Workspace(mode, root, env)


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    """One build per mode for the whole module, made when a test first needs it."""
    cache: dict[str, Workspace] = {}

    def get(mode: str) -> Workspace:
        if mode not in cache:
            cache[mode] = _build(tmp_path_factory.mktemp(f"colcon-{mode}"), mode)
        return cache[mode]

    return get


@pytest.fixture(params=list(MODES))
def workspace(request, builds) -> Workspace:
    return builds(request.param)


def test_the_install_tree_has_what_ros2_run_and_ros2_launch_look_for(workspace):
    prefix = str(workspace.prefix)
    assert prefix in workspace.env["AMENT_PREFIX_PATH"].split(":")
    assert (workspace.prefix / "share/ament_index/resource_index/packages/cotransport").is_file()
    for name in SHARE_FILES:
        path = workspace.share / name
        assert path.is_file(), path
        assert path.read_bytes() == (REPO / name).read_bytes()
        # --symlink-install links the files back to the checkout; a plain build copies them
        assert path.is_symlink() == (workspace.mode == "symlink"), path
    for exe in EXECUTABLES:  # ros2 run's lookup: <prefix>/lib/<package>/<executable>
        assert (workspace.prefix / "lib" / "cotransport" / exe).is_file(), exe


@pytest.mark.parametrize("exe", ["cotransport-sim", "cotransport-agent"])
def test_the_installed_executables_run(workspace, exe):
    done = workspace.run([str(workspace.prefix / "lib" / "cotransport" / exe), "--help"])
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: {exe} [--ros-args"), done.stdout
    first = "ROS 2 simulator node" if exe == "cotransport-sim" else "ROS 2 node of one agent"
    assert first in done.stdout


PROBE = """import json, cotransport_agent.node, cotransport_sim.scenario as s
print(json.dumps({"config": str(s.DEFAULT_CONFIG), "agent": cotransport_agent.node.__file__}))"""


def test_the_installed_package_finds_its_config_in_the_share_directory(workspace):
    """Imported through the sourced workspace (the checkout not on the path, another working
    directory), the package's default config is the one in share/ (ament index), and its
    modules are the workspace's: a copy in install/ or, with --symlink-install, build/'s links
    to the checkout."""
    done = workspace.run([sys.executable, "-c", PROBE])
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    assert Path(got["config"]) == workspace.share / "config" / "default.yaml"
    agent = Path(got["agent"])
    if workspace.mode == "copy":
        assert agent.is_relative_to(workspace.prefix / "lib"), agent
    else:
        assert agent.is_relative_to(workspace.root / "build" / "cotransport"), agent
        assert agent.resolve() == REPO / "cotransport_agent" / "node.py"


@pytest.mark.ros
def test_an_agent_started_from_the_installed_tree_reads_the_config_in_share(builds, processes):
    """The installed launcher (lib/cotransport/cotransport-launch, no --config) runs the
    system from a plain build. The installed default.yaml is changed to give follower_1 a
    second laser, which the checkout's does not have: follower_1's node, started from the
    installed tree, reports two lasers, so its parameters came from share/. The kernels run
    uncompiled (NUMBA_DISABLE_JIT): the installed tree has no numba cache, and compiling it
    (25 s) would prove nothing about where the files are."""
    ws = builds("copy")
    installed = ws.share / "config" / "default.yaml"
    original = installed.read_text()
    doc = yaml.safe_load(original)
    follower_1 = doc["agents"][1]
    assert len(follower_1["lasers"]) == 1
    follower_1["lasers"].append({**follower_1["lasers"][0], "mount": [0.0, 0.4, 0.0]})
    installed.write_text(yaml.safe_dump(doc, sort_keys=False))
    out = ws.root / "run"
    try:
        proc = processes.start(
            [str(ws.prefix / "lib/cotransport/cotransport-launch"), "--duration", "0.2",
             "--out", str(out), "--quiet", "--no-report"],
            env={**ws.env, "NUMBA_DISABLE_JIT": "1"},
            cwd=ws.root,
        )  # fmt: skip
        proc.wait(timeout=180)
        stdout, stderr = proc.stdout.read(), proc.stderr.read()
    finally:
        installed.write_text(original)
    assert proc.returncode == 0, stderr
    assert stdout.startswith("completed: 0.20 s simulated"), stdout
    log = (out / "logs" / "follower_1.log").read_text()
    assert "follower follower_1: 2 laser(s)" in log, log
    params = yaml.safe_load((out / "params" / "follower_1.yaml").read_text())
    assert params["/follower_1/controller"]["ros__parameters"]["lasers.count"] == 2
