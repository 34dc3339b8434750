"""The ROS parameter layout of an :class:`~cotransport_agent.config.AgentConfig` (pure, no ROS).

An agent node declares one typed, read-only parameter per leaf of its config, named by the key
path, so ``ros2 param list /follower_1/controller`` shows exactly what that agent knows::

    role: follower               team_size: 4            control_hz: 100.0
    attachments: [x1, y1, x2, y2]                         (points are flattened row by row)
    load.mass  load.inertia  load.protected_points: [x, y, x, y, ...]
    lasers.count: 1              lasers.0.mount: [x, y, yaw]   lasers.0.beams: 109 ...
    follower.k_a  follower.trust.error_scale.d  follower.qp.max_constraints ...
    leader.trajectory.type: circle   leader.trajectory.radius ...   (leader only)

Rules: nested models join with ``.``; a list of models is ``<key>.count`` plus ``<key>.<i>.*``;
a tagged union (the trajectory) is ``<key>.type`` plus the chosen member's fields; a mapping
with fixed keys is one parameter per key; numbers in (nested) tuples and lists are one flat
``double[]``. An optional value that is ``None`` is simply absent (declared without a value).
The agent's name is not a parameter: it is the node's namespace.
"""

from __future__ import annotations

import types
import typing
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from cotransport_agent.config import AgentConfig

BOOL, INTEGER, DOUBLE, STRING, DOUBLE_ARRAY = "bool", "integer", "double", "string", "double[]"
_SKIP_TOP = frozenset({"name"})


QOS_OVERRIDES = "qos_overrides."
"""Parameters under this prefix are rclpy's QoS overrides (``qos_overrides./topic.publisher.
depth`` ...): accepted wherever they are given, never an unknown parameter."""

_ROS_ARGS, _END = "--ros-args", "--"
_PARAM_FLAGS = ("-p", "--param")
_FILE_FLAG = "--params-file"
_VALUE_FLAGS = frozenset(
    {"-r", "--remap", "-e", "--enclave", "--log-level", "--log-config-file", "--log-file-name"}
)


@dataclass(frozen=True)
class GivenParameters:
    """The parameter names a node was given: ``explicit`` ones name it (``-p name:=value``,
    ``-p <node>:name:=value``, a params-file section of its own full name, ``parameter_overrides``)
    and must be its own; ``shared`` ones come from a params-file section that matches it by a
    wildcard (``/**``, ``/*/controller``): meant for many nodes, so a name the node does not
    declare is someone else's."""

    explicit: frozenset[str]
    shared: frozenset[str]


def ros_arguments(argv: Sequence[str]) -> list[str]:
    """The ROS arguments of a command line: everything after each ``--ros-args`` up to the next
    ``--`` (rcl's rule)."""
    out: list[str] = []
    inside = False
    for arg in argv:
        if arg == _ROS_ARGS:
            inside = True
        elif arg == _END:
            inside = False
        elif inside:
            out.append(arg)
    return out


def _flatten(prefix: str, value: Any, out: list[str]) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}{k}.", v, out)
    else:
        out.append(prefix[:-1])


def _node_sections(doc: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, list[str]]]:
    """``(node name pattern, parameter names)`` of every ``ros__parameters`` section of a
    params file, nested namespaces joined with ``/``."""
    if not isinstance(doc, Mapping):
        return
    for key, value in doc.items():
        if key == "ros__parameters":
            names: list[str] = []
            if isinstance(value, Mapping):
                _flatten("", value, names)
            yield "/" + "/".join(t for p in path for t in str(p).split("/") if t), names
        else:
            yield from _node_sections(value, (*path, str(key)))


