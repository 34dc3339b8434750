"""Deployment files from a scenario: a docker compose file with one container per node, and the
SROS2 access control that enforces the no-communication rule in DDS.

    python -m cotransport_sim.deploy compose [--config PATH] [--set KEY=VALUE ...] [--seed N]
        [--duration S] [--mode M] [--domain-id N] [--secure KEYSTORE] [--out FILE | --dir DIR]
    python -m cotransport_sim.deploy sros2 [--config PATH] [--set KEY=VALUE ...]
        [--domain-id N] --out DIR

``compose`` writes every node's params file into ``<dir>/params/`` (the files
:func:`cotransport_sim.launch.write_params` writes, the simulator's pointed at container paths)
and prints the compose file, or writes it to ``--out FILE`` (then ``<dir>`` is FILE's folder):
one service per node, each mounting only its own params file, all on one network, discovery
over the subnet. ``--secure KEYSTORE`` (a keystore folder, relative to ``<dir>``) adds DDS
security in enforce mode and mounts only each service's own enclave.

``sros2`` writes an SROS2 keystore skeleton into DIR: ``policy.xml`` (one enclave per node),
``keystore/enclaves/governance.xml``, each enclave's ``permissions.xml`` (what
``ros2 security create_permission`` makes of the policy) and ``create_keystore.sh``, which makes
the keys and certificates and signs everything with ``ros2 security`` (a system ROS 2 install or
the Docker image). Exit code 2 for bad input, which prints one line.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import yaml

from cotransport_msgs_py.topics import (
    AGENT_NODE,
    CLOCK_TOPIC,
    DIAGNOSTICS_BUS,
    LOAD_ODOM_TOPIC,
    OBSTACLES_TOPIC,
    SCENE_TOPIC,
    SIM_NODE,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    agent_subscriptions,
    cmd_vel_topic,
    diagnostics_topic,
    odom_topic,
    scan_topic,
    wrench_topic,
)
from cotransport_sim.launch import IN_PROCESS_ONLY, node_commands, node_name, write_params
from cotransport_sim.run import parse_overrides
from cotransport_sim.scenario import (
    DEFAULT_CONFIG,
    ConfigError,
    Scenario,
    exit_config_error,
    load_scenario,
)
from cotransport_sim.share import SOURCE_ROOT
from cotransport_sim.sim_control import SERVICES as SIMULATION_SERVICES
from cotransport_sim.sim_control import STEPS_ACTION, TRIGGER_SERVICES

REPO = SOURCE_ROOT
"""The checkout: the compose files build the image from it."""
IMAGE = "cotransport:jazzy"
DOCKERFILE = "docker/Dockerfile"
NETWORK = "cotransport"
CONTAINER_PARAMS = "/cotransport/params"
CONTAINER_OUT = "/cotransport/out"
CONTAINER_KEYSTORE = "/cotransport/keystore"
SCENARIO_FILE = "scenario.yaml"
RESULTS_DIR = "runs/compose"
"""Where the simulator's outputs land on the host, relative to the repository."""
DISCOVERY_RANGE = "SUBNET"
RUN_AS = "${COTRANSPORT_UID:-1000}:${COTRANSPORT_GID:-1000}"
"""Every container's user: the owner of what they bind-mount, the results folder the simulator
writes and the enclaves' private keys (the image's user is 1000:1000; set COTRANSPORT_UID and
COTRANSPORT_GID to yours if they differ)."""
ENCLAVE_ROOT = "/cotransport"
OPERATOR = "operator"
"""The enclave of a human leader's teleop node (only with a ``cmd_vel`` leader): it may publish
that leader's ``cmd_vel`` and read ``/clock``, nothing else."""
OBSERVER = "observer"
"""The enclave for tools (ros2 CLI, ros2 bag, RViz) in secure mode: they may read everything and
publish nothing that a node reads."""

