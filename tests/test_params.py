"""The ROS parameter layout of an AgentConfig (cotransport_agent.params): round trips, wire
types, the knowledge boundary, the declaration specs and the errors a node reports."""

from __future__ import annotations

import copy
import itertools
import math
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cotransport_agent.config import ERROR_SCALE_DEFAULT, AgentConfig, LaserSpec
from cotransport_agent.params import (
    BOOL,
    DOUBLE,
    DOUBLE_ARRAY,
    INTEGER,
    STRING,
    ParameterError,
    ParamSpec,
    from_parameters,
    parameter_specs,
    to_parameters,
)
from cotransport_sim.scenario import CONFIG_DIR, DEFAULT_CONFIG, load_scenario, scenario_from_dict

CONFIG_FILES = sorted(CONFIG_DIR.glob("*.yaml"))
KINDS = {BOOL, INTEGER, DOUBLE, STRING, DOUBLE_ARRAY}
PY_TYPE = {BOOL: bool, INTEGER: int, DOUBLE: float, STRING: str}
LASER_FIELDS = len(LaserSpec.model_fields)


def _configs(path: Path) -> dict[str, AgentConfig]:
    return load_scenario(path).agent_configs()


ALL_AGENTS = [
    pytest.param(path, name, id=f"{path.stem}-{name}")
    for path in CONFIG_FILES
    for name in _configs(path)
]


@pytest.fixture(scope="module")
def default_configs() -> dict[str, AgentConfig]:
    return _configs(DEFAULT_CONFIG)


def _dump(cfg: AgentConfig) -> dict[str, Any]:
    return cfg.model_dump()


def variant(cfg: AgentConfig, **changes: Any) -> AgentConfig:
    """``cfg`` with top-level/nested changes given as ``a__b=value`` (validated again)."""
    data = _dump(cfg)
    for key, value in changes.items():
        node = data
        parts = key.split("__")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    return AgentConfig.model_validate(data)


def leaves(value: Any, path: str = "") -> list[tuple[str, type, str]]:
    """Every leaf of a dumped model as (path, type, exact text); floats by their bits."""
    if isinstance(value, dict):
        return [leaf for k in sorted(value) for leaf in leaves(value[k], f"{path}.{k}")]
    if isinstance(value, list | tuple):
        out: list[tuple[str, type, str]] = [(path, type(value), str(len(value)))]
        for i, v in enumerate(value):
            out += leaves(v, f"{path}[{i}]")
        return out
    if isinstance(value, float):
        return [(path, float, value.hex())]
    return [(path, type(value), repr(value))]


def assert_same_config(a: AgentConfig, b: AgentConfig) -> None:
    assert a == b
    assert leaves(_dump(a)) == leaves(_dump(b))


def assert_ros_types(params: dict[str, Any]) -> None:
    for key, value in params.items():
        assert isinstance(key, str) and key, key
        if isinstance(value, list):
            assert all(type(v) is float for v in value), (key, value)
        else:
            assert type(value) in (bool, int, float, str), (key, value)


