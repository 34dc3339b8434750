"""Scenario configuration: the default file, each agent's own knowledge, and errors a user sees.

Malformed files go through a real subprocess: exit code 2 and exactly one stderr line
``config error: <key.path>: <rule>`` naming the offending key, no traceback.
"""

from __future__ import annotations

import copy
import math
import os
import re
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
import yaml

from cotransport_sim.scenario import (
    CONFIG_DIR,
    DEFAULT_CONFIG,
    ConfigError,
    Scenario,
    load_scenario,
    scenario_from_dict,
)

REPO = Path(__file__).resolve().parent.parent
BASE: dict[str, Any] = yaml.safe_load(DEFAULT_CONFIG.read_text())
LINE = re.compile(r"config error: (?P<path>\S+): (?P<rule>.+)")


def base() -> dict[str, Any]:
    return copy.deepcopy(BASE)


# -- the default scenario --------------------------------------------------------------------------
def test_default_config_loads():
    sc = load_scenario(DEFAULT_CONFIG)
    assert isinstance(sc, Scenario)
    assert sc.name == BASE["name"]
    assert sc.seed == BASE["seed"]
    assert sc.agent_names() == ["leader", "follower_1", "follower_2", "follower_3"]
    assert [a.role for a in sc.agents] == ["leader", "follower", "follower", "follower"]
    timing = BASE["timing"]
    assert sc.timing.substeps == round(timing["physics_hz"] / timing["control_hz"])
    assert sc.load.mass == BASE["load"]["mass"]
    shape = BASE["load"]["shape"]
    assert sc.load.moment() == pytest.approx(
        BASE["load"]["mass"] * (shape["width"] ** 2 + shape["height"] ** 2) / 12
    )
    assert len(sc.world.obstacles) == len(BASE["world"]["obstacles"])
    assert len(sc.world.moving_obstacles) == len(BASE["world"]["moving_obstacles"])
    assert sc.controller.follower.c1 == BASE["controller"]["follower"]["c1"]


def test_explicit_names_and_default_names_mix():
    data = base()
    data["agents"][2]["name"] = "rear"
    sc = scenario_from_dict(data)
    assert sc.agent_names() == ["leader", "follower_1", "rear", "follower_2"]
    assert set(sc.agent_configs()) == {"leader", "follower_1", "rear", "follower_2"}


def _contains(tree: Any, needle: Any) -> bool:
    """Whether ``needle`` (a tuple of floats) appears anywhere in a model dump."""
    if isinstance(tree, dict):
        return any(_contains(v, needle) for v in tree.values())
    if isinstance(tree, list | tuple):
        if len(tree) == len(needle) and all(
            isinstance(a, int | float) and math.isclose(a, b)
            for a, b in zip(tree, needle, strict=True)
        ):
            return True
        return any(_contains(v, needle) for v in tree)
    return False


def test_each_agent_config_holds_only_its_own_body():
    sc = load_scenario(DEFAULT_CONFIG)
    configs = sc.agent_configs()
    names = sc.agent_names()
    for i, name in enumerate(names):
        cfg = configs[name]
        spec = BASE["agents"][i]
        assert cfg.name == name
        assert cfg.role == spec["role"]
        assert cfg.team_size == 4
        assert cfg.control_hz == BASE["timing"]["control_hz"]
        assert [list(p) for p in cfg.attachments] == spec["attachments"]
        assert [list(las.mount) for las in cfg.lasers] == [
            las["mount"] for las in spec.get("lasers", [])
        ]
        dump = cfg.model_dump(exclude={"load"})  # the load model is common knowledge
        for j, other in enumerate(BASE["agents"]):
            if j == i:
                continue
            for point in other["attachments"]:
                assert not _contains(dump, tuple(point)), (name, "holds", other["attachments"])
            for las in other.get("lasers", []):
                assert not _contains(dump, tuple(las["mount"])), (name, "holds", las)
        assert cfg.load.mass == BASE["load"]["mass"]
        assert cfg.load.inertia == pytest.approx(sc.load.moment())
        assert [tuple(p) for p in cfg.load.protected_points] == sc.load.protected()
    assert configs["leader"].lasers == []
    assert configs["leader"].leader.trajectory is not None
    for i in (1, 2, 3):
        spec = BASE["agents"][i]["lasers"][0]
        las = configs[f"follower_{i}"].lasers[0]
        assert (las.beams, las.fov_deg) == (spec["beams"], spec["fov_deg"])