NODE_PUBLICATIONS = ("/rosout", "/parameter_events")
"""What every rclpy node publishes: its log and its parameter events."""
PARAMETER_SERVICES = (
    "describe_parameters",
    "get_parameter_types",
    "get_parameters",
    "get_type_description",
    "list_parameters",
    "set_parameters",
    "set_parameters_atomically",
)
"""The services every Jazzy node serves under its own name (``~/...``)."""
SIM_SERVICES = tuple(sorted(TRIGGER_SERVICES)) + tuple(sorted(SIMULATION_SERVICES))
"""The simulator's own services: the ``std_srvs/Trigger`` ones and, where the image has
simulation_interfaces (ours does), its five (``/cotransport_sim/<name>``)."""
ACTION_SERVICES = ("_action/cancel_goal", "_action/get_result", "_action/send_goal")
ACTION_TOPICS = ("_action/feedback", "_action/status")
"""What an action server serves and publishes under the action's name (the simulator's
``SimulateSteps``, ``/cotransport_sim/simulate_steps``)."""
AGENT_SERVICES = ("activate", "deactivate")
"""An agent's own ``std_srvs/Trigger`` services (``~/activate``, ``~/deactivate``)."""
ROS_DISCOVERY_TOPIC = "ros_discovery_info"
"""The graph topic of rmw_fastrtps (a DDS topic name, no ``rt/`` prefix)."""
VALIDITY = ("2025-01-01T00:00:00", "2035-01-01T00:00:00")
"""The permissions' validity in the reviewed files; ``ros2 security create_permission`` writes
the enclave certificate's instead."""


def _node_fqn(label: str) -> tuple[str, str]:
    """(namespace, node name) of a node label of :func:`write_params` (root namespace)."""
    ns, _, name = node_name(label).rpartition("/")
    return ns or "/", name


def enclave(label: str) -> str:
    """The SROS2 enclave of a node: ``/cotransport/cotransport_sim``,
    ``/cotransport/<agent>/controller`` (or ``/cotransport/observer`` for the tools)."""
    if label in (SIM_NODE, OBSERVER, OPERATOR):
        return f"{ENCLAVE_ROOT}/{label}"
    return f"{ENCLAVE_ROOT}/{label}/{AGENT_NODE}"


def node_labels(scenario: Scenario) -> list[str]:
    """The node labels of :func:`write_params`: the simulator, then every agent."""
    return [SIM_NODE, *scenario.agent_names()]


def check_nodes(scenario: Scenario, nodes: list[str]) -> list[str]:
    """``nodes`` in the scenario's order, or :class:`ConfigError` naming an unknown one."""
    known = node_labels(scenario)
    for n in nodes:
        if n not in known:
            raise ConfigError("--node", f"unknown node {n!r}: one of {', '.join(known)}")
    return [n for n in known if n in nodes]


