"""package.xml against rosdep and against the code: every key resolves for ubuntu:noble /
jazzy with the real rosdep and the public database (offline, ``../shared/rosdep``) plus the
project's rosdep.yaml; every import of the package has a key (an AST scan), and every
non-ROS import a pip requirement in setup.cfg."""

from __future__ import annotations

import ast
import configparser
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from catkin_pkg.package import parse_package

from tests.deploy_tools import REPO, clean_env, rosdep_data, rosdep_script

PACKAGE = parse_package(REPO / "package.xml")
EXEC_KEYS = [d.name for d in PACKAGE.exec_depends]
ALL_KEYS = sorted({d.name for kind in ("build", "buildtool", "build_export", "exec", "test", "doc")
                   for d in getattr(PACKAGE, f"{kind}_depends")})  # fmt: skip
OWN_KEYS = yaml.safe_load((REPO / "rosdep.yaml").read_text())
SETUP = configparser.ConfigParser()
SETUP.read(REPO / "setup.cfg")

ROS_IMPORTS = {name: name for name in (
    "rclpy", "rcl_interfaces", "launch", "launch_ros", "builtin_interfaces", "diagnostic_msgs",
    "geometry_msgs", "nav_msgs", "rosgraph_msgs", "sensor_msgs", "simulation_interfaces",
    "std_msgs", "std_srvs", "tf2_msgs", "visualization_msgs",
)}  # fmt: skip
"""ROS packages: the import is the package, and the package is its rosdep key."""
PYTHON_IMPORTS = {  # import: (rosdep key, pip distribution in setup.cfg, extra or "" for core)
    "numpy": ("python3-numpy", "numpy", ""),
    "scipy": ("python3-scipy", "scipy", ""),
    "yaml": ("python3-yaml", "pyyaml", ""),
    "PIL": ("python3-pil", "pillow", ""),
    "tqdm": ("python3-tqdm", "tqdm", ""),
    "daqp": ("python3-daqp-pip", "daqp", ""),
    "matplotlib": ("python3-matplotlib-pip", "matplotlib", ""),
    "numba": ("python3-numba-pip", "numba", ""),
    "osqp": ("python3-osqp-pip", "osqp", ""),
    "pydantic": ("python3-pydantic-pip", "pydantic", ""),
    "pymunk": ("python3-pymunk-pip", "pymunk", ""),
    "rosbags": ("python3-rosbags-pip", "rosbags", "record"),
}
OPTIONAL_IMPORTS = {"distributed": "cluster", "foxglove": "view"}
"""pip extras that are no ROS dependency: sweeps on a Dask cluster and the live Foxglove view
(no rosdep key has either). Their imports must stay inside functions, so that a ROS install
without them imports every module."""
SOURCES = ("cotransport_sim", "cotransport_agent", "cotransport_msgs_py", "launch")
OWN = {"cotransport_sim", "cotransport_agent", "cotransport_msgs_py"}


def _requirements(text: str) -> dict[str, str]:
    """``{distribution: requirement}`` of a setup.cfg requirement list."""
    out = {}
    for line in text.split("\n"):
        if line.strip():
            out[re.split(r"[\[<>=!~ ]", line.strip(), maxsplit=1)[0].lower()] = line.strip()
    return out


INSTALL_REQUIRES = _requirements(SETUP["options"]["install_requires"])
EXTRAS = {k: _requirements(v) for k, v in SETUP["options.extras_require"].items()}


