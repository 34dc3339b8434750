"""docker/Dockerfile without a Docker engine: hadolint (the real binary) finds nothing, the
stages hold what they should in the order that keeps the dependency layers cached, the build
context leaves out what it should, and the helper scripts the build runs do what it needs.
What only an engine can show (the image builds and runs) is in docs/deploy.md."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.deploy_tools import REPO, hadolint_binary

DOCKERFILE = REPO / "docker" / "Dockerfile"
HADOLINT_CONFIG = REPO / ".hadolint.yaml"


@dataclass
class Stage:
    base: str
    name: str | None
    instructions: list[tuple[str, str]] = field(default_factory=list)

    def runs(self) -> list[str]:
        return [args for op, args in self.instructions if op == "RUN"]

    def index(self, op: str, contains: str) -> int:
        """The position of the first ``op`` instruction whose arguments contain ``contains``."""
        for k, (o, args) in enumerate(self.instructions):
            if o == op and contains in args:
                return k
        raise AssertionError(f"no {op} with {contains!r} in the stage {self.name or self.base}")


def _instructions(text: str) -> list[tuple[str, str]]:
    """(instruction, arguments): continuation lines joined, comments dropped."""
    lines = [ln for ln in text.splitlines() if not ln.lstrip().startswith("#")]
    joined = "\n".join(lines).replace("\\\n", " ")
    out = []
    for line in joined.splitlines():
        if line.strip():
            op, _, args = line.strip().partition(" ")
            out.append((op.upper(), " ".join(args.split())))
    return out


def _stages(text: str) -> tuple[list[tuple[str, str]], list[Stage]]:
    """The instructions before the first FROM, and the stages."""
    head: list[tuple[str, str]] = []
    stages: list[Stage] = []
    for op, args in _instructions(text):
        if op == "FROM":
            base, _, name = args.partition(" AS ")
            stages.append(Stage(base.strip(), name.strip() or None))
        elif stages:
            stages[-1].instructions.append((op, args))
        else:
            head.append((op, args))
    return head, stages


HEAD, STAGES = _stages(DOCKERFILE.read_text())


# -- hadolint ------------------------------------------------------------------------------------
def _hadolint(path: Path) -> tuple[int, list[dict]]:
    cmd = [hadolint_binary(), "--config", str(HADOLINT_CONFIG), "--format", "json", str(path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    return done.returncode, json.loads(done.stdout or "[]")


def test_hadolint_finds_nothing_in_the_dockerfile():
    code, findings = _hadolint(DOCKERFILE)
    assert findings == [] and code == 0, findings


def test_hadolint_reports_what_it_should(tmp_path):
    """The check can fail: an untagged base, ``cd`` in a RUN and ``source`` in sh are found."""
    bad = tmp_path / "Dockerfile"
    bad.write_text("FROM ubuntu\nRUN cd /tmp && source /opt/ros/jazzy/setup.bash\n")
    code, findings = _hadolint(bad)
    assert code != 0
    assert {"DL3006", "DL3003", "SC3046"} <= {f["code"] for f in findings}, findings


def test_every_ignored_hadolint_rule_says_why():
    config = yaml.safe_load(HADOLINT_CONFIG.read_text())
    assert config["failure-threshold"] == "info"  # warnings and infos fail too
    lines = HADOLINT_CONFIG.read_text().splitlines()
    for rule in config.get("ignored", []):
        at = lines.index(f"  - {rule}")
        comment = []
        for line in reversed(lines[:at]):
            if not line.strip().startswith("#"):
                break
            comment.insert(0, line.strip().lstrip("# "))
        reason = " ".join(comment)
        assert reason.startswith(f"{rule},") and len(reason) > 60, (rule, reason)


# -- the stages ----------------------------------------------------------------------------------
def test_two_stages_and_only_what_runs_in_the_last():
    assert ("ARG", "ROS_DISTRO=jazzy") in HEAD
    build, final = STAGES
    assert (build.base, build.name) == ("ros:${ROS_DISTRO}-ros-base", "build")
    assert (final.base, final.name) == ("ros:${ROS_DISTRO}-ros-core", None)
    for run in final.runs():  # no build or dev tools, no package installed with pip
        for word in ("pip install", "colcon", "rosdep", "pytest", "[dev", "build-essential"):
            assert word not in run, (word, run)
    copied = [args for op, args in final.instructions if op == "COPY" and "--from=" in args]
    sources = {args.split()[1] for args in copied}
    assert all(args.startswith("--from=build ") for args in copied)
    assert sources == {"/opt/cotransport/apt-packages.txt", "/opt/cotransport/venv",
                       "/opt/cotransport/install"}  # fmt: skip
    text = DOCKERFILE.read_text()
    assert "--break-system-packages" not in " ".join(op + args for op, args in _instructions(text))


def test_the_project_goes_into_a_venv_that_sees_apts_packages_and_pins_them():
    build, _ = STAGES
    pips = [r for r in build.runs() if "pip install" in r]
    assert len(pips) == 1
    assert pips[0].startswith("python3 -m venv --system-site-packages venv && ")
    assert (
        "venv/bin/pip install --constraint constraints.txt --requirement requirements.txt"
        in (pips[0])
    )
    assert "requirements.py --constraints src/setup.cfg record" in pips[0]
    assert "requirements.py src/setup.cfg record" in pips[0]  # no dev extra
    colcon = next(r for r in build.runs() if "colcon" in r)
    assert "venv/bin/python -m colcon" in colcon and "--symlink-install" not in colcon


def test_the_dependency_layers_come_before_the_code():
    """A change of the code (COPY . src/) leaves the rosdep, apt and pip layers cached: only
    the files that name the dependencies are copied before them."""
    build, final = STAGES
    deps = build.index("COPY", "package.xml rosdep.yaml setup.cfg")
    apt = build.index("RUN", "rosdep-apt-packages.sh")
    pip = build.index("RUN", "pip install")
    code = build.index("COPY", ". src/")
    assert deps < apt < pip < code < build.index("RUN", "colcon")
    early = [args for op, args in build.instructions[:code] if op == "COPY"]
    assert early == ["package.xml rosdep.yaml setup.cfg src/",
                     "docker/rosdep-apt-packages.sh docker/requirements.py docker/"]  # fmt: skip
    # the final stage: apt and the venv before the install tree, which changes with the code
    assert final.index("RUN", "apt-get install") < final.index("COPY", "/opt/cotransport/venv")
    assert final.index("COPY", "/opt/cotransport/venv") < final.index(
        "COPY", "/opt/cotransport/install"
    )


def test_the_image_runs_as_a_user_and_checks_itself_at_build_time():
    _, final = STAGES
    users = [k for k, (op, _) in enumerate(final.instructions) if op == "USER"]
    assert users, "no USER: the containers would run as root"
    user = final.instructions[users[-1]][1]
    assert user.split(":")[0] not in ("root", "0"), user
    checks = final.index("RUN", "--compile-only")
    assert users[-1] < checks  # the kernels are compiled as the user that runs them
    run = final.instructions[checks][1]
    for step in ('export PATH="${VIRTUAL_ENV}/bin:${PATH}"',
                 'test "$(command -v ros2)" = "${VIRTUAL_ENV}/bin/ros2"',
                 "python3 -m cotransport_sim.run --compile-only",
                 "ros2 launch cotransport bringup.launch.py --print",
                 "ros2 launch cotransport bringup.launch.py --show-args",
                 "ros2 run cotransport cotransport-sim --help",
                 "ros2 run cotransport cotransport-agent --help"):  # fmt: skip
        assert step in run, step
    env = " ".join(args for op, args in final.instructions if op == "ENV")
    assert "NUMBA_CACHE_DIR=" in env and "PATH=/opt/cotransport/venv/bin:" in env
    assert ("ENTRYPOINT", '["/entrypoint.sh"]') in final.instructions


def test_the_entrypoint_sources_ros_and_the_install_and_runs_each_command():
    entry = (REPO / "docker" / "entrypoint.sh").read_text()
    assert 'source "/opt/ros/${ROS_DISTRO}/setup.bash"' in entry
    assert "source /opt/cotransport/install/setup.bash" in entry
    # sourcing ROS puts its bin/ first: the venv's python3 and ros2 must come back in front
    assert entry.index('export PATH="${VIRTUAL_ENV:?}/bin:${PATH}"') > entry.index(
        "source /opt/cotransport/install/setup.bash"
    )
    for word, target in (("launch", "python3 -m cotransport_sim.launch"),
                         ("sim", "ros2 run cotransport cotransport-sim"),
                         ("agent", "ros2 run cotransport cotransport-agent")):  # fmt: skip
        assert re.search(rf"^\s*{word}\) shift; exec {target} \"\$@\"", entry, re.M), word


def test_the_scripts_the_image_runs_are_executable():
    import os

    for script in ("docker/entrypoint.sh", "docker/rosdep-apt-packages.sh"):
        assert os.access(REPO / script, os.X_OK), script


def test_the_image_compiles_the_kernels_with_a_command_that_runs():
    """The build's ``--compile-only`` compiles and exits without running a scene."""
    done = subprocess.run([sys.executable, "-m", "cotransport_sim.run", "--compile-only"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("compiled the kernels in "), done.stdout


# -- the build context ---------------------------------------------------------------------------
def _dockerignore_regexes() -> list[re.Pattern]:
    """.dockerignore's patterns as Docker reads them: each matches a path relative to the
    context, or a folder that holds it; ``*`` stays within a path element, ``**`` spans any."""
    out = []
    for line in (REPO / ".dockerignore").read_text().splitlines():
        pattern = line.strip()
        if not pattern or pattern.startswith("#"):
            continue
        assert not pattern.startswith("!"), "exceptions are not modelled here"
        regex = re.escape(pattern.strip("/"))
        regex = regex.replace(r"\*\*/", "(?:.*/)?").replace(r"\*\*", ".*")
        regex = regex.replace(r"\*", "[^/]*").replace(r"\?", "[^/]")
        out.append(re.compile(f"{regex}(?:/.*)?"))
    return out


def _ignored(path: str) -> bool:
    return any(r.fullmatch(path) for r in _dockerignore_regexes())


def test_the_build_context_holds_the_package_and_leaves_the_rest_out():
    needed = ["package.xml", "rosdep.yaml", "setup.cfg", "setup.py", "pyproject.toml",
              "resource/cotransport", "launch/bringup.launch.py", "config/default.yaml",
              "config/cotransport.rviz", "docker/Dockerfile", "docker/entrypoint.sh",
              "docker/requirements.py", "docker/rosdep-apt-packages.sh"]  # fmt: skip
    for top in ("cotransport_sim", "cotransport_agent", "cotransport_msgs_py", "config"):
        needed += [p.relative_to(REPO).as_posix() for p in (REPO / top).iterdir()
                   if p.is_file() and p.suffix != ".pyc"]  # fmt: skip
    assert [p for p in needed if _ignored(p)] == []
    left_out = [".git/HEAD", "runs/demo/metrics.json", "cotransport_sim/__pycache__/run.pyc",
                ".venv/bin/python", "venv27/bin/python", "cotransport.egg-info/PKG-INFO",
                "build/cotransport/setup.py", "install/setup.bash", "log/latest",
                "docker/sros2/keystore/private/ca.key.pem", "tests/test_docker.py",
                "docs/deploy.md", "README.md", "docker/params/leader.yaml",
                "docker/compose.yaml", ".pytest_cache/v", ".hypothesis/x"]  # fmt: skip
    assert [p for p in left_out if not _ignored(p)] == []


# -- the scripts the build runs --------------------------------------------------------------------
def _requirements_module():
    spec = importlib.util.spec_from_file_location("requirements", REPO / "docker/requirements.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_requirements_py_gives_setup_cfgs_requirements_and_pins_what_is_installed():
    def run(*args: str) -> list[str]:
        done = subprocess.run([sys.executable, "docker/requirements.py", *args], cwd=REPO,
                              capture_output=True, text=True, check=True)  # fmt: skip
        return done.stdout.split()

    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    want = (
        cfg["options"]["install_requires"].split() + cfg["options.extras_require"]["record"].split()
    )
    assert run("setup.cfg", "record") == want
    pins = run("--constraints", "setup.cfg", "record")
    assert f"numpy=={np.__version__}" in pins
    assert all(re.fullmatch(r"[A-Za-z0-9_.-]+==[0-9][^ ]*", p) for p in pins), pins
    module = _requirements_module()
    assert module.constraints(["numpy>=1.0"]) == [f"numpy=={np.__version__}"]
    assert module.constraints(["numpy>=999.0"]) == []  # too old here: left to pip
    assert module.constraints(["surely-not-installed-here>=1"]) == []
    with pytest.raises(ValueError, match="NAME>=FLOOR"):
        module.constraints(["numpy"])