def test_followers_do_not_know_the_leaders_trajectory():
    configs = load_scenario(DEFAULT_CONFIG).agent_configs()
    for name in ("follower_1", "follower_2", "follower_3"):
        assert configs[name].leader.trajectory is None


def test_per_agent_controller_override_applies_to_that_agent_only():
    data = base()
    data["controller"]["follower"].update({"c1": 2.5, "k_a": 7.0})
    data["controller"]["follower"]["trust"] = {"enabled": True, "tau_max": 0.3}
    data["agents"][2]["controller"] = {"follower": {"c1": 3.5, "trust": {"enabled": False}}}
    configs = scenario_from_dict(data).agent_configs()
    assert configs["follower_2"].follower.c1 == 3.5
    assert configs["follower_2"].follower.trust.enabled is False
    # deep merge: the other fields of the scenario's follower section stay
    assert configs["follower_2"].follower.k_a == 7.0
    assert configs["follower_2"].follower.trust.tau_max == 0.3
    for name in ("follower_1", "follower_3"):
        assert configs[name].follower.c1 == 2.5
        assert configs[name].follower.trust.enabled is True


# -- malformed configurations, end to end ----------------------------------------------------------
Mutation = Callable[[dict[str, Any]], None]


def _set(path: list[Any], value: Any) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        node = d
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return mutate


def _delete(path: list[Any]) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        node = d
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]

    return mutate


def _both(*muts: Mutation) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        for m in muts:
            m(d)

    return mutate


def _xfail(reason: str):
    return pytest.mark.xfail(strict=True, reason=reason)


