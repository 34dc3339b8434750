"""The scenario file's JSON Schema and the configuration reference generated from it.

    python -m cotransport_sim.schema              # JSON Schema (draft 2020-12) of a scenario YAML
    python -m cotransport_sim.schema --markdown   # the reference, docs/config.md

The schema is pydantic's schema of :class:`~cotransport_sim.scenario.Scenario` with what the
YAML loader adds on top: ``extends`` (a base file), ``team`` (a generated team instead of
``agents``) and each agent's ``controller`` overrides (deep-merged onto its role's section, so
no key in them is required). Rules that span fields (a whole-multiple ``physics_hz``, convex
load polygons, unique agent names...) are checked by the loader only.

Units: a description ending in ``[unit]`` gives the unit; else :data:`AGENT_UNITS` (the
controller's models, documented in ``cotransport_agent.config``); else the key's suffix
(:data:`SUFFIX_UNITS`).
"""

from __future__ import annotations

import argparse
import copy
import json
import re
import sys
from dataclasses import dataclass
from typing import Any

from pydantic.json_schema import GenerateJsonSchema

from cotransport_sim.scenario import Scenario, TeamSpec

SCHEMA_URI = "https://json-schema.org/draft/2020-12/schema"

SUFFIX_UNITS = {
    "_per_s": "1/s",
    "_mps": "m/s",
    "_deg": "deg",
    "_hz": "Hz",
    "_s": "s",
    "_m": "m",
    "_n": "N",
}
"""Unit of a key by its name's ending (first match)."""

AGENT_UNITS: dict[tuple[str, str], str] = {
    ("CircleTrajectory", "center"): "m",
    ("CircleTrajectory", "radius"): "m",
    ("CircleTrajectory", "phase"): "rad",
    ("WaypointTrajectory", "points"): "s, m, m",
    ("LeaderGains", "kp"): "N/m",
    ("LeaderGains", "kd"): "N s/m",
    ("LeaderGains", "k_theta"): "N m",
    ("LeaderGains", "k_omega"): "N m s/rad",
    ("FollowerGains", "k_a"): "N",
    ("FollowerGains", "v_smoothing"): "m/s",
    ("FollowerGains", "delta_p"): "m",
    ("FollowerGains", "delta_v"): "m/s",
    ("FollowerGains", "delta_omega"): "rad/s",
    ("FollowerGains", "c1"): "1/s",
    ("FollowerGains", "c2"): "1/s",
    ("FollowerGains", "pole_limit"): "1/s",
    ("FollowerGains", "alpha_v"): "1/s",
    ("FollowerGains", "alpha_omega"): "1/s",
    ("EstimatorConfig", "position_std"): "m",
    ("EstimatorConfig", "yaw_std"): "rad",
    ("EstimatorConfig", "velocity_std"): "m/s",
    ("EstimatorConfig", "omega_std"): "rad/s",
    ("EstimatorConfig", "others_accel_rw"): "(m/s²)²/s",
    ("EstimatorConfig", "others_alpha_rw"): "(rad/s²)²/s",
    ("EstimatorConfig", "velocity_rw"): "(m/s)²/s",
    ("EstimatorConfig", "omega_rw"): "(rad/s)²/s",
    ("EstimatorConfig", "initial_others_accel_std"): "m/s²",
    ("LaserSpec", "mount"): "m, m, rad",
    ("LaserSpec", "range_min"): "m",
    ("LaserSpec", "range_max"): "m",
    ("LaserSpec", "noise_std"): "m",
}
"""Units of the controller models' keys (``cotransport_agent.config``), by (model, key);
k_theta multiplies |beta|, the sine-like heading error of eq. (21) (dimensionless)."""

_OVERRIDE = "Override"
_UNIT_AT_END = re.compile(r"\s*\[([^\[\]]+)\]\.?\s*$")


class _FactoryDefaults(GenerateJsonSchema):
    """Pydantic's schema, with the value of a ``default_factory`` as the default."""

    def default_schema(self, schema: Any) -> Any:
        factory = schema.get("default_factory")
        if factory is not None and not schema.get("default_factory_takes_data"):
            schema = {k: v for k, v in schema.items() if k != "default_factory"}
            schema["default"] = factory()
        return super().default_schema(schema)


def _partial_defs(defs: dict[str, Any], roots: list[str], suffix: str) -> dict[str, str]:
    """Copies of ``roots`` and every definition they reach, named ``<name><suffix>``, with
    nothing required (a deep-merged override may give any part); returns old -> new name."""
    names: dict[str, str] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in names:
            continue
        names[name] = name + suffix
        todo += re.findall(r'"#/\$defs/([^"]+)"', json.dumps(defs[name]))

    def rewrite(node: Any) -> Any:
        if isinstance(node, dict):
            out = {k: rewrite(v) for k, v in node.items() if k != "required"}
            ref = node.get("$ref", "")
            if ref.startswith("#/$defs/") and ref[8:] in names:
                out["$ref"] = "#/$defs/" + names[ref[8:]]
            if "discriminator" in node:
                mapping = node["discriminator"].get("mapping", {})
                out["discriminator"] = {
                    **node["discriminator"],
                    "mapping": {k: "#/$defs/" + names[v[8:]] for k, v in mapping.items()},
                }
            return out
        if isinstance(node, list):
            return [rewrite(v) for v in node]
        return node

    for old, new in names.items():
        defs[new] = rewrite(defs[old])
    return names