def same_bits(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a.hex() == b.hex()
    if isinstance(a, list):
        return len(a) == len(b) and all(same_bits(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def lookup_of(values: dict[str, Any]):
    return values.get


# -- round trips -----------------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "name"), ALL_AGENTS)
def test_round_trip_every_config_file_agent(path: Path, name: str) -> None:
    cfg = _configs(path)[name]
    params = to_parameters(cfg)
    assert_same_config(from_parameters(name, params), cfg)
    assert params["role"] == cfg.role
    assert params["team_size"] == cfg.team_size
    assert params["attachments"] == [float(v) for p in cfg.attachments for v in p]
    assert params["lasers.count"] == len(cfg.lasers)


def test_config_files_are_all_covered() -> None:
    stems = {p.stem for p in CONFIG_FILES}
    assert {"default", "fig4a_no_trust", "fig4b_timid", "low_rate"} <= stems
    assert len(ALL_AGENTS) == 4 * len(CONFIG_FILES)


def test_round_trip_leader_with_waypoints(default_configs) -> None:
    points = [(0.0, 0.0, 0.0), (2.5, 1.0, -0.5), (7.25, 3.0, 2.0), (10.0, -1e-3, 4.0)]
    cfg = variant(
        default_configs["leader"],
        leader__trajectory={"type": "waypoints", "points": points},
        leader__heading_sign_from="position",
    )
    params = to_parameters(cfg)
    assert params["leader.trajectory.type"] == "waypoints"
    assert params["leader.trajectory.points"] == [v for p in points for v in p]
    assert params["leader.heading_sign_from"] == "position"
    assert not any(k.startswith("leader.trajectory.") and "radius" in k for k in params)
    back = from_parameters("leader", params)
    assert_same_config(back, cfg)
    assert back.leader.trajectory.points == points


def test_round_trip_follower_with_two_lasers(default_configs) -> None:
    lasers = [
        {"mount": (0.1, -0.2, 0.3), "fov_deg": 360.0, "beams": 7, "noise_std": 0.02},
        {"mount": (-0.4, 0.0, -3.0), "range_min": 0.5, "range_max": 8.0, "noise_std": None},
    ]
    cfg = variant(default_configs["follower_1"], lasers=lasers)
    params = to_parameters(cfg)
    assert params["lasers.count"] == 2
    assert params["lasers.0.noise_std"] == 0.02
    assert "lasers.1.noise_std" not in params  # None is absent, not a value
    assert params["lasers.1.mount"] == [-0.4, 0.0, -3.0]
    assert params["lasers.1.fov_deg"] == 180.0  # schema default
    back = from_parameters("follower_1", params)
    assert_same_config(back, cfg)
    assert back.lasers[0].noise_std == 0.02 and back.lasers[1].noise_std is None


def test_round_trip_follower_optional_values(default_configs) -> None:
    cfg = variant(
        default_configs["follower_2"],
        follower__max_point_force_n=150.0,
        follower__trust__initial=2.5,
        follower__perception__activation_range_m=1.25,
    )
    params = to_parameters(cfg)
    assert params["follower.max_point_force_n"] == 150.0
    assert params["follower.trust.initial"] == 2.5
    assert params["follower.perception.activation_range_m"] == 1.25
    back = from_parameters("follower_2", params)
    assert_same_config(back, cfg)
    # and unset again: the keys disappear and the values come back as None
    plain = to_parameters(variant(default_configs["follower_2"], follower__max_point_force_n=None))
    assert "follower.max_point_force_n" not in plain
    assert "follower.trust.initial" not in plain
    assert from_parameters("follower_2", plain).follower.trust.initial is None


def test_absent_optional_parameters_take_schema_defaults(default_configs) -> None:
    params = to_parameters(default_configs["follower_1"])
    for key in ("follower.v_smoothing", "follower.qp.max_iter", "lasers.0.fov_deg"):
        params.pop(key)
    params["follower.trust.initial"] = None  # None is "declared without a value"
    params["follower.qp.polish"] = None
    back = from_parameters("follower_1", params)
    assert back.follower.v_smoothing == 0.05
    assert back.follower.qp.max_iter == 20000
    assert back.follower.qp.polish is True
    assert back.lasers[0].fov_deg == 180.0
    assert back.follower.trust.initial is None


@pytest.mark.parametrize("kind", ["d", "v", "omega"])
def test_absent_mapping_key_takes_schema_default(default_configs, kind) -> None:
    """``follower.trust.error_scale`` (one parameter per barrier kind): a kind left out takes
    its schema default (ERROR_SCALE_DEFAULT, 0.01 each), the kinds given keep their values."""
    params = to_parameters(default_configs["follower_1"])
    given = {"d": 0.25, "v": 0.5, "omega": 0.75}
    for k, v in given.items():
        params[f"follower.trust.error_scale.{k}"] = v
    key = f"follower.trust.error_scale.{kind}"
    del params[key]
    try:
        back = from_parameters("follower_1", params)
    except ParameterError as e:  # refusing it, naming the parameter, is fine too
        assert e.name == key
        return
    assert ERROR_SCALE_DEFAULT[kind] == 0.01
    assert back.follower.trust.error_scale == {**given, kind: 0.01}


# hypothesis: random but valid agent configs -------------------------------------------------------
def pos(hi: float = 1e6) -> st.SearchStrategy[float]:
    return st.floats(min_value=0.0, max_value=hi, exclude_min=True, allow_subnormal=False)


def nonneg(hi: float = 1e6) -> st.SearchStrategy[float]:
    return st.floats(min_value=0.0, max_value=hi)


finite = st.floats(min_value=-1e3, max_value=1e3)
points2 = st.tuples(finite, finite)


@st.composite
def attachments(draw: st.DrawFn) -> tuple[tuple[float, float], tuple[float, float]]:
    a = draw(points2)
    b = draw(points2.filter(lambda b: math.hypot(a[0] - b[0], a[1] - b[1]) >= 1e-5))
    return a, b


@st.composite
def lasers(draw: st.DrawFn) -> dict[str, Any]:
    lo = draw(st.floats(min_value=0.0, max_value=10.0))
    return {
        "mount": draw(st.tuples(finite, finite, st.floats(-10.0, 10.0))),
        "fov_deg": draw(st.floats(min_value=0.0, max_value=360.0, exclude_min=True)),
        "beams": draw(st.integers(1, 4096)),
        "range_min": lo,
        "range_max": draw(st.floats(min_value=lo + 1e-3, max_value=1e3)),
        "noise_std": draw(st.none() | nonneg(1.0)),
    }


@st.composite
def trust(draw: st.DrawFn) -> dict[str, Any]:
    psi_min = draw(pos(10.0))
    return {
        "enabled": draw(st.booleans()),
        "initial": draw(st.none() | pos(20.0)),
        "tau_max": draw(st.floats(0.0, 1.0, exclude_min=True, exclude_max=True)),
        "error_scale": {k: draw(pos()) for k in ("d", "v", "omega")},
        "sign": draw(st.sampled_from(["decreasing", "paper_nondecreasing"])),
        "psi_min": psi_min,
        "psi_max": draw(st.floats(min_value=psi_min, max_value=100.0)),
        "predict_with": draw(st.sampled_from(["qp_solution", "applied"])),
        "apply_to": draw(st.sampled_from(["input", "correction", "increment"])),
        "start": draw(st.sampled_from(["alone", "team"])),
        "nominal_share": draw(st.sampled_from(["team", "initial", "trust"])),
    }


@st.composite
def follower_gains(draw: st.DrawFn) -> dict[str, Any]:
    out: dict[str, Any] = {
        k: draw(pos())
        for k in ("v_smoothing", "delta_p", "delta_v", "delta_omega", "c1", "c2", "pole_limit")
    }
    out |= {k: draw(pos()) for k in ("alpha_v", "alpha_omega")}
    out["k_a"] = draw(nonneg())
    out["pole_rule"] = draw(st.sampled_from(["recursive", "paper"]))
    out["max_point_force_n"] = draw(st.none() | pos())
    out["trust"] = draw(trust())
    out["qp"] = {
        "max_constraints": draw(st.integers(2, 512)),
        "eps_abs": draw(pos(1.0)),
        "eps_rel": draw(pos(1.0)),
        "max_iter": draw(st.integers(10, 10**6)),
        "polish": draw(st.booleans()),
        "solver": draw(st.sampled_from(["daqp", "osqp"])),
    }
    out["perception"] = {
        "cluster_tolerance_m": draw(pos(10.0)),
        "track_gate_m": draw(pos(10.0)),
        "max_obstacles": draw(st.integers(1, 128)),
        "activation_range_m": draw(st.none() | pos(10.0)),
        "geometry": draw(st.sampled_from(["outline", "points"])),
        "nearest": draw(st.sampled_from(["faces", "surface", "points"])),
        "point_filter_s": draw(nonneg(10.0)),
        "fusion_s": draw(nonneg(10.0)),
        "obstacle_motion": draw(st.sampled_from(["tracked", "static"])),
    }
    return out


@st.composite
def trajectories(draw: st.DrawFn) -> dict[str, Any]:
    if draw(st.booleans()):
        return {
            "type": "circle",
            "center": draw(points2),
            "radius": draw(pos(1e3)),
            "period_s": draw(pos(1e3)),
            "phase": draw(finite),
            "direction": draw(st.sampled_from(["ccw", "cw"])),
        }
    steps = draw(st.lists(st.floats(0.01, 100.0), min_size=1, max_size=6))
    t0 = draw(st.floats(-100.0, 100.0))
    times = [t0]
    for dt in steps:
        times.append(times[-1] + dt)
    return {"type": "waypoints", "points": [(t, draw(finite), draw(finite)) for t in times]}


@st.composite
def agent_configs(draw: st.DrawFn) -> AgentConfig:
    role = draw(st.sampled_from(["leader", "follower"]))
    data: dict[str, Any] = {
        "name": "agent_x",
        "role": role,
        "team_size": draw(st.integers(1, 50)),
        "control_hz": draw(pos(1e4)),
        "attachments": draw(attachments()),
        "lasers": draw(st.lists(lasers(), max_size=3)),
        "load": {
            "mass": draw(pos()),
            "inertia": draw(pos()),
            "protected_points": draw(st.lists(points2, min_size=1, max_size=12)),
            "outline": draw(st.none() | st.lists(points2, min_size=3, max_size=12)),
        },
    }
    if role == "leader":
        data["leader"] = {
            "kp": draw(st.tuples(nonneg(), nonneg())),
            "kd": draw(st.tuples(nonneg(), nonneg())),
            "k_theta": draw(nonneg()),
            "k_omega": draw(nonneg()),
            "heading_sign_from": draw(st.sampled_from(["velocity", "position"])),
            "trajectory": draw(trajectories()),
        }
    else:
        data["follower"] = draw(follower_gains())
    return AgentConfig.model_validate(data)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(agent_configs())
def test_round_trip_property(cfg: AgentConfig) -> None:
    params = to_parameters(cfg)
    assert_ros_types(params)
    assert_same_config(from_parameters(cfg.name, params), cfg)
    # and through a YAML params file, bit for bit
    loaded = yaml.safe_load(yaml.safe_dump(params))
    assert loaded.keys() == params.keys()
    assert all(same_bits(loaded[k], v) for k, v in params.items())
    assert_same_config(from_parameters(cfg.name, loaded), cfg)
    assert params["lasers.count"] == len(cfg.lasers)
    assert sum(k.startswith("lasers.") for k in params) == 1 + sum(
        6 - (las.noise_std is None) for las in cfg.lasers
    )
    # the load: mass, inertia, protected points, and the outline when it is set (flattened)
    load = {k for k in params if k.startswith("load.")}
    outline = cfg.load.outline
    assert load == {"load.mass", "load.inertia", "load.protected_points"} | (
        set() if outline is None else {"load.outline"}
    )
    if outline is not None:
        assert params["load.outline"] == [float(v) for p in outline for v in p]


# -- wire types ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "name"), ALL_AGENTS)
def test_values_are_ros_types_and_survive_yaml(path: Path, name: str) -> None:
    params = to_parameters(_configs(path)[name])
    assert_ros_types(params)
    assert None not in params.values()
    loaded = yaml.safe_load(yaml.safe_dump(params))
    assert loaded.keys() == params.keys()
    for key, value in params.items():
        assert same_bits(loaded[key], value), (key, value, loaded[key])
    # a double given in the file as an integer (20 in YAML) is still a double here
    assert type(params["load.mass"]) is float and params["load.mass"] == 20.0
    assert type(params["control_hz"]) is float


def test_value_types_match_declared_kinds(default_configs) -> None:
    for cfg in default_configs.values():
        params = to_parameters(cfg)
        specs = {s.name: s for s in parameter_specs(lookup_of(params))}
        for key, value in params.items():
            kind = specs[key].kind
            if kind == DOUBLE_ARRAY:
                assert type(value) is list, key
                if specs[key].row is not None:
                    assert len(value) % specs[key].row == 0, key
            else:
                assert type(value) is PY_TYPE[kind], (key, kind, value)


def test_integer_inputs_become_doubles() -> None:
    cfg = AgentConfig.model_validate(
        {
            "name": "f",
            "role": "follower",
            "team_size": 2,
            "control_hz": 50,
            "attachments": [[1, 0], [0, 1]],
            "load": {"mass": 3, "inertia": 1, "protected_points": [[0, 0]]},
            "lasers": [{"mount": [0, 0, 0], "fov_deg": 90}],
            "follower": {"k_a": 7, "trust": {"error_scale": {"d": 1, "v": 2, "omega": 3}}},
        }
    )
    params = to_parameters(cfg)
    assert_ros_types(params)
    for key in ("control_hz", "load.mass", "lasers.0.fov_deg", "follower.k_a"):
        assert type(params[key]) is float, key
    assert params["attachments"] == [1.0, 0.0, 0.0, 1.0]
    assert type(params["follower.trust.error_scale.omega"]) is float
    assert type(params["team_size"]) is int and type(params["lasers.0.beams"]) is int
    text = yaml.safe_dump(params)
    assert "control_hz: 50.0" in text and "team_size: 2\n" in text


# -- the knowledge boundary ------------------------------------------------------------------------
def _renamed_scenario():
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    names = ["boss", "carrier_a", "carrier_b", "carrier_c"]
    for agent, name in zip(data["agents"], names, strict=True):
        agent["name"] = name
    data["agents"][2]["controller"] = {"follower": {"k_a": 3.0, "trust": {"initial": 1.5}}}
    data["controller"]["leader"]["kp"] = [11.0, 12.0]
    return scenario_from_dict(data)


SCENARIOS = {p.stem: (lambda p=p: load_scenario(p)) for p in CONFIG_FILES}
SCENARIOS["renamed"] = _renamed_scenario


def _numbers(params: dict[str, Any]) -> list[list[float]]:
    return [v for v in params.values() if isinstance(v, list)]


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_knowledge_boundary(scenario: str) -> None:
    sc = SCENARIOS[scenario]()
    cfgs = sc.agent_configs()
    assert len(cfgs) == 4
    for name, cfg in cfgs.items():
        params = to_parameters(cfg)
        other_section = "leader." if cfg.role == "follower" else "follower."
        assert not any(k.startswith(other_section) for k in params), name
        if cfg.role == "follower":
            assert not any("trajectory" in k for k in params)
        assert "name" not in params
        assert params["attachments"] == [v for p in cfg.attachments for v in p]
        texts = list(params) + [v for v in params.values() if isinstance(v, str)]
        for other, ocfg in cfgs.items():
            if other == name:
                continue
            assert not any(other in t for t in texts), (name, other)
            for point in ocfg.attachments:
                for arr in _numbers(params):
                    pairs = list(itertools.pairwise(arr))
                    assert tuple(point) not in pairs, (name, other, point)


def test_follower_config_with_a_leader_plan_does_not_leak_it(default_configs) -> None:
    """Even an in-memory follower config that carries leader settings does not hand them on."""
    f = default_configs["follower_1"]
    leaky = variant(
        f,
        leader__trajectory={"type": "circle", "radius": 2.0, "period_s": 9.0},
        leader__kp=(1.0, 2.0),
    )
    params = to_parameters(leaky)
    assert params == to_parameters(f)
    back = from_parameters("follower_1", params)
    assert back.leader == type(back.leader)()
    assert back.leader.trajectory is None


def test_name_is_not_a_parameter(default_configs) -> None:
    params = to_parameters(default_configs["follower_3"])
    assert "name" not in params
    assert all(s.name != "name" for s in parameter_specs(lookup_of(params)))
    assert from_parameters("someone_else", params).name == "someone_else"
    with pytest.raises(ParameterError) as err:
        from_parameters("follower_3", {**params, "name": "follower_3"})
    assert err.value.name == "name"


# -- parameter_specs -------------------------------------------------------------------------------
LOOKUPS = {
    "nothing": {},
    "follower_0": {"role": "follower", "lasers.count": 0},
    "follower_3": {"role": "follower", "lasers.count": 3},
    "leader_circle": {"role": "leader", "lasers.count": 1, "leader.trajectory.type": "circle"},
    "leader_waypoints": {
        "role": "leader",
        "lasers.count": 2,
        "leader.trajectory.type": "waypoints",
    },
    "leader_none": {"role": "leader", "leader.trajectory.type": ""},
}


def _specs(values: dict[str, Any]) -> list[ParamSpec]:
    return list(parameter_specs(lookup_of(values)))


@pytest.mark.parametrize("case", sorted(LOOKUPS))
def test_specs_names_unique_kinds_known(case: str) -> None:
    values = LOOKUPS[case]
    specs = _specs(values)
    names = [s.name for s in specs]
    assert len(names) == len(set(names))
    assert all(s.kind in KINDS for s in specs)
    assert all((s.row is None) or (s.kind == DOUBLE_ARRAY and s.row > 0) for s in specs)
    assert "name" not in names
    role = values.get("role")
    assert any(n.startswith("leader.") for n in names) == (role != "follower")
    assert any(n.startswith("follower.") for n in names) == (role != "leader")


@pytest.mark.parametrize("case", sorted(LOOKUPS))
def test_specs_structural_and_laser_count(case: str) -> None:
    values = LOOKUPS[case]
    specs = _specs(values)
    structural = {s.name for s in specs if s.structural}
    expected = {"lasers.count"} | (
        {"leader.trajectory.type", "leader.cmd_vel_script.count"}
        if values.get("role") != "follower"
        else set()
    )
    assert structural == expected
    by_name = {s.name: s for s in specs}
    assert by_name["lasers.count"].kind == INTEGER
    if "leader.trajectory.type" in by_name:
        assert by_name["leader.trajectory.type"].kind == STRING
    count = values.get("lasers.count", 0)
    laser = [s.name for s in specs if s.name.startswith("lasers.") and s.name != "lasers.count"]
    assert len(laser) == count * LASER_FIELDS
    assert {n.split(".")[1] for n in laser} == {str(i) for i in range(count)}
    traj = {s.name for s in specs if s.name.startswith("leader.trajectory.")}
    kind = values.get("leader.trajectory.type") or ""
    extra = {
        "": set(),
        "circle": {"center", "radius", "period_s", "phase", "direction"},
        "waypoints": {"points"},
    }[kind]
    if values.get("role") != "follower":
        assert traj == {"leader.trajectory.type"} | {f"leader.trajectory.{e}" for e in extra}


def test_structural_lookup_is_called_right_after_yield() -> None:
    """A node declares each spec as it comes; the count it declares decides what follows."""
    declared: dict[str, Any] = {}
    order: list[str] = []
    answers = {"role": "follower", "lasers.count": 2}

    def lookup(name: str) -> Any:
        assert name in declared, f"looked up {name} before it was declared"
        return declared[name]

    for spec in parameter_specs(lookup):
        order.append(spec.name)
        declared[spec.name] = answers.get(spec.name, spec.default)
    assert order.index("lasers.count") < order.index("lasers.0.mount")
    assert "lasers.1.noise_std" in order and "lasers.2.mount" not in order


REQUIRED_FOLLOWER = {
    "role",
    "team_size",
    "control_hz",
    "attachments",
    "load.mass",
    "load.inertia",
    "load.protected_points",
    "lasers.0.mount",
    "lasers.1.mount",
}
OPTIONAL_NONE_FOLLOWER = {
    "lasers.0.noise_std",
    "lasers.1.noise_std",
    "follower.max_point_force_n",
    "follower.trust.initial",
    "follower.trust.psi_max",
    "follower.perception.activation_range_m",
    "load.outline",  # None: the protected points in order
}


def test_none_defaults_are_exactly_fields_without_a_schema_default() -> None:
    specs = _specs({"role": "follower", "lasers.count": 2})
    assert {s.name for s in specs if s.default is None} == REQUIRED_FOLLOWER | (
        OPTIONAL_NONE_FOLLOWER
    )
    circle = _specs({"role": "leader", "leader.trajectory.type": "circle"})
    none_circle = {s.name for s in circle if s.default is None}
    assert {"leader.trajectory.radius", "leader.trajectory.period_s"} <= none_circle
    assert not any(n.startswith("follower.") for n in none_circle)
    by = {s.name: s.default for s in circle}
    assert by["leader.trajectory.center"] == [0.0, 0.0]
    assert by["leader.trajectory.phase"] == 0.0
    assert by["leader.trajectory.direction"] == "ccw"
    assert by["leader.trajectory.type"] == ""  # no trajectory by default
    assert by["lasers.count"] == 0


def test_spec_defaults_match_schema_defaults() -> None:
    """Every non-None default is what a config with only its required values ends up with."""
    minimal = AgentConfig.model_validate(
        {
            "name": "f",
            "role": "follower",
            "team_size": 3,
            "control_hz": 10.0,
            "attachments": [[0.1, 0.0], [0.0, 0.1]],
            "lasers": [{"mount": [0.0, 0.0, 0.0]}, {"mount": [1.0, 0.0, 0.0]}],
            "load": {"mass": 1.0, "inertia": 1.0, "protected_points": [[0.0, 0.0]]},
        }
    )
    params = to_parameters(minimal)
    specs = _specs({"role": "follower", "lasers.count": 2})
    defaults = {s.name: s.default for s in specs if s.default is not None}
    from_defaults = {
        k: v for k, v in params.items() if k not in REQUIRED_FOLLOWER and k != "lasers.count"
    }
    assert defaults.pop("lasers.count") == 0
    assert defaults == from_defaults
    for s in specs:
        if s.default is not None:
            if s.kind == DOUBLE_ARRAY:
                assert type(s.default) is list and all(type(v) is float for v in s.default)
            else:
                assert type(s.default) is PY_TYPE[s.kind], s.name
    assert defaults["follower.k_a"] == 20.0 and defaults["lasers.0.beams"] == 90
    assert defaults["follower.trust.error_scale.d"] == 0.01
    assert "load.outline" not in params and "load.outline" not in defaults


def _full_follower(default_configs) -> AgentConfig:
    return variant(
        default_configs["follower_1"],
        lasers=[
            {"mount": (0.0, 0.4, 1.0), "noise_std": 0.01},
            {"mount": (0.0, -0.4, -1.0), "noise_std": 0.0},
        ],
        follower__max_point_force_n=80.0,
        follower__trust__initial=1.0,
        follower__trust__psi_max=5.0,
        follower__perception__activation_range_m=2.0,
    )


def _full_leader(default_configs, kind: str) -> AgentConfig:
    traj = (
        {"type": "circle", "center": (1.0, 2.0), "radius": 1.5, "period_s": 12.0}
        if kind == "circle"
        else {"type": "waypoints", "points": [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)]}
    )
    return variant(
        default_configs["leader"],
        lasers=[{"mount": (0.5, 0.0, 0.0), "noise_std": 0.03}],
        leader__trajectory=traj,
    )


@pytest.mark.parametrize("which", ["follower", "circle", "waypoints"])
def test_spec_names_equal_parameters_of_full_config(default_configs, which: str) -> None:
    cfg = (
        _full_follower(default_configs)
        if which == "follower"
        else _full_leader(default_configs, which)
    )
    params = to_parameters(cfg)
    names = [s.name for s in parameter_specs(lookup_of(params))]
    assert names == list(params)
    assert_same_config(from_parameters(cfg.name, params), cfg)


# -- errors ----------------------------------------------------------------------------------------
def _raises(name: str, values: dict[str, Any]) -> ParameterError:
    with pytest.raises(ParameterError) as err:
        from_parameters(name, values)
    e = err.value
    assert isinstance(e, ValueError)
    assert str(e) == (f"{e.name}: {e.rule}" if e.name else e.rule)
    return e


def _without_trajectory(params: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in params.items() if not k.startswith("leader.trajectory.")}


@pytest.fixture
def fparams(default_configs) -> dict[str, Any]:
    return to_parameters(default_configs["follower_1"])


@pytest.fixture
def lparams(default_configs) -> dict[str, Any]:
    return to_parameters(default_configs["leader"])


def test_error_unknown_parameter(fparams, lparams) -> None:
    e = _raises("follower_1", {**fparams, "follower.bogus": 1.0})
    assert e.name == "follower.bogus" and "not a parameter" in e.rule
    # the other role's section is unknown to this agent
    e = _raises("follower_1", {**fparams, "leader.k_theta": 1.0})
    assert e.name == "leader.k_theta" and "not a parameter" in e.rule
    e = _raises("leader", {**lparams, "follower.k_a": 1.0})
    assert e.name == "follower.k_a"
    # a laser beyond lasers.count is unknown too
    e = _raises("follower_1", {**fparams, "lasers.1.beams": 10})
    assert e.name == "lasers.1.beams"


def test_error_coincident_attachments(fparams) -> None:
    e = _raises("follower_1", {**fparams, "attachments": [0.3, -0.2, 0.3, -0.2]})
    assert e.name == "attachments" and "coincide" in e.rule


def test_error_odd_protected_points(fparams) -> None:
    e = _raises("follower_1", {**fparams, "load.protected_points": [0.0, 1.0, 2.0]})
    assert e.name == "load.protected_points" and "multiple of 2" in e.rule


def test_error_outline_odd_or_too_short(fparams) -> None:
    e = _raises("follower_1", {**fparams, "load.outline": [0.0, 1.0, 2.0]})
    assert e.name == "load.outline" and "multiple of 2" in e.rule
    e = _raises("follower_1", {**fparams, "load.outline": [0.0, 0.0, 1.0, 0.0]})
    assert e.name == "load.outline" and "at least 3" in e.rule


def test_error_attachments_wrong_count(fparams) -> None:
    e = _raises("follower_1", {**fparams, "attachments": [0.0, 1.0, 2.0]})
    assert e.name == "attachments" and "multiple of 2" in e.rule


def test_error_negative_radius(lparams) -> None:
    e = _raises("leader", {**lparams, "leader.trajectory.radius": -1.0})
    assert e.name == "leader.trajectory.radius"
    assert "greater than 0" in e.rule


def test_error_unknown_trajectory_type(lparams) -> None:
    values = {**_without_trajectory(lparams), "leader.trajectory.type": "spiral"}
    e = _raises("leader", values)
    assert e.name == "leader.trajectory.type"
    assert "circle" in e.rule and "waypoints" in e.rule


def test_error_waypoint_times(lparams) -> None:
    values = {
        **_without_trajectory(lparams),
        "leader.trajectory.type": "waypoints",
        "leader.trajectory.points": [0.0, 0.0, 0.0, 2.0, 1.0, 1.0, 1.0, 2.0, 2.0],
    }
    e = _raises("leader", values)
    assert e.name == "leader.trajectory.points" and "increasing" in e.rule


@pytest.mark.parametrize("tag", [None, ""])
def test_error_leader_without_trajectory(lparams, tag) -> None:
    values = _without_trajectory(lparams)
    if tag is not None:
        values["leader.trajectory.type"] = tag
    e = _raises("leader", values)
    assert "trajectory" in e.rule


def test_error_leader_without_trajectory_names_the_parameter(lparams) -> None:
    e = _raises("leader", _without_trajectory(lparams))
    assert e.name == "leader.trajectory.type"


def test_error_negative_laser_count(fparams) -> None:
    values = {k: v for k, v in fparams.items() if not k.startswith("lasers.")}
    e = _raises("follower_1", {**values, "lasers.count": -1})
    assert e.name == "lasers.count" and ">= 0" in e.rule
    with pytest.raises(ParameterError) as err:
        list(parameter_specs({"lasers.count": -1}.get))
    assert err.value.name == "lasers.count"


def test_error_missing_laser_values(fparams) -> None:
    e = _raises("follower_1", {**fparams, "lasers.count": 2})
    assert e.name == "lasers.1.mount" and "required" in e.rule.lower()


def test_error_scalar_rules_name_the_parameter(fparams) -> None:
    cases = {
        "lasers.0.beams": 0,
        "follower.trust.error_scale.d": -1.0,
        "follower.qp.max_constraints": 1,
        "control_hz": 0.0,
        "role": "boss",
    }
    for key, bad in cases.items():
        e = _raises("follower_1", {**fparams, key: bad})
        assert e.name == key, (key, e)


def test_error_cross_field_rules_name_their_section(fparams) -> None:
    e = _raises(
        "follower_1", {**fparams, "follower.trust.psi_max": 10.0, "follower.trust.psi_min": 50.0}
    )
    assert e.name == "follower.trust" and "psi_min" in e.rule
    # psi_max unset means n - 1 (3 here): the rule then spans the team size and the trust
    e = _raises("follower_1", {**fparams, "follower.trust.psi_min": 50.0})
    assert e.name == "follower" and "psi_min" in e.rule and "n - 1 = 3" in e.rule
    e = _raises("follower_1", {**fparams, "lasers.0.range_min": 9.0})
    assert e.name == "lasers.0" and "range_min" in e.rule


ARRAY_ELEMENT_CASES = [
    ("follower_1", "attachments", [math.nan, 0.0, 1.0, 0.0]),
    ("follower_1", "lasers.0.mount", [0.0, math.inf, 0.0]),
    ("follower_1", "load.protected_points", [0.0, 0.0, math.nan, 1.0]),
    ("follower_1", "load.outline", [0.0, 0.0, 1.0, 0.0, math.inf, 1.0]),
    ("leader", "leader.kp", [-1.0, 1.0]),
    ("leader", "leader.trajectory.center", [math.nan, 0.0]),
]


@pytest.mark.parametrize(("agent", "key", "bad"), ARRAY_ELEMENT_CASES, ids=lambda v: str(v))
def test_error_in_array_element_is_raised(fparams, lparams, agent, key, bad) -> None:
    base = fparams if agent == "follower_1" else lparams
    e = _raises(agent, {**base, key: bad})
    assert e.name.startswith(key)


@pytest.mark.parametrize(("agent", "key", "bad"), ARRAY_ELEMENT_CASES, ids=lambda v: str(v))
def test_error_in_array_element_names_the_parameter(fparams, lparams, agent, key, bad) -> None:
    base = fparams if agent == "follower_1" else lparams
    e = _raises(agent, {**base, key: bad})
    assert e.name == key


def test_errors_leave_input_untouched(fparams) -> None:
    values = {**fparams, "attachments": [0.0, 0.0, 0.0, 0.0]}
    before = copy.deepcopy(values)
    _raises("follower_1", values)
    assert values == before


@pytest.mark.parametrize(
    ("given", "want"),
    [
        ({"d": 0.02}, {"d": 0.02, "v": 0.01, "omega": 0.01}),
        ({"v": 5.0, "omega": 0.3}, {"d": 0.01, "v": 5.0, "omega": 0.3}),
    ],
)
def test_a_partial_per_kind_mapping_keeps_the_other_kinds_defaults(given, want) -> None:
    sc = load_scenario(DEFAULT_CONFIG, {"controller.follower.trust.error_scale": given})
    g = sc.agent_configs()["follower_1"].follower
    assert g.trust.error_scale == want
    params = to_parameters(sc.agent_configs()["follower_1"])
    assert {k: params[f"follower.trust.error_scale.{k}"] for k in want} == want


def test_ranges_are_the_schemas_bounds(default_configs) -> None:
    """A bounded number's descriptor range is the schema's bound, never tighter: a value just
    outside it is refused by the validation too, naming that parameter; hand-picked cases."""
    specs = {}
    for name in ("leader", "follower_1"):
        values = to_parameters(default_configs[name])
        for spec in parameter_specs(values.get):
            specs[spec.name] = spec
            if spec.kind not in (INTEGER, DOUBLE) or (spec.low is None and spec.high is None):
                continue
            for bound, step in ((spec.low, -1), (spec.high, 1)):
                if bound is None:
                    continue
                bad = {**values, spec.name: type(values.get(spec.name, bound))(bound + step)}
                with pytest.raises(ParameterError) as err:
                    from_parameters(name, bad)
                assert err.value.name == spec.name
    assert (specs["team_size"].low, specs["team_size"].high) == (1, None)
    assert (specs["lasers.0.fov_deg"].low, specs["lasers.0.fov_deg"].high) == (0, 360)
    assert (specs["follower.trust.tau_max"].low, specs["follower.trust.tau_max"].high) == (0, 1)
    assert specs["follower.trust.error_scale.v"].low == 0  # a mapping's values carry theirs
    assert specs["load.outline"].row == 2 and specs["load.outline"].low is None
    assert specs["follower.qp.max_constraints"].high == 512
    assert specs["role"].low is None and specs["attachments"].low is None
