"""docs/config.md is what the models give; the JSON Schema accepts the shipped scenarios."""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cotransport_sim.scenario import CONFIG_DIR, Scenario, scenario_from_dict
from cotransport_sim.schema import (
    AGENT_UNITS,
    reference_markdown,
    reference_rows,
    scenario_schema,
)

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = sorted(CONFIG_DIR.glob("*.yaml"))


def _validator():
    jsonschema = pytest.importorskip("jsonschema")
    schema = scenario_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_docs_config_md_is_current():
    assert (ROOT / "docs" / "config.md").read_text() == reference_markdown(), (
        "regenerate: python -m cotransport_sim.schema --markdown > docs/config.md"
    )


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_schema_accepts_shipped_configs(path: Path):
    errors = [e.message for e in _validator().iter_errors(yaml.safe_load(path.read_text()))]
    assert errors == []


def _default_data() -> dict:
    return yaml.safe_load((CONFIG_DIR / "default.yaml").read_text())


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda d: d["timing"].update(control_hz=-1), "-1"),
        (lambda d: d["controller"]["follower"].update(c_one=3), "c_one"),
        (lambda d: d["agents"][0].update(controller={"leader": {"kp": [1, 2, 3]}}), "too long"),
        (lambda d: d.update(team={"followers": 3}), "should not be valid"),
        (lambda d: d["world"]["obstacles"].append({"type": "circle"}), "circle"),
        (lambda d: d.pop("load"), "not valid"),
    ],
)
def test_schema_rejects_what_the_loader_rejects(edit, needle):
    data = _default_data()
    edit(data)
    errors = [e.message for e in _validator().iter_errors(data)]
    assert errors and any(needle in m for m in errors), errors
    with pytest.raises(ValueError):
        scenario_from_dict(data)


def test_agent_override_may_give_part_of_a_section():
    data = _default_data()
    data["agents"][1]["controller"] = {"follower": {"trust": {"tau_max": 0.1}}}
    assert list(_validator().iter_errors(data)) == []
    scenario_from_dict(data)


def _rows():
    return reference_rows()


def _plain_leaves():
    return [r for r in _rows() if not r.section and "[" not in r.path and r.path != "extends"]


def test_reference_lists_the_keys_users_set():
    paths = {r.path for r in _rows()}
    for key in (
        "controller.follower.c1",
        "controller.leader.trajectory[type=circle].radius",
        "world.obstacles[type=polygon].points",
        "world.moving_obstacles[].motion[type=path].speed",
        "agents[].lasers[].fov_deg",
        "team.laser.range_max",
        "faults.agent_failures[].mode",
        "extends",
    ):
        assert key in paths
    units = {r.path: r.unit for r in _rows()}
    assert units["load.mass"] == "kg"
    assert units["timing.duration_s"] == "s"
    assert units["controller.follower.delta_v"] == "m/s"
    assert units["controller.leader.kp"] == "N/m"


def _get(obj, dotted: str):
    for part in dotted.split("."):
        obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
    return obj


def _plain(v):
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def test_every_leaf_key_exists_with_its_documented_default():
    """Setting a key to its documented default is accepted and reads back as that value."""
    leaves = _plain_leaves()
    assert len(leaves) > 80
    base = _default_data()
    team = yaml.safe_load((CONFIG_DIR / "team.yaml").read_text())
    team.pop("extends")
    team = {**copy.deepcopy(base), **team}
    team.pop("agents")
    for r in leaves:
        if r.default.startswith("required") or not r.default:
            continue
        value = json.loads(r.default)
        if r.path.startswith("team."):
            scenario_from_dict(team, {r.path: value})
            continue
        sc = scenario_from_dict(base, {r.path: value})
        assert _plain(_get(sc, r.path)) == value, r.path


def test_required_keys_are_required():
    required = [r.path for r in _rows() if r.default == "required" and "[" not in r.path]
    assert "load.mass" in required
    for path in required:
        data = _default_data()
        head, _, last = path.rpartition(".")
        del _get(data, head)[last]
        with pytest.raises(ValueError, match=re.escape(last)):
            scenario_from_dict(data)


def test_agent_units_name_existing_keys():
    schema = scenario_schema()
    for model, key in AGENT_UNITS:
        assert key in schema["$defs"][model]["properties"], (model, key)


def test_schema_command_prints_json():
    out = subprocess.run(
        [sys.executable, "-m", "cotransport_sim.schema"], capture_output=True, text=True,
        cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    schema = json.loads(out.stdout)
    assert schema["$schema"].startswith("https://json-schema.org/")
    assert set(Scenario.model_fields) <= set(schema["properties"])
    md = subprocess.run(
        [sys.executable, "-m", "cotransport_sim.schema", "--markdown"], capture_output=True,
        text=True, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert md.returncode == 0 and md.stdout == reference_markdown()
