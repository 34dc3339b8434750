"""Generated teams (``team:``): placement, coverage, precedence against ``agents:``, errors.

The geometric checks here are written independently of ``cotransport_sim.team``: distances to
the outline, outward normals and laser coverage are recomputed from the polygon's vertices.
"""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from cotransport_sim.run import parse_overrides, run_scenario
from cotransport_sim.scenario import (
    CONFIG_DIR,
    DEFAULT_CONFIG,
    ConfigError,
    PolygonLoad,
    Scenario,
    _centroid,
    load_scenario,
    scenario_from_dict,
)
from cotransport_sim.team import LaserView, Outline, beams_for, plan_team, uncovered

REPO = Path(__file__).resolve().parent.parent
BASE: dict[str, Any] = yaml.safe_load(DEFAULT_CONFIG.read_text())
TEAM_FILE = CONFIG_DIR / "team.yaml"
OFFSET = 0.05
COUNTS = range(1, 16)


def _regular(n: int, radius: float, phase: float) -> list[list[float]]:
    return [
        [
            radius * math.cos(phase + 2 * math.pi * k / n),
            radius * math.sin(phase + 2 * math.pi * k / n),
        ]
        for k in range(n)
    ]


def _centred(points: list[list[float]]) -> list[list[float]]:
    """``points`` shifted so their area centroid is the origin."""
    cx, cy = _centroid([tuple(p) for p in points])
    return [[x - cx, y - cy] for x, y in points]


SHAPES: dict[str, dict[str, Any]] = {
    "rectangle": BASE["load"]["shape"],
    "hexagon": {"type": "polygon", "points": _regular(6, 0.6, math.pi / 6)},
    "hexagon_vertex_front": {"type": "polygon", "points": _regular(6, 0.6, 0.0)},
    "triangle": {"type": "polygon", "points": _regular(3, 0.7, 0.0)},
    "scalene": {"type": "polygon", "points": _centred([[1.0, 0.3], [-0.6, 0.7], [-0.4, -0.9]])},
    "long_thin": {"type": "rectangle", "width": 2.4, "height": 0.3},
}


def base() -> dict[str, Any]:
    return copy.deepcopy(BASE)


def team_data(shape: dict[str, Any], followers: int, **team: Any) -> dict[str, Any]:
    data = base()
    del data["agents"]
    data["load"]["shape"] = copy.deepcopy(shape)
    data["team"] = {"followers": followers, **team}
    return data


# -- an independent look at the outline ------------------------------------------------------------
def vertices_of(sc: Scenario) -> np.ndarray:
    return np.asarray(sc.load.vertices(), dtype=float)