# id -> (mutation of the default data, or raw YAML text; accepted key paths; rule substring)
FILE = "<file>"  # stands for the scenario file's own path
BAD: list[Any] = [
    pytest.param(_set(["load", "mass"], -1.0), {"load.mass"}, "greater than 0", id="neg-mass"),
    pytest.param(
        _set(["agents", 1, "attachments"], [[0.15, 0.4], [0.15, 0.4]]),
        {"agents[1].attachments"},
        "coincide (eq. 24",
        id="coincident-attachments",
    ),
    pytest.param(
        _set(["timing", "physics_hz"], 1050),
        {"timing", "timing.physics_hz"},
        "multiple of control_hz",
        id="physics-not-multiple",
    ),
    pytest.param(
        _set(["timing", "physics_hz"], 50),
        {"timing", "timing.physics_hz"},
        "multiple of control_hz",
        id="physics-below-control",
    ),
    pytest.param(_set(["bogus"], 1), {"bogus"}, "not permitted", id="unknown-top-level-key"),
    pytest.param(
        _set(["agents", 2, "colour"], "red"),
        {"agents[2].colour"},
        "not permitted",
        id="unknown-agent-key",
    ),
    pytest.param(
        _set(["agents", 1, "role"], "leader"),
        {"agents[1].role", "agents"},
        "at most one agent may have role leader",
        id="two-leaders",
    ),
    pytest.param(
        _both(_set(["agents", 1, "name"], "bob"), _set(["agents", 2, "name"], "bob")),
        {"agents[2].name", "agents"},
        "unique",
        id="duplicate-names",
    ),
    pytest.param(
        _set(["agents", 2, "name"], "follower_1"),
        {"agents[2].name", "agents"},
        "unique",
        id="name-clashes-with-default",
    ),
    pytest.param(
        _set(["agents", 1, "name"], "load"),
        {"agents[1].name"},
        "invalid agent name",
        id="reserved-name",
    ),
    pytest.param(
        _set(["agents", 1, "role"], "boss"),
        {"agents[1].role"},
        "'leader' or 'follower'",
        id="bad-role",
    ),
    pytest.param(
        _set(["agents", 1, "lasers", 0, "range_min"], 4.0),
        {
            "agents[1].lasers[0]",
            "agents[1].lasers[0].range_min",
            "agents[1].lasers[0].range_max",
        },
        "range_min must be below range_max",
        id="laser-range-min-eq-max",
    ),
    pytest.param(
        _set(["agents", 3, "lasers", 0, "fov_deg"], 400),
        {"agents[3].lasers[0].fov_deg"},
        "360",
        id="laser-fov-over-360",
    ),
    pytest.param(
        _set(["agents", 1, "lasers", 0, "beams"], 0),
        {"agents[1].lasers[0].beams"},
        "greater than or equal to 1",
        id="laser-no-beams",
    ),
    pytest.param(
        _delete(["agents", 1, "lasers", 0, "mount"]),
        {"agents[1].lasers[0].mount"},
        "required",
        id="laser-without-mount",
    ),
    pytest.param(
        _set(["world", "obstacles", 1, "points"], [[0.0, 0.0], [1.0, 0.0]]),
        {"world.obstacles[1].points"},
        "at least 3",
        id="polygon-obstacle-2-points",
    ),
    pytest.param(
        _set(["world", "obstacles", 0, "points"], [[0.0, 0.0], [1.0, 0.0], [2.0, 2.0]]),
        {"world.obstacles[0].points"},
        "at most 2",
        id="segment-3-points",
    ),
    pytest.param(
        _set(["world", "obstacles", 0, "points"], [[1.0, 1.0], [1.0, 1.0]]),
        {"world.obstacles[0].points"},
        "coincide",
        id="zero-length-segment",
    ),
    pytest.param(
        _set(["world", "obstacles", 0, "type"], "blob"),
        {"world.obstacles[0]", "world.obstacles[0].type"},
        "'segment', 'polygon'",
        id="unknown-obstacle-type",
    ),
    pytest.param(
        _set(["world", "moving_obstacles", 0, "motion"], {"type": "constant_velocity"}),
        {"world.moving_obstacles[0].motion.velocity"},
        "required",
        id="constant-velocity-without-velocity",
    ),
    pytest.param(
        _set(["world", "bounds", "x_min"], 20),
        {"world.bounds", "world.bounds.x_min"},
        "x_min < x_max",
        id="bounds-order",
    ),
    pytest.param(
        _set(["load", "shape"], {"type": "polygon", "points": [[0, 0], [0, 1], [1, 1], [1, 0]]}),
        {"load.shape.points"},
        "counter-clockwise",
        id="clockwise-load",
    ),
    pytest.param(
        _set(
            ["load", "shape"],
            {"type": "polygon", "points": [[0, 0], [2, 0], [1, 0.3], [2, 1], [0, 1]]},
        ),
        {"load.shape.points"},
        "convex",
        id="non-convex-load",
    ),
    pytest.param(
        _set(["load", "shape", "width"], 0),
        {"load.shape.width"},
        "greater than 0",
        id="zero-width",
    ),
    pytest.param(
        _delete(["controller", "leader", "trajectory"]),
        {"agents[0].controller.leader.trajectory", "controller.leader.trajectory"},
        "trajectory",
        id="leader-without-trajectory",
    ),
    pytest.param(
        _set(["controller", "leader", "trajectory", "radius"], -3.0),
        {"controller.leader.trajectory.radius"},
        "greater than 0",
        id="negative-radius",
    ),
    pytest.param(
        "load: {mass: 1\nagents: [\n",
        {FILE},
        "invalid YAML at line",
        id="yaml-syntax-error",
    ),
    pytest.param(None, {FILE}, "cannot read file", id="missing-file"),
    pytest.param(
        "",
        {FILE},
        "mapping",
        id="empty-file",
    ),
    pytest.param(
        "- just\n- a list\n",
        {FILE},
        "mapping",
        id="top-level-list",
    ),
    pytest.param(
        _set(["load", "mass"], "heavy"), {"load.mass"}, "valid number", id="string-for-number"
    ),
    pytest.param(
        _set(["timing", "control_hz"], "fast"),
        {"timing.control_hz"},
        "valid number",
        id="string-for-rate",
    ),
    pytest.param(_set(["load", "mass"], math.nan), {"load.mass"}, "finite", id="nan-mass"),
    pytest.param(_set(["agents"], []), {"agents"}, "at least 1", id="no-agents"),
    pytest.param(_delete(["load"]), {"load"}, "required", id="no-load"),
    pytest.param(_set(["seed"], -1), {"seed"}, "greater than or equal to 0", id="negative-seed"),
    pytest.param(
        _set(["controller", "follower", "trust"], {"psi_min": 5.0, "psi_max": 1.0}),
        {
            "controller.follower.trust",
            "controller.follower.trust.psi_min",
            "controller.follower.trust.psi_max",
        },
        "psi_min must not exceed psi_max",
        id="psi-min-above-max",
    ),
    pytest.param(
        _set(["controller", "follower", "trust"], {"error_scale": {"x": 1.0}}),
        {"controller.follower.trust.error_scale.x", "controller.follower.trust.error_scale"},
        "'d', 'v' or 'omega'",
        id="bad-error-scale-key",
    ),
    pytest.param(
        _set(["agents", 1, "controller"], {"follower": {"c1": -1}}),
        {"agents[1].controller.follower.c1"},
        "greater than 0",
        id="agent-override-c1",
    ),
    pytest.param(
        _set(["agents", 1, "controller"], {"follower": {"trust": {"psi_min": 20.0}}}),
        {
            "agents[1].controller.follower",
            "agents[1].controller.follower.trust",
            "agents[1].controller.follower.trust.psi_min",
        },
        "psi_min must not exceed psi_max",
        id="agent-override-psi",
    ),
    pytest.param(
        _set(["agents", 1, "controller"], {"follower": {"cc": 1}}),
        {"agents[1].controller.follower.cc"},
        "not permitted",
        id="agent-override-unknown-gain",
    ),
    pytest.param(
        _set(["agents", 1, "controller"], {"folower": {"c1": 1}}),
        {"agents[1].controller.folower"},
        "'leader' or 'follower'",
        id="agent-override-unknown-section",
    ),
    pytest.param(
        _set(["agents", 1, "controller"], {"follower": 5}),
        {"agents[1].controller.follower"},
        "",
        id="agent-override-not-a-mapping",
    ),
    pytest.param(
        _set(["load", "protected_points"], []),
        {"load.protected_points"},
        "at least 1",
        id="no-protected-points",
    ),
]