def _matches(pattern: str, tokens: list[str]) -> bool:
    """rcl's node-name wildcards: ``*`` one token, ``**`` any number of them (none too)."""
    pat = [t for t in pattern.split("/") if t]

    def match(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(tokens)
        if pat[i] == "**":
            return any(match(i + 1, k) for k in range(j, len(tokens) + 1))
        return j < len(tokens) and pat[i] in ("*", tokens[j]) and match(i + 1, j + 1)

    return match(0, 0)


def given_parameters(
    argv: Sequence[str], node_name: str, namespace: str, overrides: Iterable[str] = ()
) -> GivenParameters:
    """The parameters a command line (``argv``, as passed to ``rclpy.init``) and the node's
    ``parameter_overrides`` give the node ``node_name`` in ``namespace`` (see
    :class:`GivenParameters`). Params files are read as rcl reads them (nested namespaces,
    wildcards); one that cannot be read is left to rcl, which refuses it before any node."""
    fqn = [t for t in f"{namespace}/{node_name}".split("/") if t]
    explicit, shared = set(overrides), set()
    args = ros_arguments(argv)
    i = 0
    while i < len(args):
        flag = args[i]
        value = args[i + 1] if i + 1 < len(args) else ""
        i += 2 if flag in _PARAM_FLAGS or flag == _FILE_FLAG or flag in _VALUE_FLAGS else 1
        if flag in _PARAM_FLAGS:
            name, sep, _ = value.partition(":=")
            if not sep:
                continue
            node, colon, param = name.rpartition(":")
            if not colon or node.strip("/") in (node_name, "/".join(fqn)):
                explicit.add(param)
        elif flag == _FILE_FLAG:
            try:
                doc = yaml.safe_load(Path(value).read_text())
            except (OSError, yaml.YAMLError):
                continue
            for pattern, names in _node_sections(doc):
                if not _matches(pattern, fqn):
                    continue
                (shared if "*" in pattern else explicit).update(names)
    return GivenParameters(frozenset(explicit), frozenset(shared - explicit))


def unknown_overrides(node, argv: Sequence[str], overrides: Iterable[str] = ()) -> list[str]:
    """The parameters given to ``node`` by name (:func:`given_parameters`) that it never
    declared: rclpy ignores those silently, so a typo would go unnoticed. A shared params file's
    (``/**``) and rclpy's ``qos_overrides.*`` are accepted. Public rclpy API only
    (``get_name``, ``get_namespace``, ``has_parameter``)."""
    given = given_parameters(argv, node.get_name(), node.get_namespace(), overrides)
    return sorted(
        name
        for name in given.explicit
        if not name.startswith(QOS_OVERRIDES) and not node.has_parameter(name)
    )


class ParameterError(ValueError):
    """A parameter value broke a rule; ``str()`` is ``<parameter>: <rule>``."""

    def __init__(self, name: str, rule: str) -> None:
        super().__init__(f"{name}: {rule}" if name else rule)
        self.name = name
        self.rule = rule


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One declared parameter: name, ROS type, default (``None``: declared without a value),
    description, and for ``double[]`` the length of each flattened row (``None``: a flat
    vector)."""

    name: str
    kind: str
    default: Any
    description: str
    row: int | None = None
    structural: bool = False
    """A ``.count`` or ``.type`` parameter: later names depend on its value."""
    low: float | None = None
    high: float | None = None
    """The schema's bounds of a number (inclusive here; a strict bound of the schema is
    still enforced by the validation), shown as the descriptor's range."""
    choices: tuple[str, ...] | None = None
    """The values a string of the schema may take (a ``Literal``), if it names them."""


def bounds(constraints: Iterable[Any]) -> tuple[float | None, float | None]:
    """The tightest lower and upper bound among pydantic / ``annotated_types`` constraints
    (``Gt``, ``Ge``, ``Lt``, ``Le``, ``Interval``, a nested ``FieldInfo``)."""
    low = high = None
    for c in constraints:
        if isinstance(c, FieldInfo):
            sub = bounds(c.metadata)
            pairs = [("ge", sub[0]), ("le", sub[1])]
        else:
            pairs = [(k, getattr(c, k, None)) for k in ("gt", "ge", "lt", "le")]
        for k, v in pairs:
            if v is None or isinstance(v, bool) or not isinstance(v, int | float):
                continue
            if k in ("gt", "ge"):
                low = v if low is None else max(low, v)
            else:
                high = v if high is None else min(high, v)
    return low, high


def _annotated(ann: Any) -> list[Any]:
    """The metadata of every ``Annotated`` layer of ``ann`` (through ``Optional``)."""
    out: list[Any] = []
    while True:
        origin = typing.get_origin(ann)
        if origin is typing.Annotated:
            out += list(ann.__metadata__)
            ann = typing.get_args(ann)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            if len(args) != 1:
                return out
            ann = args[0]
        else:
            return out