def edges(verts: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(start, end, outward unit normal) of each edge of a CCW polygon."""
    out = []
    for a, b in zip(verts, np.roll(verts, -1, axis=0), strict=True):
        d = b - a
        out.append((a, b, np.array([d[1], -d[0]]) / np.hypot(*d)))
    return out


def distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    t = float(np.clip((p - a) @ d / (d @ d), 0.0, 1.0))
    return float(np.hypot(*(p - (a + t * d))))


def distance_to_outline(p: Any, verts: np.ndarray) -> float:
    p = np.asarray(p, dtype=float)
    return min(distance_to_segment(p, a, b) for a, b, _ in edges(verts))


def normals_at(p: Any, verts: np.ndarray) -> list[np.ndarray]:
    """Outward normals of the edges the outline point ``p`` lies on (two at a vertex)."""
    p = np.asarray(p, dtype=float)
    return [n for a, b, n in edges(verts) if distance_to_segment(p, a, b) < 1e-9]


def outside_samples(verts: np.ndarray, per_edge: int = 400) -> np.ndarray:
    """Outline points pushed ``OFFSET`` out along the normal (the bisector at vertices)."""
    pts = []
    es = edges(verts)
    for i, (a, b, n) in enumerate(es):
        for t in np.linspace(0.0, 1.0, per_edge, endpoint=False)[1:]:
            pts.append(a + t * (b - a) + OFFSET * n)
        bis = es[i - 1][2] + n
        pts.append(a + OFFSET * bis / np.hypot(*bis))
    return np.asarray(pts)


def seen_by(point: np.ndarray, laser: Any) -> bool:
    x, y, yaw = laser.mount
    rel = point - np.array([x, y])
    dist = float(np.hypot(*rel))
    if not laser.range_min - 1e-9 <= dist <= laser.range_max:
        return False
    if laser.fov_deg >= 360:
        return True
    off = math.remainder(math.atan2(rel[1], rel[0]) - yaw, 2 * math.pi)
    return abs(off) <= math.radians(laser.fov_deg) / 2 + 1e-9


def check_team(sc: Scenario, followers: int, leader: bool = True) -> None:
    """Every property a generated team promises, checked from the validated scenario."""
    verts = vertices_of(sc)
    names = sc.agent_names()
    expected = (["leader"] if leader else []) + [f"follower_{k}" for k in range(1, followers + 1)]
    assert names == expected
    assert len(set(names)) == len(names)
    configs = sc.agent_configs()
    assert set(configs) == set(names)
    points = []
    for a in sc.agents:
        for p in a.attachments:
            assert distance_to_outline(p, verts) < 1e-9, (a.name, p)
            points.append(np.asarray(p))
        assert math.dist(*a.attachments) > 1e-6
    for i, p in enumerate(points):
        for q in points[i + 1 :]:
            assert float(np.hypot(*(p - q))) > 1e-6, "attachment points shared between agents"
    if leader:
        lead = sc.agents[0]
        assert lead.role == "leader" and lead.lasers == []
        mid = 0.5 * (np.asarray(lead.attachments[0]) + np.asarray(lead.attachments[1]))
        assert abs(mid[1]) < 1e-9 and mid[0] > 0, "the leader is not at the front"
    lasers = []
    for a in sc.agents:
        if a.role != "follower":
            continue
        assert len(a.lasers) == 1
        las = a.lasers[0]
        x, y, yaw = las.mount
        assert distance_to_outline((x, y), verts) < 1e-9
        normals = normals_at((x, y), verts)
        assert normals
        for n in normals:
            assert n @ np.array([math.cos(yaw), math.sin(yaw)]) > 0, "a laser faces inward"
        lasers.append(las)
    assert len(lasers) == followers
    if followers == 1:
        assert lasers[0].fov_deg == 360
    blind = [p for p in outside_samples(verts) if not any(seen_by(p, las) for las in lasers)]
    assert not blind, f"{len(blind)} points just outside the outline are unseen, e.g. {blind[0]}"


# -- every count on every shape --------------------------------------------------------------------
@pytest.mark.parametrize("shape", SHAPES, ids=list(SHAPES))
def test_every_team_size_is_valid_on_the_outline_and_covered(shape: str) -> None:
    for n in COUNTS:
        sc = scenario_from_dict(team_data(SHAPES[shape], n))
        check_team(sc, n)


@pytest.mark.parametrize("shape", ["rectangle", "triangle"])
def test_a_team_without_leader(shape: str) -> None:
    for n in (1, 2, 5):
        check_team(scenario_from_dict(team_data(SHAPES[shape], n, leader=False)), n, leader=False)


def test_beams_follow_the_resolution_and_the_minimum_fov() -> None:
    sc = scenario_from_dict(
        team_data(SHAPES["rectangle"], 15, laser={"min_fov_deg": 200, "resolution_deg": 1.0})
    )
    for a in sc.agents[1:]:
        las = a.lasers[0]
        assert 200 <= las.fov_deg <= 360
        assert las.angle_increment <= math.radians(1.0) + 1e-12
        assert las.beams == (math.ceil(las.fov_deg - 1e-9) + 1 if las.fov_deg < 360 else 360)
    assert (beams_for(180, 2.5), beams_for(270, 2.5), beams_for(360, 2.5)) == (73, 109, 144)


def test_fov_shrinks_as_the_team_grows() -> None:
    fovs = []
    for n in (2, 4, 8, 15):
        sc = scenario_from_dict(team_data(SHAPES["hexagon"], n, laser={"min_fov_deg": 1}))
        fovs.append(float(np.mean([a.lasers[0].fov_deg for a in sc.agents[1:]])))
    assert fovs == sorted(fovs, reverse=True) and fovs[-1] < 180


def test_the_default_rectangle_team_is_mirror_symmetric() -> None:
    for n in (2, 3, 6, 7):
        sc = scenario_from_dict(team_data(SHAPES["rectangle"], n))
        f = sc.agents[1:]
        for k in range(n):
            a, b = f[k].lasers[0], f[n - 1 - k].lasers[0]
            assert a.mount[0] == pytest.approx(b.mount[0], abs=1e-9)
            assert a.mount[1] == pytest.approx(-b.mount[1], abs=1e-9)
            assert a.fov_deg == pytest.approx(b.fov_deg)


def test_attachment_spread_is_clipped_between_neighbours() -> None:
    sc = scenario_from_dict(team_data(SHAPES["rectangle"], 3, attachment_spread_m=0.3))
    assert [math.dist(*a.attachments) for a in sc.agents] == pytest.approx([0.3] * 4)
    sc = scenario_from_dict(team_data(SHAPES["rectangle"], 15, attachment_spread_m=5.0))
    spacing = 3.6 / 15
    for a in sc.agents:
        assert math.dist(*a.attachments) <= 2 * spacing / 3 + 1e-9
    # each half-spread is at most a third of the arc to the nearest neighbour (half a spacing
    # next to the leader): neighbours keep spacing / 6 of arc, a chord of at least that / sqrt 2
    for i, a in enumerate(sc.agents):
        for b in sc.agents[i + 1 :]:
            for p in a.attachments:
                for q in b.attachments:
                    assert math.dist(p, q) >= spacing / 6 / math.sqrt(2) - 1e-9


@st.composite
def convex_polygons(draw) -> list[list[float]]:
    raw = draw(
        st.lists(st.tuples(st.integers(-100, 100), st.integers(-100, 100)), min_size=3, max_size=12)
    )
    pts = np.asarray(raw, dtype=float) / 100.0
    assume(len({tuple(p) for p in pts}) >= 3)
    try:
        hull = ConvexHull(pts)
    except Exception:
        assume(False)
    assume(hull.volume > 0.05)
    points = _centred([[float(x), float(y)] for x, y in pts[hull.vertices]])
    try:
        PolygonLoad.model_validate({"type": "polygon", "points": points})
    except ValueError:
        assume(False)
    return points


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(points=convex_polygons(), followers=st.integers(1, 15), leader=st.booleans())
def test_random_convex_loads(points: list[list[float]], followers: int, leader: bool) -> None:
    shape = {"type": "polygon", "points": points}
    sc = scenario_from_dict(team_data(shape, followers, leader=leader))
    check_team(sc, followers, leader)


# -- the geometry module ---------------------------------------------------------------------------
def test_outline_arc_length_normals_and_front() -> None:
    o = Outline([(-0.5, -0.4), (0.5, -0.4), (0.5, 0.4), (-0.5, 0.4)])
    assert o.perimeter == pytest.approx(3.6)
    assert o.point(0.0) == pytest.approx((-0.5, -0.4))
    assert o.point(1.8) == pytest.approx((0.5, 0.4))
    assert o.point(3.6 + 0.5) == pytest.approx((0.0, -0.4))
    assert o.normal(0.5) == pytest.approx((0.0, -1.0))
    assert o.normal(1.0) == pytest.approx((math.sqrt(0.5), -math.sqrt(0.5)))
    assert o.point(o.front()) == pytest.approx((0.5, 0.0))
    tri = Outline(_regular(3, 0.7, 0.0))
    assert tri.front() == pytest.approx(0.0) and tri.vertex_at(tri.front()) == 0
    assert tri.normal(tri.front()) == pytest.approx((1.0, 0.0))


def test_the_coverage_check_finds_a_gap() -> None:
    verts = [(-0.5, -0.4), (0.5, -0.4), (0.5, 0.4), (-0.5, 0.4)]
    plans = [p for p in plan_team(verts, followers=3) if p.laser is not None]
    views = [LaserView(p.laser.mount, p.laser.fov_deg, 0.05, 4.0) for p in plans]
    outline = Outline(verts)
    assert len(uncovered(outline, views, OFFSET, 0.005)) == 0
    assert len(uncovered(outline, views[1:], OFFSET, 0.005)) > 0
    narrow = [LaserView(v.mount, 90.0, 0.05, 4.0) for v in views]
    assert len(uncovered(outline, narrow, OFFSET, 0.005)) > 0
    short = [LaserView(v.mount, v.fov_deg, 0.05, 0.3) for v in views]
    assert len(uncovered(outline, short, OFFSET, 0.005)) > 0


# -- closed loop -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_every_team_size_runs_closed_loop() -> None:
    for n in COUNTS:
        rec = run_scenario(load_scenario(TEAM_FILE, {"team.followers": n}), duration_s=0.2)
        assert set(rec.agents) == {"leader"} | {f"follower_{k}" for k in range(1, n + 1)}
    hexagon = scenario_from_dict(team_data(SHAPES["hexagon"], 5))
    run_scenario(hexagon, duration_s=0.2)


# -- team.yaml and precedence ----------------------------------------------------------------------
def test_team_file_keeps_the_default_world_and_gains() -> None:
    team, default = load_scenario(TEAM_FILE), load_scenario(DEFAULT_CONFIG)
    check_team(team, 3)
    for field in ("load", "world", "timing", "noise", "controller", "sim", "run", "seed"):
        assert getattr(team, field) == getattr(default, field), field


def test_set_team_followers_on_the_default_file() -> None:
    default = load_scenario(DEFAULT_CONFIG)
    sc = load_scenario(DEFAULT_CONFIG, parse_overrides(["team.followers=5"]))
    check_team(sc, 5)
    for field in ("load", "world", "timing", "noise", "controller", "sim", "run", "seed", "name"):
        assert getattr(sc, field) == getattr(default, field), field
    sc = load_scenario(DEFAULT_CONFIG, {"team.laser.min_fov_deg": 300, "load.mass": 9.0})
    check_team(sc, 3)
    assert all(a.lasers[0].fov_deg >= 300 for a in sc.agents[1:]) and sc.load.mass == 9.0


def test_sweep_axis_values() -> None:
    for n in (1, 2, 3, 5, 7, 11, 15):
        assert len(load_scenario(TEAM_FILE, {"team.followers": n}).agents) == n + 1


def test_overrides_on_a_team_file() -> None:
    sc = load_scenario(TEAM_FILE, {"team.followers": 4, "agents[2].lasers[0].fov_deg": 360})
    assert sc.agent_names()[-1] == "follower_4"
    assert sc.agents[2].lasers[0].fov_deg == 360
    agents = BASE["agents"][:2]
    sc = load_scenario(TEAM_FILE, {"agents": agents})
    assert [list(map(list, a.attachments)) for a in sc.agents] == [a["attachments"] for a in agents]
    with pytest.raises(ConfigError) as info:
        load_scenario(DEFAULT_CONFIG, {"team.followers": 4, "agents": agents})
    assert (info.value.path, info.value.rule) == ("team", "give either agents or team, not both")
    with pytest.raises(ConfigError) as info:
        load_scenario(TEAM_FILE, {"agents[9].name": "x"})
    assert info.value.path == "agents[9].name"


def _write(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_both_forms_in_one_file_is_an_error(tmp_path: Path) -> None:
    both = base()
    both["team"] = {"followers": 2}
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path / "both.yaml", both))
    assert (info.value.path, info.value.rule) == ("team", "give either agents or team, not both")
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(both)
    assert info.value.path == "team"
    child = {"extends": "both.yaml", "team": {"followers": 3}}
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path / "child.yaml", child))
    assert info.value.path == "team"
    child = {"extends": str(DEFAULT_CONFIG), "team": {"followers": 3}, "agents": BASE["agents"]}
    with pytest.raises(ConfigError):
        load_scenario(_write(tmp_path / "child2.yaml", child))


def test_extends_replaces_one_form_by_the_other(tmp_path: Path) -> None:
    team_child = _write(
        tmp_path / "t.yaml", {"extends": str(DEFAULT_CONFIG), "team": {"followers": 6}}
    )
    check_team(load_scenario(team_child), 6)
    agents = BASE["agents"][:3]
    agents_child = _write(tmp_path / "a.yaml", {"extends": str(TEAM_FILE), "agents": agents})
    sc = load_scenario(agents_child)
    assert sc.agent_names() == ["leader", "follower_1", "follower_2"]
    assert [list(map(list, a.attachments)) for a in sc.agents] == [a["attachments"] for a in agents]
    base_team = _write(
        tmp_path / "b.yaml",
        {"extends": str(DEFAULT_CONFIG), "team": {"laser": {"min_fov_deg": 300}}},
    )
    grandchild = _write(tmp_path / "c.yaml", {"extends": base_team.name, "team": {"followers": 8}})
    sc = load_scenario(grandchild)
    check_team(sc, 8)
    assert all(a.lasers[0].fov_deg >= 300 for a in sc.agents[1:]), "team sections deep-merge"
    back_to_agents = _write(tmp_path / "d.yaml", {"extends": grandchild.name, "agents": agents})
    assert len(load_scenario(back_to_agents).agents) == 3


def test_generated_agents_survive_the_launchers_dump() -> None:
    sc = load_scenario(TEAM_FILE)
    again = scenario_from_dict(sc.model_dump(mode="json", exclude_none=True))
    assert again == sc
    data = team_data(SHAPES["hexagon"], 4)
    assert Scenario.model_validate(data).agents == scenario_from_dict(data).agents


# -- errors name their key path --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("team", "path", "rule"),
    [
        ({"followers": 0}, "team.followers", "Input should be greater than or equal to 1"),
        ({"followers": "many"}, "team.followers", "valid integer"),
        ({"followers": 2.5}, "team.followers", "fractional part"),
        ({"leader": "maybe"}, "team.leader", "valid boolean"),
        ({"attachment_spread_m": -0.1}, "team.attachment_spread_m", "greater than 0"),
        ({"laser": {"min_fov_deg": 400}}, "team.laser.min_fov_deg", "360"),
        ({"laser": {"resolution_deg": 0}}, "team.laser.resolution_deg", "greater than or equal"),
        ({"laser": {"range_min": 5.0}}, "team.laser", "range_min must be below range_max"),
        ({"laser": {"range_min": 0.2}}, "team.laser", "coverage_offset_m"),
        ({"laser": {"range_max": 0.3}}, "team.laser.range_max", "too short"),
        ({"laser": {"beams": 10}}, "team.laser.beams", "not permitted"),
        ({"colour": "red"}, "team.colour", "not permitted"),
        (5, "team", "valid dictionary"),
    ],
)
def test_bad_team_values_name_their_key(team: Any, path: str, rule: str) -> None:
    data = team_data(SHAPES["rectangle"], 3)
    data["team"] = team if not isinstance(team, dict) else {"followers": 3, **team}
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.path == path
    assert rule in info.value.rule


def test_bad_load_under_a_team_names_the_load() -> None:
    data = team_data({"type": "polygon", "points": [[0, 0], [0, 1], [1, 1], [1, 0]]}, 3)
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.path == "load.shape.points"
    data = team_data(SHAPES["rectangle"], 3)
    del data["load"]
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.path == "load"


def _load_in_subprocess(path: Path) -> subprocess.CompletedProcess[str]:
    code = (
        "from cotransport_sim.scenario import load_scenario_or_exit; "
        f"load_scenario_or_exit({str(path)!r})"
    )
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        cwd=REPO,
        timeout=60,
        check=False,
    )


def test_config_errors_print_one_line(tmp_path: Path) -> None:
    zero = _write(tmp_path / "z.yaml", {"extends": str(DEFAULT_CONFIG), "team": {"followers": 0}})
    both = base()
    both["team"] = {"followers": 2}
    cases = {
        zero: "config error: team.followers: Input should be greater than or equal to 1",
        _write(
            tmp_path / "both.yaml", both
        ): "config error: team: give either agents or team, not both",
    }
    for path, line in cases.items():
        proc = _load_in_subprocess(path)
        assert proc.returncode == 2 and proc.stdout == ""
        assert proc.stderr == line + "\n"