def _run_loader(path: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    code = (
        "from cotransport_sim.scenario import load_scenario_or_exit; "
        f"load_scenario_or_exit({str(path)!r})"
    )
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=60,
        check=False,
    )


def _write_case(path: Path, case: str | Mutation | None) -> None:
    if isinstance(case, str):
        path.write_text(case)
    elif case is not None:
        data = base()
        case(data)
        path.write_text(yaml.safe_dump(data, sort_keys=False))


@pytest.fixture(scope="module")
def loader_runs(request, tmp_path_factory) -> dict[str, tuple[Path, Any]]:
    """Each selected malformed case written to its own file and loaded in its own subprocess;
    the subprocesses run concurrently to keep the suite fast."""
    selected = {
        item.callspec.id
        for item in request.session.items
        if getattr(item, "originalname", None) == "test_malformed_config_exits_2_with_one_line"
    }
    root = tmp_path_factory.mktemp("configs")
    paths, out = {}, {}
    for p in BAD:
        if p.id not in selected:
            continue
        path = root / f"{p.id}.yaml"
        try:
            _write_case(path, p.values[0])
            paths[p.id] = path
        except Exception as e:  # reported by that case's test
            out[p.id] = (path, e)
    with ThreadPoolExecutor(max_workers=max(2, 2 * (os.cpu_count() or 1))) as pool:
        futures = {k: pool.submit(_run_loader, path) for k, path in paths.items()}
        for k, fut in futures.items():
            out[k] = (paths[k], fut.result())
    return out


@pytest.mark.parametrize(("case", "paths", "rule"), BAD)
def test_malformed_config_exits_2_with_one_line(request, loader_runs, case, paths, rule):
    path, proc = loader_runs[request.node.callspec.id]
    if isinstance(proc, Exception):
        raise proc
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert proc.stderr.endswith("\n")
    m = LINE.fullmatch(lines[0])
    assert m is not None, lines[0]
    expected = {str(path) if p == FILE else p for p in paths}
    assert m["path"] in expected, lines[0]
    assert rule in m["rule"], lines[0]