# -- params -------------------------------------------------------------------------------------
def container_params(scenario: Scenario, mode: str, duration_s: float) -> dict[str, str]:
    """Every params file a container mounts, by file name: ``<node label>.yaml`` as
    :func:`write_params` writes it, and the simulator's ``scenario.yaml``. The simulator's file
    points at the container paths and writes the outputs itself (nobody converts a record)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        files = write_params(scenario, out, mode, duration_s)
        texts = {f"{label}.yaml": path.read_text() for label, path in files.items()}
        texts[SCENARIO_FILE] = (out / SCENARIO_FILE).read_text()
    sim = f"{SIM_NODE}.yaml"
    doc = yaml.safe_load(texts[sim])
    doc[f"/{SIM_NODE}"]["ros__parameters"].update(
        {
            "scenario_file": f"{CONTAINER_PARAMS}/{SCENARIO_FILE}",
            "record_file": "",
            "out_dir": CONTAINER_OUT,
        }
    )
    texts[sim] = yaml.safe_dump(doc, sort_keys=False)
    return texts


def service_files(label: str) -> list[str]:
    """The params files the service of node ``label`` mounts (its own, nothing else)."""
    own = [f"{label}.yaml"]
    return [*own, SCENARIO_FILE] if label == SIM_NODE else own


# -- compose ------------------------------------------------------------------------------------
def bind_source(path: str | Path) -> str:
    """A bind mount's source as Compose reads it: a relative path must start with ``./`` or
    ``../``, or Compose takes it for the name of a volume ("refers to undefined volume")."""
    text = Path(path).as_posix()
    return text if text.startswith(("/", "./", "../", "~")) else f"./{text}"


def compose_document(
    scenario: Scenario,
    mode: str,
    duration_s: float,
    *,
    compose_dir: Path,
    domain_id: int = 0,
    keystore: str | None = None,
    nodes: list[str] | None = None,
    host_network: bool = False,
) -> dict[str, Any]:
    """The compose file (as a mapping) for a compose file in ``compose_dir`` whose params are in
    ``compose_dir/params``: a service per node (or per node of ``nodes``), all on one image
    that the first service builds. ``keystore`` (relative to ``compose_dir``) turns on DDS
    security; ``host_network`` puts the containers on the host's network (discovery across
    hosts) instead of one bridge network, and in its IPC and PID namespaces: Fast DDS takes
    participants with the same host id for one machine and talks to them over shared memory,
    which only works when they share /dev/shm and see each other's processes."""
    labels = node_labels(scenario) if nodes is None else nodes
    container_files = {label: Path(CONTAINER_PARAMS) / f"{label}.yaml" for label in labels}
    commands = node_commands(container_files, python="python3")
    context = Path(os.path.relpath(REPO.resolve(), compose_dir.resolve())).as_posix()
    results = Path(os.path.relpath((REPO / RESULTS_DIR).resolve(), compose_dir.resolve()))
    services: dict[str, Any] = {}
    for label in labels:
        env = {
            "ROS_DOMAIN_ID": str(domain_id),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": DISCOVERY_RANGE,
            "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
            "PYTHONUNBUFFERED": "1",
        }
        volumes = [f"{bind_source(Path('params', name))}:{CONTAINER_PARAMS}/{name}:ro"
                   for name in service_files(label)]  # fmt: skip
        if label == SIM_NODE:
            volumes.append(f"{bind_source(results)}:{CONTAINER_OUT}")
        if keystore is not None:
            env.update(
                {
                    "ROS_SECURITY_KEYSTORE": CONTAINER_KEYSTORE,
                    "ROS_SECURITY_ENABLE": "true",
                    "ROS_SECURITY_STRATEGY": "Enforce",
                    "ROS_SECURITY_ENCLAVE": enclave(label),
                }
            )
            path = f"enclaves{enclave(label)}"
            volumes.append(f"{bind_source(Path(keystore, path))}:{CONTAINER_KEYSTORE}/{path}:ro")
        network = (
            {"network_mode": "host", "ipc": "host", "pid": "host"}
            if host_network
            else {"networks": [NETWORK]}
        )
        services[label] = {
            "image": IMAGE,
            **({} if services else {"build": {"context": context, "dockerfile": DOCKERFILE}}),
            "user": RUN_AS,
            "command": commands[label],
            "environment": env,
            "volumes": volumes,
            **network,
            "init": True,
            "restart": "no",
        }
    doc: dict[str, Any] = {"name": "cotransport", "services": services}
    if not host_network:
        doc["networks"] = {NETWORK: {}}
    return doc


def render_compose(doc: dict[str, Any], how: str, path: str = "docker/compose.yaml") -> str:
    """The compose file's text, headed by the command that made it and the one that runs it
    (``path``: where the file is, from the repository root)."""
    up = f"docker compose -f {path} up --build"
    if SIM_NODE in doc["services"]:
        up = f"mkdir -p {RESULTS_DIR} && {up} --exit-code-from {SIM_NODE}"
    head = (
        f"# Generated by: {how}\n"
        "# Do not edit: regenerate it (tests/test_deploy.py checks that it is current).\n"
        f"# {up}\n"
    )
    return head + yaml.safe_dump(doc, sort_keys=False, width=100)


def write_params_dir(params_dir: Path, texts: dict[str, str]) -> None:
    """``params_dir`` holding exactly these files (other ``*.yaml`` there are removed)."""
    params_dir.mkdir(parents=True, exist_ok=True)
    for stale in params_dir.glob("*.yaml"):
        if stale.name not in texts:
            stale.unlink()
    for name, text in texts.items():
        (params_dir / name).write_text(text)