def _unwrap(ann: Any) -> Any:
    """The annotation without ``Annotated`` and ``Optional`` (``None`` is how an absent
    parameter reads, whatever the type)."""
    while True:
        origin = typing.get_origin(ann)
        if origin is typing.Annotated:
            ann = typing.get_args(ann)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            if len(args) != 1:
                return typing.Union[tuple(args)]  # noqa: UP007
            ann = args[0]
        else:
            return ann


def _is_model(ann: Any) -> bool:
    return isinstance(ann, type) and issubclass(ann, BaseModel)


def _union_members(ann: Any) -> list[type[BaseModel]] | None:
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        members = [_unwrap(a) for a in typing.get_args(ann)]
        if all(_is_model(m) for m in members):
            return members
    return None


def _tag(model: type[BaseModel]) -> str:
    return typing.get_args(_unwrap(model.model_fields["type"].annotation))[0]


def _numeric_array(ann: Any) -> tuple[bool, int | None]:
    """Whether ``ann`` is a (nested) tuple/list of numbers, and its row length if nested."""
    origin = typing.get_origin(ann)
    if origin not in (tuple, list):
        return False, None
    args = [a for a in typing.get_args(ann) if a is not Ellipsis]
    inner = _unwrap(args[0]) if args else None
    if inner in (float, int):
        return True, None
    if typing.get_origin(inner) in (tuple, list):
        ok, sub = _numeric_array(inner)
        if ok and sub is None:
            return True, len([a for a in typing.get_args(inner) if a is not Ellipsis])
    return False, None


def _scalar_kind(ann: Any) -> str | None:
    if ann is bool:
        return BOOL
    if ann is int:
        return INTEGER
    if ann is float:
        return DOUBLE
    if ann is str:
        return STRING
    if typing.get_origin(ann) is Literal:
        values = typing.get_args(ann)
        return STRING if all(isinstance(v, str) for v in values) else None
    return None


def _description(field: Any, ann: Any) -> str:
    text = (field.description or "").strip()
    if typing.get_origin(ann) is Literal:
        text = (text + " " if text else "") + "One of: " + ", ".join(typing.get_args(ann)) + "."
    return text


def _field_default(field: Any, instance: BaseModel | None, fname: str) -> Any:
    if instance is not None:
        return getattr(instance, fname)
    if field.is_required():
        return None
    return field.get_default(call_default_factory=True)


def parameter_specs(lookup: Callable[[str], Any]) -> Iterator[ParamSpec]:
    """Every parameter of an agent, in declaration order.

    ``lookup(name)`` returns the value a structural parameter (``.count``, ``.type``) got once
    declared; the generator calls it right after yielding that parameter, so a node can
    ``declare`` each spec as it comes.
    """
    yield from _agent_specs(None, lookup)


def _agent_specs(config: AgentConfig | None, lookup: Callable[[str], Any]) -> Iterator[ParamSpec]:
    """AgentConfig's fields; the section of the other role is left out (an agent's gains are
    its own role's only)."""
    skip = set(_SKIP_TOP)
    for fname, field in AgentConfig.model_fields.items():
        if fname in skip:
            continue
        default = _field_default(field, config, fname)
        yield from _field_specs(fname, field, field.annotation, default, lookup)
        if fname == "role":
            role = lookup("role")
            skip |= (
                {"follower"} if role == "leader" else {"leader"} if role == "follower" else set()
            )


def _model_specs(
    model: type[BaseModel],
    prefix: str,
    instance: BaseModel | None,
    lookup: Callable[[str], Any],
    skip: frozenset[str] = frozenset(),
) -> Iterator[ParamSpec]:
    for fname, field in model.model_fields.items():
        if fname in skip:
            continue
        default = _field_default(field, instance, fname)
        yield from _field_specs(prefix + fname, field, field.annotation, default, lookup)