def test_valid_config_exits_0(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text(DEFAULT_CONFIG.read_text())
    proc = _run_loader(path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""


def test_config_error_carries_path_and_rule(tmp_path):
    data = base()
    data["load"]["mass"] = 0
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.path == "load.mass"
    assert "greater than 0" in info.value.rule
    assert str(info.value) == f"load.mass: {info.value.rule}"
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path / "nope.yaml")
    assert info.value.path == str(tmp_path / "nope.yaml")


# -- overrides -------------------------------------------------------------------------------------
def test_overrides_are_applied():
    data = base()
    new_att = [[0.2, 0.4], [-0.2, 0.4]]
    sc = scenario_from_dict(
        data,
        {
            "timing.duration_s": 5,
            "agents[1].attachments": new_att,
            "agents.2.lasers.0.beams": 11,
            "controller.follower.trust.psi_max": 4.0,
            "noise.odom.position_std": 0.01,
        },
    )
    assert sc.timing.duration_s == 5
    assert [list(p) for p in sc.agents[1].attachments] == new_att
    configs = sc.agent_configs()
    assert [list(p) for p in configs["follower_1"].attachments] == new_att
    assert configs["follower_2"].lasers[0].beams == 11
    assert configs["follower_3"].follower.trust.psi_max == 4.0
    assert sc.noise.odom.position_std == 0.01
    assert data == BASE  # the caller's data is not modified


def test_override_creates_missing_sections():
    data = {
        "load": {"shape": {"type": "rectangle", "width": 1, "height": 1}, "mass": 2},
        "agents": [{"role": "follower", "attachments": [[0.5, 0.1], [0.5, -0.1]]}],
    }
    sc = scenario_from_dict(data, {"timing.control_hz": 50, "sim.load_occludes_lasers": True})
    assert sc.timing.control_hz == 50 and sc.timing.substeps == 20
    assert sc.sim.load_occludes_lasers is True


def test_load_scenario_applies_overrides(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(DEFAULT_CONFIG.read_text())
    sc = load_scenario(path, {"seed": 99, "load.mass": 12.5})
    assert sc.seed == 99 and sc.load.mass == 12.5
    assert sc.agent_configs()["leader"].load.mass == 12.5


@pytest.mark.parametrize(
    ("overrides", "path", "rule"),
    [
        ({"agents[9].attachments": [[0, 0], [1, 1]]}, "agents[9].attachments", "no such key"),
        ({"timing.duration_s.x": 1}, "timing.duration_s.x", "no such key"),
        ({"agents.x": 1}, "agents.x", "no such key"),
        ({"timing.bogus": 1}, "timing.bogus", "not permitted"),
        ({"agents[1].attachments": [[0, 0], [0, 0]]}, "agents[1].attachments", "coincide"),
        ({"timing.physics_hz": 123}, "timing", "multiple of control_hz"),
        pytest.param(
            {"load.mass.x.y": 1},
            "load.mass.x.y",
            "no such key",
        ),
    ],
)
def test_bad_override_is_a_config_error(overrides, path, rule):
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(base(), overrides)
    assert info.value.path == path
    assert rule in info.value.rule


# -- extends: a tagged section of another type replaces the base's -------------------------------
def test_extends_can_change_a_tagged_sections_type(tmp_path):
    """A file extending default.yaml may give the load another shape type and the leader another
    trajectory type: the base's section is replaced, not merged (its fields belong to the other
    type); a section of the same type still merges."""
    (tmp_path / "polygon.yaml").write_text(
        yaml.safe_dump(
            {
                "extends": str(CONFIG_DIR / "default.yaml"),
                "load": {
                    "shape": {"type": "polygon", "points": [[0.6, -0.3], [0.0, 0.6], [-0.6, -0.3]]}
                },
                "controller": {
                    "leader": {
                        "trajectory": {"type": "waypoints", "points": [[0, 0, 0], [4, 2, 0]]},
                        "kp": [10.0, 10.0],
                    }
                },
            }
        )
    )
    sc = load_scenario(tmp_path / "polygon.yaml")
    assert sc.load.shape.type == "polygon" and len(sc.load.shape.points) == 3
    assert sc.controller.leader.trajectory.type == "waypoints"
    assert sc.controller.leader.kp == (10.0, 10.0)
    assert (
        sc.controller.leader.kd == load_scenario(CONFIG_DIR / "default.yaml").controller.leader.kd
    )
    (tmp_path / "radius.yaml").write_text(
        "extends: " + str(CONFIG_DIR / "default.yaml") + "\n"
        "controller: {leader: {trajectory: {type: circle, radius: 2.0}}}\n"
    )
    same = load_scenario(tmp_path / "radius.yaml").controller.leader.trajectory
    assert same.radius == 2.0 and same.period_s == 30.0  # merged: the rest kept


def test_protected_points_along_the_edges_hand_worked():
    """default.yaml's 1.0 x 0.8 m rectangle at most 0.25 m apart: 4 points per edge from each
    corner, counter-clockwise from (-0.5, -0.4)."""
    pts = load_scenario(DEFAULT_CONFIG).load.protected()
    expected = (
        [(x, -0.4) for x in (-0.5, -0.25, 0.0, 0.25)]
        + [(0.5, y) for y in (-0.4, -0.2, 0.0, 0.2)]
        + [(x, 0.4) for x in (0.5, 0.25, 0.0, -0.25)]
        + [(-0.5, y) for y in (0.4, 0.2, 0.0, -0.2)]
    )
    assert len(pts) == 16
    for (x, y), (ex, ey) in zip(pts, expected, strict=True):
        assert x == pytest.approx(ex, abs=1e-12) and y == pytest.approx(ey, abs=1e-12)