# -- SROS2 --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Grant:
    """What one node may do on the DDS bus, in ROS names (before the ``rt/`` / ``rq/`` / ``rr/``
    mangling): topics it publishes and subscribes to, services it serves and calls."""

    label: str
    namespace: str
    node: str
    publish: frozenset[str]
    subscribe: frozenset[str]
    reply: frozenset[str]
    request: frozenset[str] = frozenset()

    @property
    def enclave(self) -> str:
        return enclave(self.label)


def _own_services(namespace: str, node: str, names: tuple[str, ...]) -> frozenset[str]:
    base = namespace.rstrip("/") + "/" + node
    return frozenset(f"{base}/{s}" for s in names)


def agent_publications(agent: str) -> frozenset[str]:
    """The topics ``agent``'s node publishes: its wrench, its diagnostics, the diagnostics bus
    and what every node publishes."""
    return frozenset({wrench_topic(agent), diagnostics_topic(agent), DIAGNOSTICS_BUS,
                      *NODE_PUBLICATIONS})  # fmt: skip


def sensor_topics(scenario: Scenario) -> frozenset[str]:
    """The sensor topics of a run: every agent's odom, the scans of agents with lasers, the
    clock, ground truth, obstacles, the RViz scene and TF. Only the simulator may publish them."""
    agents = scenario.agent_configs()
    return frozenset(
        {CLOCK_TOPIC, LOAD_ODOM_TOPIC, OBSTACLES_TOPIC, SCENE_TOPIC, TF_TOPIC, TF_STATIC_TOPIC}
        | {odom_topic(a) for a in agents}
        | {scan_topic(a) for a, cfg in agents.items() if cfg.lasers}
    )


def grants(scenario: Scenario) -> dict[str, Grant]:
    """One grant per node of the scenario (the simulator first), the operator of a cmd_vel
    leader if there is one, then the tools' observer."""
    names = scenario.agent_names()
    configs = scenario.agent_configs()
    action = f"{SIM_NODE}/{STEPS_ACTION}"
    out = {
        SIM_NODE: Grant(
            SIM_NODE,
            "/",
            SIM_NODE,
            publish=sensor_topics(scenario)
            | set(NODE_PUBLICATIONS)
            | {DIAGNOSTICS_BUS}
            | _own_services("/", action, ACTION_TOPICS),
            subscribe=frozenset(
                {wrench_topic(a) for a in names}
                | {diagnostics_topic(a) for a in names}
                | {DIAGNOSTICS_BUS}  # recording a bag
            ),
            reply=_own_services("/", SIM_NODE, PARAMETER_SERVICES + SIM_SERVICES)
            | _own_services("/", action, ACTION_SERVICES),
        )
    }
    for a in names:
        ns, node = _node_fqn(a)
        out[a] = Grant(
            a,
            ns,
            node,
            publish=agent_publications(a),
            subscribe=agent_subscriptions(a, cmd_vel=configs[a].takes_cmd_vel),
            reply=_own_services(ns, node, PARAMETER_SERVICES + AGENT_SERVICES),
        )
    leaders = [a for a in names if configs[a].takes_cmd_vel]
    if leaders:
        out[OPERATOR] = Grant(
            OPERATOR,
            "/",
            "*",
            publish=frozenset({cmd_vel_topic(a) for a in leaders} | set(NODE_PUBLICATIONS)),
            subscribe=frozenset({CLOCK_TOPIC}),
            reply=frozenset(),
        )
    out[OBSERVER] = Grant(
        OBSERVER,
        "/",
        "*",
        publish=frozenset(NODE_PUBLICATIONS),
        subscribe=frozenset({"/*"}),
        reply=frozenset({"/*"}),
        request=frozenset({"/*"}),
    )
    return out


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    e = ET.SubElement(parent, tag, attrib)
    if text is not None:
        e.text = text
    return e