def _field_specs(
    name: str, field: Any, annotation: Any, default: Any, lookup: Callable[[str], Any]
) -> Iterator[ParamSpec]:
    ann = _unwrap(annotation)
    desc = _description(field, ann)
    members = _union_members(ann)
    if members is not None:
        tag = _tag(type(default)) if isinstance(default, BaseModel) else ""
        tags = [_tag(m) for m in members]
        yield ParamSpec(
            f"{name}.type",
            STRING,
            tag,
            f"{desc} One of: {', '.join(tags)}; empty for none.".strip(),
            structural=True,
        )
        chosen = lookup(f"{name}.type") or ""
        if chosen:
            if chosen not in tags:
                raise ParameterError(f"{name}.type", f"must be one of {', '.join(tags)}")
            member = members[tags.index(chosen)]
            inst = default if isinstance(default, member) else None
            yield from _model_specs(member, f"{name}.", inst, lookup, skip=frozenset({"type"}))
        return
    if _is_model(ann):
        yield from _model_specs(ann, f"{name}.", default, lookup)
        return
    origin = typing.get_origin(ann)
    if origin is list and _is_model(_unwrap(typing.get_args(ann)[0])):
        item = _unwrap(typing.get_args(ann)[0])
        yield ParamSpec(
            f"{name}.count", INTEGER, len(default or []), f"Number of {name}.", structural=True
        )
        count = int(lookup(f"{name}.count") or 0)
        if count < 0:
            raise ParameterError(f"{name}.count", "must be >= 0")
        items = list(default or [])
        for i in range(count):
            inst = items[i] if i < len(items) else None
            yield from _model_specs(item, f"{name}.{i}.", inst, lookup)
        return
    if origin is dict:
        key_ann, value_ann = typing.get_args(ann)
        kind = _scalar_kind(_unwrap(value_ann))
        keys = typing.get_args(_unwrap(key_ann))
        if kind is None or not keys:
            raise TypeError(f"{name}: unsupported mapping type {ann}")
        low, high = bounds(_annotated(value_ann))
        for key in keys:
            dv = default.get(key) if isinstance(default, Mapping) else None
            yield ParamSpec(f"{name}.{key}", kind, dv, desc, low=low, high=high)
        return
    is_array, row = _numeric_array(ann)
    if is_array:
        yield ParamSpec(name, DOUBLE_ARRAY, None if default is None else _flat(default), desc, row)
        return
    kind = _scalar_kind(ann)
    if kind is None:
        raise TypeError(f"{name}: unsupported parameter type {ann}")
    low, high = bounds([*field.metadata, *_annotated(annotation)])
    if kind in (INTEGER, DOUBLE):
        yield ParamSpec(name, kind, default, desc, low=low, high=high)
    elif typing.get_origin(ann) is Literal and kind == STRING:
        yield ParamSpec(name, kind, default, desc, choices=typing.get_args(ann))
    else:
        yield ParamSpec(name, kind, default, desc)


def _flat(value: Any) -> list[float]:
    out: list[float] = []
    for v in value:
        if isinstance(v, list | tuple):
            out += [float(x) for x in v]
        else:
            out.append(float(v))
    return out


ROLE_SECTIONS = frozenset(
    r
    for r in typing.get_args(_unwrap(AgentConfig.model_fields["role"].annotation))
    if r in AgentConfig.model_fields
)
"""The sections of an :class:`AgentConfig` named after a role (its gains): ``leader``,
``follower``. Everything else in it is what the agent *is*."""

RUNTIME_NOTE = "Settable while the node runs: applied at its next control step."


def fixed_reason(spec: ParamSpec) -> str:
    """Why ``spec`` is read-only while an agent node runs, from its place in the schema alone
    (empty: it may be set at runtime, unless :func:`interface_parameters` says otherwise):
    everything outside the role's gains (``role``, ``team_size``, ``control_hz``,
    ``attachments``, ``load.*``, ``lasers.*``) is what the agent is, and a ``.count`` or
    ``.type`` decides which other parameters exist."""
    top = spec.name.split(".")[0]
    if top not in ROLE_SECTIONS:
        return f"{top} is part of what the agent is, fixed while its node runs (restart it)"
    if spec.structural:
        return "it decides which other parameters exist, fixed while the node runs (restart it)"
    return ""