# -- rosdep --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rosdep(tmp_path_factory):
    """rosdep with the public database (offline) and rosdep.yaml as its sources, updated into
    a temporary ROS_HOME: the way a Jazzy user's rosdep resolves package.xml."""
    data, script = rosdep_data(), rosdep_script()
    tmp = tmp_path_factory.mktemp("rosdep")
    sources = tmp / "sources.list.d"
    sources.mkdir()
    (sources / "10-cotransport.list").write_text(f"yaml file://{REPO / 'rosdep.yaml'}\n")
    (sources / "20-default.list").write_text(
        f"yaml file://{data / 'base.yaml'}\nyaml file://{data / 'python.yaml'}\n"
    )
    env = clean_env(
        ROSDEP_SOURCE_PATH=str(sources),
        ROSDISTRO_INDEX_URL=f"file://{data / 'index-v4.yaml'}",
        ROS_HOME=str(tmp / "ros"),
        ROS_PYTHON_VERSION="3",
        PIP_BREAK_SYSTEM_PACKAGES="1",  # what rosdep's pip keys need on noble (PEP 668)
    )
    update = subprocess.run([script, "update", "--rosdistro", "jazzy"], env=env,
                            capture_output=True, text=True, timeout=300)  # fmt: skip
    assert update.returncode == 0, update.stdout + update.stderr

    def run(*args: str) -> subprocess.CompletedProcess:
        cmd = [script, *args, "--rosdistro", "jazzy", "--os", "ubuntu:noble"]
        return subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=300)

    run.env = env | {"PATH": f"{Path(script).parent}:{env['PATH']}"}
    return run


def test_rosdep_resolves_every_key_of_package_xml_for_noble_jazzy(rosdep):
    done = rosdep("resolve", *ALL_KEYS)
    resolved = set(re.findall(r"^#ROSDEP\[(.+)\]\n#(?:apt|pip)\n\S", done.stdout, re.M))
    unresolved = set(ALL_KEYS) - resolved
    assert not unresolved, f"rosdep cannot resolve {sorted(unresolved)}: {done.stderr}"
    assert done.returncode == 0, done.stderr
    # what a user runs: nothing left unresolved, the ROS packages from apt, Python from pip
    # where Ubuntu's is missing or too old (with setup.cfg's floor)
    install = rosdep("install", "--from-paths", ".", "--ignore-src", "--simulate", "-y",
                     "--reinstall")  # fmt: skip
    assert install.returncode == 0, install.stdout + install.stderr
    for name in ROS_IMPORTS:
        assert f"apt-get install -y ros-jazzy-{name.replace('_', '-')}\n" in install.stdout
    for key, pip_name, _ in PYTHON_IMPORTS.values():
        if key in OWN_KEYS:
            assert f"pip3 install -U -I {INSTALL_REQUIRES[pip_name]}\n" in install.stdout, key
    assert "apt-get install -y python3-pydantic\n" not in install.stdout  # 1.10 on noble