def _xml(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "unicode") + "\n"


def policy_xml(all_grants: dict[str, Grant]) -> str:
    """The SROS2 policy (format 0.2.0) with one enclave and one profile per grant, for
    ``ros2 security create_permission KEYSTORE ENCLAVE policy.xml``."""
    root = ET.Element("policy", version="0.2.0")
    enclaves = _sub(root, "enclaves")
    for g in all_grants.values():
        profile = _sub(
            _sub(_sub(enclaves, "enclave", path=g.enclave), "profiles"),
            "profile",
            ns=g.namespace,
            node=g.node,
        )
        for kind, names, attr in (
            ("topics", g.publish, "publish"),
            ("topics", g.subscribe, "subscribe"),
            ("services", g.reply, "reply"),
            ("services", g.request, "request"),
        ):
            if names:
                block = _sub(profile, kind, **{attr: "ALLOW"})
                for name in sorted(names):
                    _sub(block, kind[:-1], name)
    return _xml(root)


def dds_topics(g: Grant) -> tuple[list[str], list[str]]:
    """(publish, subscribe) DDS topic names of a grant, as SROS2's permissions template mangles
    them: topics ``rt<name>``; serving a service publishes ``rr<name>Reply`` and subscribes to
    ``rq<name>Request``, calling one the other way round."""
    pub = {f"rt{t}" for t in g.publish}
    pub |= {f"rr{s}Reply" for s in g.reply} | {f"rq{s}Request" for s in g.request}
    sub = {f"rt{t}" for t in g.subscribe}
    sub |= {f"rq{s}Request" for s in g.reply} | {f"rr{s}Reply" for s in g.request}
    return sorted(pub), sorted(sub)


def permissions_xml(g: Grant, domain_id: int, validity: tuple[str, str] = VALIDITY) -> str:
    """The DDS-Security permissions document of one enclave, in the layout
    ``ros2 security create_permission`` writes for rmw_fastrtps_cpp: one allow rule with the
    node's topics, one for the ROS graph topic, everything else denied."""
    root = ET.Element(
        "dds",
        {
            "xmlns:xsi": "http://www.w3.org/2001/XMLSchema-instance",
            "xsi:noNamespaceSchemaLocation": "http://www.omg.org/spec/DDS-SECURITY/20170901/"
            "omg_shared_ca_permissions.xsd",
        },
    )
    grant = _sub(_sub(root, "permissions"), "grant", name=g.enclave)
    _sub(grant, "subject_name", f"CN={g.enclave}")
    valid = _sub(grant, "validity")
    _sub(valid, "not_before", validity[0])
    _sub(valid, "not_after", validity[1])
    pub, sub = dds_topics(g)
    for publish, subscribe in ((pub, sub), ([ROS_DISCOVERY_TOPIC], [ROS_DISCOVERY_TOPIC])):
        rule = _sub(grant, "allow_rule")
        _sub(_sub(rule, "domains"), "id", str(domain_id))
        for tag, names in (("publish", publish), ("subscribe", subscribe)):
            topics = _sub(_sub(rule, tag), "topics")
            for name in names:
                _sub(topics, "topic", name)
    _sub(grant, "default", "DENY")
    return _xml(root)


def governance_xml(domain_id: int) -> str:
    """SROS2's default governance for ``domain_id``: only authenticated participants join,
    discovery and data encrypted, every topic under read and write access control."""
    root = ET.Element(
        "dds",
        {
            "xmlns:xsi": "http://www.w3.org/2001/XMLSchema-instance",
            "xsi:noNamespaceSchemaLocation": "http://www.omg.org/spec/DDS-SECURITY/20170901/"
            "omg_shared_ca_governance.xsd",
        },
    )
    rule = _sub(_sub(root, "domain_access_rules"), "domain_rule")
    _sub(_sub(rule, "domains"), "id", str(domain_id))
    for tag, value in (
        ("allow_unauthenticated_participants", "false"),
        ("enable_join_access_control", "true"),
        ("discovery_protection_kind", "ENCRYPT"),
        ("liveliness_protection_kind", "ENCRYPT"),
        ("rtps_protection_kind", "SIGN"),
    ):
        _sub(rule, tag, value)
    topic_rule = _sub(_sub(rule, "topic_access_rules"), "topic_rule")
    for tag, value in (
        ("topic_expression", "*"),
        ("enable_discovery_protection", "true"),
        ("enable_liveliness_protection", "true"),
        ("enable_read_access_control", "true"),
        ("enable_write_access_control", "true"),
        ("metadata_protection_kind", "ENCRYPT"),
        ("data_protection_kind", "ENCRYPT"),
    ):
        _sub(topic_rule, tag, value)
    return _xml(root)