def scenario_schema() -> dict[str, Any]:
    """JSON Schema of a scenario YAML file as :func:`~cotransport_sim.scenario.load_scenario`
    reads it."""
    schema = copy.deepcopy(Scenario.model_json_schema(schema_generator=_FactoryDefaults))
    defs = schema.setdefault("$defs", {})
    team = TeamSpec.model_json_schema(schema_generator=_FactoryDefaults)
    defs.update(team.pop("$defs", {}))
    defs["TeamSpec"] = team
    override = _partial_defs(defs, ["LeaderGains", "FollowerGains"], _OVERRIDE)
    defs["AgentSpec"]["properties"]["controller"] = {
        "title": "Controller",
        "description": defs["AgentSpec"]["properties"]["controller"].get("description", ""),
        "type": "object",
        "properties": {
            role: {
                "$ref": f"#/$defs/{override[model]}",
                "description": f"Overrides of ``controller.{role}`` (any of its keys).",
            }
            for role, model in (("leader", "LeaderGains"), ("follower", "FollowerGains"))
        },
        "additionalProperties": False,
        "default": {},
    }
    props = schema["properties"]
    props["extends"] = {
        "title": "Extends",
        "type": "string",
        "description": "A base scenario file (relative to this one): this file is deep-merged "
        "onto it (a ``team`` here replaces the base's ``agents``, and vice versa).",
    }
    props["team"] = {
        "$ref": "#/$defs/TeamSpec",
        "description": "A generated team, instead of ``agents``.",
    }
    schema.pop("required", None)
    schema["anyOf"] = [
        {"required": ["extends"]},
        {"required": ["load", "agents"]},
        {"required": ["load", "team"]},
    ]
    schema["not"] = {"required": ["agents", "team"]}
    return {**schema, "$schema": SCHEMA_URI, "title": "cotransport scenario"}


# -- the reference ---------------------------------------------------------------------------
@dataclass
class Row:
    """One key of the reference."""

    path: str
    type: str
    default: str
    """JSON of the default, ``required``, or empty (a section, or a key with no default)."""
    unit: str
    text: str
    section: bool


def _unit_of(model: str, key: str, description: str) -> tuple[str, str]:
    """(unit, description without its unit)."""
    m = _UNIT_AT_END.search(description)
    if m:
        text = description[: m.start()].rstrip()
        return m.group(1), text + ("." if text and not text.endswith(".") else "")
    if (model, key) in AGENT_UNITS:
        return AGENT_UNITS[(model, key)], description
    for suffix, unit in SUFFIX_UNITS.items():
        if key.endswith(suffix):
            return unit, description
    return "", description


def _number(v: float) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def _rules(node: dict[str, Any]) -> str:
    ops = (("exclusiveMinimum", ">"), ("minimum", "≥"), ("exclusiveMaximum", "<"), ("maximum", "≤"))
    return ", ".join(f"{op} {_number(node[key])}" for key, op in ops if key in node)


_TOP_REQUIRED = {"load": "required (or from `extends`)", "agents": "required (or `team`)"}