def test_the_images_apt_packages_are_package_xmls(rosdep):
    """docker/rosdep-apt-packages.sh, which the Dockerfile runs, gives the apt packages of
    package.xml's exec_depends: every ROS package and Ubuntu's Python packages, no pip key, no
    test dependency."""
    done = subprocess.run(
        ["bash", "docker/rosdep-apt-packages.sh", ".", "--rosdistro", "jazzy", "--os",
         "ubuntu:noble"], cwd=REPO, env=rosdep.env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    want = {f"ros-jazzy-{name.replace('_', '-')}" for name in ROS_IMPORTS}
    want |= {key for key, _, _ in PYTHON_IMPORTS.values() if not key.endswith("-pip")}
    assert done.stdout.splitlines() == sorted(want)


def test_the_projects_rosdep_keys_are_pip_keys_with_setup_cfgs_requirements():
    """rosdep.yaml only adds what the public database lacks (a key it gains later shows up
    here), each key a pip package with setup.cfg's requirement, floor included."""
    data = rosdep_data()
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # python.yaml is 10k lines
    public = set(yaml.load((data / "base.yaml").read_text(), Loader=loader)) | set(
        yaml.load((data / "python.yaml").read_text(), Loader=loader)
    )
    assert not set(OWN_KEYS) & public, "keys the public rosdep database now has"
    for key, rules in OWN_KEYS.items():
        assert key.startswith("python3-") and key.endswith("-pip"), key
        assert set(rules) == {"debian", "ubuntu"}, key
        (requirement,) = {tuple(rule["pip"]["packages"]) for rule in rules.values()}
        (dist,) = _requirements("\n".join(requirement))
        assert requirement == (INSTALL_REQUIRES[dist],), key
        assert key in EXEC_KEYS, f"{key} is in rosdep.yaml but not in package.xml"


def test_package_xml_follows_the_ament_python_template():
    """As ``ros2 pkg create --build-type ament_python`` makes it: no dependency on
    ament_python (rosdep has no key for it), the build type in the export; the version is
    setup.py's (setup.py reads it from here)."""
    PACKAGE.validate()
    assert PACKAGE.get_build_type() == "ament_python"
    assert "ament_python" not in {d.name for d in PACKAGE.build_depends + PACKAGE.buildtool_depends
                                  + PACKAGE.exec_depends}  # fmt: skip
    version = subprocess.run([sys.executable, "setup.py", "--version"], cwd=REPO,
                             capture_output=True, text=True, check=True)  # fmt: skip
    assert version.stdout.strip().splitlines()[-1] == PACKAGE.version


# -- imports -------------------------------------------------------------------------------------
def imports_of(root: Path, tops=SOURCES) -> dict[str, list[tuple[str, bool]]]:
    """Every top-level module imported under ``root/<top>``: ``{module: [(file, at module
    level)]}`` (relative imports are the package's own)."""
    found: dict[str, list[tuple[str, bool]]] = {}
    for top in tops:
        for path in sorted((root / top).rglob("*.py")):
            tree = ast.parse(path.read_text())
            module_level = {id(n) for n in tree.body}
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    entry = (path.relative_to(root).as_posix(), id(node) in module_level)
                    found.setdefault(name.split(".")[0], []).append(entry)
    return found


def coverage_problems(imports: dict[str, list[tuple[str, bool]]]) -> list[str]:
    """What package.xml or setup.cfg misses for these imports (empty: nothing)."""
    problems = []
    for module in sorted(set(imports) - set(sys.stdlib_module_names) - OWN):
        where = imports[module][0][0]
        if module in ROS_IMPORTS:
            if ROS_IMPORTS[module] not in EXEC_KEYS:
                problems.append(f"{module} ({where}): no <exec_depend>{ROS_IMPORTS[module]}")
        elif module in PYTHON_IMPORTS:
            key, dist, extra = PYTHON_IMPORTS[module]
            if key not in EXEC_KEYS:
                problems.append(f"{module} ({where}): no <exec_depend>{key}")
            if dist not in (EXTRAS[extra] if extra else INSTALL_REQUIRES):
                problems.append(f"{module} ({where}): {dist} not in setup.cfg")
        elif module in OPTIONAL_IMPORTS:
            if any(top for _, top in imports[module]):
                problems.append(f"{module} ({where}): an optional extra imported at module level")
            if module not in EXTRAS.get(OPTIONAL_IMPORTS[module], {}) and not EXTRAS.get(
                OPTIONAL_IMPORTS[module]
            ):
                problems.append(f"{module}: no extra {OPTIONAL_IMPORTS[module]} in setup.cfg")
        else:
            problems.append(f"{module} ({where}): no rosdep key covers this import")
    return problems


IMPORTS = imports_of(REPO)


def test_every_import_has_a_key_in_package_xml_and_a_pip_requirement():
    assert {"rclpy", "numpy", "launch_ros", "pymunk", "foxglove"} <= set(IMPORTS)  # seen
    assert "cotransport_agent/qp.py" in {f for f, _ in IMPORTS["daqp"]}
    assert coverage_problems(IMPORTS) == []


def test_every_key_of_package_xml_is_imported():
    """No stale key: each exec_depend is imported by the package."""
    used = {ROS_IMPORTS[m] for m in IMPORTS if m in ROS_IMPORTS}
    used |= {PYTHON_IMPORTS[m][0] for m in IMPORTS if m in PYTHON_IMPORTS}
    assert set(EXEC_KEYS) == used, set(EXEC_KEYS) ^ used


def test_an_uncovered_import_is_found(tmp_path):
    pkg = tmp_path / "cotransport_sim"
    pkg.mkdir()
    (pkg / "a.py").write_text("import requests\nimport foxglove\n\ndef f():\n    import numpy\n")
    problems = coverage_problems(imports_of(tmp_path, ("cotransport_sim",)))
    assert problems == [
        "foxglove (cotransport_sim/a.py): an optional extra imported at module level",
        "requests (cotransport_sim/a.py): no rosdep key covers this import",
    ]