def keystore_script(all_grants: dict[str, Grant], domain_id: int) -> str:
    """The shell script that makes the keys and certificates and signs the files with
    ``ros2 security`` (run it where ROS 2 Jazzy is sourced, e.g. in the image)."""
    lines = [
        "#!/usr/bin/env bash",
        "# Generated by python -m cotransport_sim.deploy sros2. Makes the CA, one key and",
        "# certificate per enclave, and signs governance.xml and each enclave's permissions",
        "# (generated from policy.xml by sros2) with it. Needs a sourced ROS 2 Jazzy.",
        "set -euo pipefail",
        'cd "$(dirname "$0")"',
        f"export ROS_DOMAIN_ID={domain_id}",
        "ros2 security create_keystore keystore  # signs the governance.xml already there",
    ]
    for g in all_grants.values():
        e = shlex.quote(g.enclave)
        lines.append(f"ros2 security create_enclave keystore {e}")
        lines.append(f"ros2 security create_permission keystore {e} policy.xml")
    lines.append("# each enclave folder self-contained (a container mounts only its own): the")
    lines.append("# CA certificates and signed governance copied in instead of symlinked")
    lines.append("find keystore/enclaves -mindepth 2 -type l -exec sh -c "
                 "'cp --remove-destination \"$(readlink -f \"$1\")\" \"$1\"' _ {} \\;")  # fmt: skip
    lines.append('echo "keystore ready: $(pwd)/keystore"')
    return "\n".join(lines) + "\n"


def write_sros2(
    scenario: Scenario, out: Path, domain_id: int = 0, nodes: list[str] | None = None
) -> dict[str, Grant]:
    """Write the keystore skeleton into ``out`` (for every node, or those of ``nodes``, and the
    tools' observer); returns the grants."""
    all_grants = {
        k: g
        for k, g in grants(scenario).items()
        if nodes is None or k in nodes or k in (OBSERVER, OPERATOR)
    }
    enclaves = out / "keystore" / "enclaves"
    enclaves.mkdir(parents=True, exist_ok=True)
    (out / "policy.xml").write_text(policy_xml(all_grants))
    (enclaves / "governance.xml").write_text(governance_xml(domain_id))
    for g in all_grants.values():
        d = enclaves / g.enclave.lstrip("/")
        d.mkdir(parents=True, exist_ok=True)
        (d / "permissions.xml").write_text(permissions_xml(g, domain_id))
    script = out / "create_keystore.sh"
    script.write_text(keystore_script(all_grants, domain_id))
    script.chmod(0o755)
    return all_grants