def node_interface(config: AgentConfig) -> tuple[Any, ...]:
    """What an agent node builds its subscriptions and sensor buffers from: a change to any
    of these needs a new node (its role, its lasers, whether it takes ``cmd_vel``)."""
    return (config.role, len(config.lasers), config.takes_cmd_vel)


def interface_parameters(name: str, values: Mapping[str, Any]) -> dict[str, str]:
    """Of agent ``name``'s parameters (``values`` as declared), the choices (``Literal``
    strings of its role's gains) of which another value, valid with the rest, would change
    :func:`node_interface` (the leader's ``input``: a ``cmd_vel`` subscription or none), each
    with the reason it is read-only."""
    base = node_interface(from_parameters(name, values))
    out = {}
    for spec in parameter_specs(values.get):
        if not spec.choices or fixed_reason(spec):
            continue
        for choice in spec.choices:
            if choice == values.get(spec.name):
                continue
            try:
                other = from_parameters(name, {**values, spec.name: choice})
            except ParameterError:
                continue
            if node_interface(other) != base:
                out[spec.name] = (
                    "it changes the node's subscriptions, fixed while the node runs (restart it)"
                )
                break
    return out


def to_parameters(config: AgentConfig) -> dict[str, Any]:
    """``config`` as ROS parameter values (what an agent's params file holds)."""
    out: dict[str, Any] = {}

    def lookup(name: str) -> Any:
        return out.get(name)

    for spec in _agent_specs(config, lookup):
        if spec.default is not None:
            out[spec.name] = spec.default
    return out


def from_parameters(name: str, values: Mapping[str, Any]) -> AgentConfig:
    """The :class:`AgentConfig` of agent ``name`` from its parameter values (absent or ``None``:
    the schema default or ``None``). Raises :class:`ParameterError` naming the parameter."""
    data: dict[str, Any] = {"name": name}
    specs = list(parameter_specs(lambda n: values.get(n)))
    known = {s.name for s in specs}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ParameterError(unknown[0], "not a parameter of this agent")
    for spec in specs:
        v = values.get(spec.name)
        if v is None or (spec.structural and spec.name.endswith(".type") and v == ""):
            continue
        if spec.kind == DOUBLE_ARRAY and spec.row is not None:
            v = list(v)
            if len(v) % spec.row:
                raise ParameterError(spec.name, f"needs a multiple of {spec.row} numbers")
            v = [v[i : i + spec.row] for i in range(0, len(v), spec.row)]
        _assign(data, spec.name, v, spec)
    try:
        return AgentConfig.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        path = _param_path(err["loc"], data)
        msg = err["msg"].removeprefix("Value error, ")
        parts = path.split(".")
        for n in range(len(parts), 0, -1):  # an array element: name the array
            if ".".join(parts[:n]) in known:
                path = ".".join(parts[:n])
                break
        if not path and "trajectory" in msg:
            path = "leader.trajectory.type"
        raise ParameterError(path, msg) from None


def _assign(data: dict[str, Any], dotted: str, value: Any, spec: ParamSpec) -> None:
    parts = dotted.split(".")
    if spec.structural and parts[-1] == "count":
        node = data
        for p in parts[:-2]:
            node = node.setdefault(p, {})
        node.setdefault(parts[-2], [{} for _ in range(int(value))])
        return
    node: Any = data
    for p in parts[:-1]:
        if isinstance(node, list):
            node = node[int(p)]
        else:
            node = node.setdefault(p, {})
    if isinstance(node, list):
        node[int(parts[-1])] = value
    else:
        node[parts[-1]] = value


def _param_path(loc: tuple[Any, ...], data: Any) -> str:
    """The parameter name of a validation error's location (union tags dropped)."""
    parts, node = [], data
    for p in loc:
        if isinstance(node, dict) and p not in node and node.get("type") == p:
            continue
        if isinstance(node, dict) and p in node:
            node = node[p]
        elif isinstance(node, list) and isinstance(p, int) and p < len(node):
            node = node[p]
        else:
            node = None
        if isinstance(p, str) and p.startswith("function-"):
            continue
        parts.append(str(p))
    return ".".join(parts)