class _Reference:
    def __init__(self, schema: dict[str, Any]) -> None:
        self.defs = schema["$defs"]
        self.rows: list[Row] = []

    def resolve(self, node: dict[str, Any]) -> tuple[dict[str, Any], str]:
        """(the node behind a ``$ref``, merged with the referring node; the definition's name)."""
        ref = node.get("$ref", "")
        if ref.startswith("#/$defs/"):
            name = ref[8:]
            return {**self.defs[name], **{k: v for k, v in node.items() if k != "$ref"}}, name
        return node, ""

    def type_name(self, node: dict[str, Any]) -> str:
        node, _ = self.resolve(node)
        if "const" in node:
            return json.dumps(node["const"])
        if "enum" in node:
            return " | ".join(json.dumps(v) for v in node["enum"])
        if "oneOf" in node or "anyOf" in node:
            return " | ".join(self.type_name(v) for v in node.get("oneOf", node.get("anyOf")))
        t = node.get("type")
        if t == "object" and "properties" in node:
            tag = node["properties"].get("type", {}).get("const")
            return f"mapping ({tag})" if tag else "mapping"
        if t == "array":
            if "prefixItems" in node:
                return "[" + ", ".join(self.type_name(v) for v in node["prefixItems"]) + "]"
            lo, hi = node.get("minItems"), node.get("maxItems")
            size = f" of {lo}" if lo is not None and lo == hi else (f", ≥ {lo}" if lo else "")
            return f"list[{self.type_name(node.get('items', {}))}{size}]"
        if t == "object":
            key = self.type_name(node.get("propertyNames", {"type": "string"}))
            return f"mapping[{key} → {self.type_name(node.get('additionalProperties', {}))}]"
        rules = _rules(node)
        return f"{t} {rules}" if rules and t else (t or "any")

    def walk(self, raw: dict[str, Any], path: str, model: str, key: str, required: bool) -> None:
        node, name = self.resolve(raw)
        objects = self.objects(node)
        items = node.get("items") if node.get("type") == "array" else None
        if items is not None:
            inner, item_name = self.resolve(items)
            if "properties" in inner or "oneOf" in inner:
                self.row(raw, path, model, key, required, section=True)
                if "oneOf" in inner:
                    self.variants(inner, path)
                else:
                    self.fields(inner, path + "[]", item_name)
                return
        is_section = bool(objects) or ("properties" in node and node.get("type") == "object")
        self.row(raw, path, model, key, required, section=is_section)
        if name.endswith(_OVERRIDE):
            return
        if objects:
            self.variants(node, path)
        elif is_section:
            self.fields(node, path, name)

    def objects(self, node: dict[str, Any]) -> list[tuple[dict[str, Any], str]]:
        """The mappings (and their definitions' names) a union allows, nested unions included."""
        out = []
        for v in node.get("oneOf") or node.get("anyOf") or []:
            inner, name = self.resolve(v)
            if inner.get("type") == "object" and "properties" in inner:
                out.append((inner, name))
            else:
                out += self.objects(inner)
        return out

    def variants(self, node: dict[str, Any], path: str) -> None:
        for inner, name in self.objects(node):
            tag = inner["properties"].get("type", {}).get("const")
            self.fields(inner, f"{path}[type={tag}]" if tag else path, name)

    def fields(self, node: dict[str, Any], path: str, model: str) -> None:
        required = set(node.get("required", []))
        for key, sub in node["properties"].items():
            if key == "type" and "const" in sub:
                continue
            self.walk(sub, f"{path}.{key}" if path else key, model, key, key in required)

    def row(
        self, raw: dict[str, Any], path: str, model: str, key: str, required: bool, section: bool
    ) -> None:
        node, _ = self.resolve(raw)
        unit, text = _unit_of(model, key, " ".join(node.get("description", "").split()))
        if required:
            default = _TOP_REQUIRED.get(path, "required")
        elif section or "default" not in node:
            default = ""
        else:
            default = json.dumps(node["default"], ensure_ascii=False)
        kind = self.type_name(raw)
        self.rows.append(Row(path, kind, default, unit, text, section))


def reference_rows() -> list[Row]:
    """Every key of a scenario file, in schema order (a section before its keys)."""
    schema = scenario_schema()
    ref = _Reference(schema)
    for key, sub in schema["properties"].items():
        ref.walk(sub, key, "Scenario", key, key in _TOP_REQUIRED)
    return ref.rows


_INTRO = """\
# Scenario configuration reference

Generated from the pydantic models by `python -m cotransport_sim.schema --markdown` (do not edit
by hand: `tests/test_config_reference.py` fails when this file is not what the models give). The
same models validate every scenario file; `python -m cotransport_sim.schema` prints their JSON
Schema for editors (e.g. the YAML language server: `# yaml-language-server: $schema=<file>`).

- **Key**: the dotted key path, as `--set KEY=VALUE` takes it. `[]` stands for any item of a
  list (`agents[2].role` on the command line); `[type=X]` selects the keys of the variant whose
  `type` is `X` (e.g. `world.obstacles[type=polygon].points`, `load.shape[type=rectangle].width`).
- **Type**: `number`/`integer` with the bounds the loader enforces, `[a, b]` a fixed-length list,
  `list[...]`, `mapping` a nested section (its keys follow). Rules across keys are in the
  description or in `cotransport_sim/scenario.py`.
- **Default**: `required` when there is none; empty for a section (its keys have defaults).
- **Unit**: SI; angles in rad unless the key ends in `_deg`.
- A file may start with `extends: base.yaml` and give only what differs (deep-merged). `team:`
  generates the agents instead of an `agents:` list. Each agent's `controller:` takes overrides
  of `controller.leader` or `controller.follower` (its own role's), deep-merged for it alone.
"""


def _cell(text: str) -> str:
    return text.replace("``", "`").replace("|", "\\|")


def reference_markdown() -> str:
    """docs/config.md: one table per top-level key."""
    out = [_INTRO]
    heading = None
    for r in reference_rows():
        top = re.split(r"[.\[]", r.path, maxsplit=1)[0]
        if top != heading:
            heading = top
            out += ["", f"## `{top}`", "", "| Key | Type | Default | Unit | Description |"]
            out.append("|---|---|---|---|---|")
        kind = ("section: " if r.section else "") + r.type
        default = (
            r.default if r.default.startswith("required") or not r.default else f"`{r.default}`"
        )
        out.append(
            f"| `{r.path}` | {_cell(kind)} | {_cell(default)} | {r.unit} | {_cell(r.text)} |"
        )
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cotransport_sim.schema", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--markdown", action="store_true", help="print the reference (docs/config.md) instead"
    )
    args = p.parse_args(argv)
    if args.markdown:
        sys.stdout.write(reference_markdown())
    else:
        print(json.dumps(scenario_schema(), indent=2, ensure_ascii=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