# -- command line -------------------------------------------------------------------------------
def _scenario(args: argparse.Namespace) -> Scenario:
    values = parse_overrides(args.set)
    if getattr(args, "seed", None) is not None:
        values["seed"] = args.seed
    if getattr(args, "mode", None) is not None:
        values["sim.mode"] = args.mode
    scenario = load_scenario(args.config, values)
    if scenario.controller.kind in IN_PROCESS_ONLY:
        raise ConfigError("controller.kind", IN_PROCESS_ONLY[scenario.controller.kind])
    scenario.agent_configs()
    if not 0 <= args.domain_id <= 232:
        raise ConfigError("--domain-id", "must be between 0 and 232")
    duration = getattr(args, "duration", None)
    if duration is not None and not 0 < duration < float("inf"):
        raise ConfigError("--duration", "must be a positive number of seconds")
    return scenario


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cotransport_sim.deploy", description=__doc__.split("\n")[0]
    )
    sub = p.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", default=str(DEFAULT_CONFIG), help="scenario YAML")
    common.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value (repeatable)")  # fmt: skip
    common.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID (default 0)")
    common.add_argument("--node", action="append", default=None, metavar="NODE",
                        help=f"only this node: {SIM_NODE} or an agent (repeatable)")  # fmt: skip
    c = sub.add_parser("compose", parents=[common], help="a docker compose file")
    c.add_argument("--seed", type=int, default=None, help="random seed")
    c.add_argument("--duration", type=float, default=None, help="simulated seconds")
    c.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                   help="timing mode (default: the scenario's sim.mode)")  # fmt: skip
    where = c.add_mutually_exclusive_group()
    where.add_argument("--out", default=None, metavar="FILE", help="write the compose file here")
    where.add_argument("--dir", default="docker", metavar="DIR",
                       help="printing it: the folder it goes into (default docker)")  # fmt: skip
    c.add_argument("--secure", default=None, metavar="KEYSTORE",
                   help="DDS security (Enforce) with this keystore folder, relative to the "
                   "compose file's folder")  # fmt: skip
    c.add_argument("--host-network", action="store_true",
                   help="the host's network (several hosts), not a bridge")  # fmt: skip
    s = sub.add_parser("sros2", parents=[common], help="an SROS2 keystore skeleton")
    s.add_argument("--out", required=True, metavar="DIR", help="folder to write")
    return p


def generator_command(args: argparse.Namespace) -> str:
    """The command that regenerates this output (output paths left out)."""
    config = Path(args.config)
    if config.resolve().is_relative_to(REPO.resolve()):
        config = config.resolve().relative_to(REPO.resolve())
    words = [args.command, "--config", config.as_posix()]
    for item in args.set:
        words += ["--set", item]
    for opt in ("seed", "duration", "mode", "secure", "node"):
        values = getattr(args, opt, None)
        for v in values if isinstance(values, list) else [values]:
            if v is not None:
                words += [f"--{opt}", str(v)]
    if args.domain_id:
        words += ["--domain-id", str(args.domain_id)]
    if getattr(args, "host_network", False):
        words.append("--host-network")
    return "python -m cotransport_sim.deploy " + " ".join(shlex.quote(w) for w in words)


def compose_files(
    args: argparse.Namespace, scenario: Scenario, nodes: list[str] | None, compose_dir: Path
) -> tuple[str, dict[str, str]]:
    """The compose file's text for ``compose_dir`` and the params files it mounts."""
    duration = scenario.timing.duration_s if args.duration is None else args.duration
    doc = compose_document(
        scenario,
        scenario.sim.mode,
        duration,
        compose_dir=compose_dir,
        domain_id=args.domain_id,
        keystore=args.secure,
        nodes=nodes,
        host_network=args.host_network,
    )
    params = container_params(scenario, scenario.sim.mode, duration)
    wanted = {name for label in doc["services"] for name in service_files(label)}
    where = Path(args.out) if args.out else compose_dir / "compose.yaml"
    if where.resolve().is_relative_to(REPO.resolve()):
        where = where.resolve().relative_to(REPO.resolve())
    text = render_compose(doc, generator_command(args), where.as_posix())
    return text, {k: v for k, v in params.items() if k in wanted}


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        scenario = _scenario(args)
        nodes = None if args.node is None else check_nodes(scenario, args.node)
    except ConfigError as e:
        exit_config_error(e)
    if args.command == "sros2":
        out = Path(args.out)
        all_grants = write_sros2(scenario, out, args.domain_id, nodes)
        print(f"sros2: {len(all_grants)} enclaves -> {out}; then run {out}/create_keystore.sh",
              file=sys.stderr)  # fmt: skip
        return 0
    compose_dir = Path(args.out).parent if args.out else Path(args.dir)
    text, params = compose_files(args, scenario, nodes, compose_dir)
    write_params_dir(compose_dir / "params", params)
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
