"""Deployment files (cotransport_sim.deploy) checked against the code, without Docker or ROS:
the compose files against the launcher's params files and by the real Compose v2, the SROS2
permissions against the no-communication rule. The Dockerfile: tests/test_docker.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
import yaml

from cotransport_msgs_py.topics import (
    DIAGNOSTICS_BUS,
    SIM_NODE,
    agent_subscriptions,
    diagnostics_topic,
    odom_topic,
    scan_topic,
    wrench_topic,
)
from cotransport_sim import deploy
from cotransport_sim.launch import write_params
from cotransport_sim.scenario import CONFIG_DIR, DEFAULT_CONFIG, load_scenario
from tests.deploy_tools import compose_binary

REPO = Path(__file__).resolve().parent.parent
CONFIGS = sorted((REPO / "config").glob("*.yaml"))


def _compose(tmp_path: Path, config: Path, *extra: str) -> tuple[dict, Path]:
    out = tmp_path / "compose.yaml"
    assert deploy.main(["compose", "--config", str(config), "--out", str(out), *extra]) == 0
    return yaml.safe_load(out.read_text()), out.parent


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.stem)
def test_compose_has_one_service_per_node_each_with_only_its_own_params(tmp_path, config):
    doc, here = _compose(tmp_path, config)
    scenario = load_scenario(config)
    agents = scenario.agent_names()
    assert list(doc["services"]) == [SIM_NODE, *agents]
    launcher = write_params(scenario, tmp_path / "launcher", scenario.sim.mode,
                            scenario.timing.duration_s)  # fmt: skip
    for label, svc in doc["services"].items():
        env = svc["environment"]
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET" and env["ROS_DOMAIN_ID"] == "0"
        assert svc["networks"] == ["cotransport"] and "ROS_SECURITY_ENABLE" not in env
        mounts = [v.split(":") for v in svc["volumes"]]
        params = [(src, dst) for src, dst, *_ in mounts if src.startswith("./params/")]
        mine = [f"./params/{label}.yaml"] + (
            ["./params/scenario.yaml"] if label == SIM_NODE else []
        )
        assert [src for src, _ in params] == mine
        assert all(m[-1] == "ro" for m in mounts if m[0].startswith("./params/"))
        own = (here / mine[0]).read_text()
        if label == SIM_NODE:
            got = yaml.safe_load(own)["/cotransport_sim"]["ros__parameters"]
            want = yaml.safe_load(launcher[label].read_text())["/cotransport_sim"][
                "ros__parameters"
            ]
            moved = {"scenario_file", "record_file", "out_dir"}
            assert {k: v for k, v in got.items() if k not in moved} == {
                k: v for k, v in want.items() if k not in moved
            }
            assert got["scenario_file"] == "/cotransport/params/scenario.yaml"
            assert (here / "params/scenario.yaml").read_text() == (
                tmp_path / "launcher/scenario.yaml"
            ).read_text()
        else:
            assert own == launcher[label].read_text()
            for other in agents:
                if other != label:
                    assert other not in " ".join(svc["command"] + svc["volumes"])
        cmd = svc["command"]
        assert cmd[cmd.index("--params-file") + 1] == dict(params)[mine[0]]
    assert doc["networks"] == {"cotransport": {}}


def test_the_committed_compose_file_is_current():
    args = deploy.parser().parse_args(["compose", "--config", "config/default.yaml"])
    scenario = load_scenario(REPO / "config" / "default.yaml")
    text, params = deploy.compose_files(args, scenario, None, REPO / "docker")
    committed = REPO / "docker"
    assert (committed / "compose.yaml").read_text() == text
    assert sorted(p.name for p in (committed / "params").iterdir()) == sorted(params)
    for name, content in params.items():
        assert (committed / "params" / name).read_text() == content


def test_secure_compose_mounts_only_each_services_own_enclave(tmp_path):
    doc, _ = _compose(tmp_path, REPO / "config" / "default.yaml", "--secure", "sros2/keystore")
    for label, svc in doc["services"].items():
        env = svc["environment"]
        assert env["ROS_SECURITY_ENABLE"] == "true" and env["ROS_SECURITY_STRATEGY"] == "Enforce"
        assert env["ROS_SECURITY_ENCLAVE"] == deploy.enclave(label)
        keys = [v for v in svc["volumes"] if "keystore" in v]
        assert keys == [f"./sros2/keystore/enclaves{deploy.enclave(label)}:"
                        f"/cotransport/keystore/enclaves{deploy.enclave(label)}:ro"]  # fmt: skip


COMPOSE_CASES = {
    "default": [],
    "team": ["--config", "config/team.yaml"],
    "secure": ["--secure", "sros2/keystore"],
    "host-network": ["--host-network"],
    "host-network-secure": ["--host-network", "--secure", "sros2/keystore", "--domain-id", "7"],
    "host-b": ["--host-network", "--node", "leader", "--node", "follower_1"],
    "human-leader": ["--config", "config/human_leader.yaml", "--mode", "realtime"],
}


def _compose_config(path: Path, *extra: str) -> subprocess.CompletedProcess:
    """``docker compose -f PATH config EXTRA``, by the real Compose v2 binary (no engine)."""
    return subprocess.run([compose_binary(), "-f", str(path), "config", *extra],
                          capture_output=True, text=True, timeout=60)  # fmt: skip


@pytest.mark.parametrize("case", COMPOSE_CASES, ids=str)
def test_compose_v2_accepts_every_generated_compose_file(tmp_path, case):
    """Each file the generator writes passes ``docker compose config -q``, and what Compose
    makes of it is what we mean: every volume a bind mount of a file the generator wrote (or
    of the results folder, or a keystore enclave), one image that exactly one service builds
    from the Dockerfile, and on the host network the host's IPC and PID namespaces too."""
    out = tmp_path / "deploy" / "compose.yaml"
    args = ["compose", *COMPOSE_CASES[case], "--out", str(out)]
    assert deploy.main(args) == 0
    check = _compose_config(out, "-q")
    assert check.returncode == 0, check.stderr
    model = json.loads(_compose_config(out, "--format", "json").stdout)
    services = model["services"]
    assert {svc["image"] for svc in services.values()} == {deploy.IMAGE}
    (builder,) = [name for name, svc in services.items() if "build" in svc]
    assert builder == next(iter(yaml.safe_load(out.read_text())["services"]))  # the first
    assert services[builder]["build"]["context"] == str(REPO)
    assert (REPO / services[builder]["build"]["dockerfile"]).is_file()
    for name, svc in services.items():
        for volume in svc["volumes"]:
            assert volume["type"] == "bind", (name, volume)
            source = Path(volume["source"])
            assert source.is_relative_to(out.parent) or source == REPO / deploy.RESULTS_DIR
            if source.is_relative_to(out.parent / "params"):
                assert source.is_file() and volume["read_only"]
        if "--host-network" in args:
            assert (svc["network_mode"], svc["ipc"], svc["pid"]) == ("host", "host", "host")
        else:
            assert list(svc["networks"]) == ["cotransport"] and "ipc" not in svc
        if "--secure" in args:
            (enclave,) = [v for v in svc["volumes"] if "keystore" in v["target"]]
            assert enclave["source"].startswith(str(out.parent / "sros2" / "keystore"))
    assert {svc["user"] for svc in services.values()} == {"1000:1000"}  # the image's user


def test_compose_v2_accepts_the_committed_compose_file():
    check = _compose_config(REPO / "docker" / "compose.yaml", "-q")
    assert check.returncode == 0, check.stderr


def test_compose_v2_rejects_a_relative_bind_source_without_dot_slash(tmp_path):
    """The check can fail: a volume source ``sros2/...`` (what --secure wrote before) is the
    name of an undefined volume to Compose, which refuses the file."""
    out = tmp_path / "compose.yaml"
    assert deploy.main(["compose", "--secure", "sros2/keystore", "--out", str(out)]) == 0
    text = out.read_text()
    assert "- ./sros2/keystore/" in text
    out.write_text(text.replace("- ./sros2/keystore/", "- sros2/keystore/"))
    check = _compose_config(out, "-q")
    assert check.returncode != 0
    assert "refers to undefined volume sros2/keystore/enclaves/" in check.stderr


def _grant_topics(path: Path) -> tuple[str, set[str], set[str]]:
    root = ET.parse(path).getroot()
    (grant,) = root.findall("permissions/grant")
    assert grant.findtext("default") == "DENY" and not grant.findall("deny_rule")
    pub, sub = set(), set()
    for rule in grant.findall("allow_rule"):
        pub |= {t.text for t in rule.findall("publish/topics/topic")}
        sub |= {t.text for t in rule.findall("subscribe/topics/topic")}
    return grant.get("name"), pub, sub


def _split(names: set[str]) -> tuple[set[str], set[str]]:
    """ROS topics (rt/ stripped) and the rest (services, the graph topic)."""
    return {n[2:] for n in names if n.startswith("rt/")}, {n for n in names if n[:3] != "rt/"}


PARAM_SERVICES = {"describe_parameters", "get_parameter_types", "get_parameters",
                  "get_type_description", "list_parameters", "set_parameters",
                  "set_parameters_atomically"}  # fmt: skip


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.stem)
def test_sros2_permissions_grant_exactly_the_no_communication_rule(tmp_path, config):
    assert deploy.main(["sros2", "--config", str(config), "--out", str(tmp_path)]) == 0
    scenario = load_scenario(config)
    agents = scenario.agent_configs()
    enclaves = tmp_path / "keystore" / "enclaves"
    published: dict[str, set[str]] = {}
    for agent in agents:
        name, pub, sub = _grant_topics(enclaves / f"cotransport/{agent}/controller/permissions.xml")
        assert name == f"/cotransport/{agent}/controller"
        pub_topics, pub_other = _split(pub)
        sub_topics, sub_other = _split(sub)
        assert sub_topics == set(agent_subscriptions(agent, cmd_vel=agents[agent].takes_cmd_vel))
        assert pub_topics == {wrench_topic(agent), diagnostics_topic(agent), DIAGNOSTICS_BUS,
                              "/rosout", "/parameter_events"}  # fmt: skip
        own = f"/{agent}/controller/"
        served = PARAM_SERVICES | {"activate", "deactivate"}
        assert pub_other == {f"rr{own}{s}Reply" for s in served} | {"ros_discovery_info"}
        assert sub_other == {f"rq{own}{s}Request" for s in served} | {"ros_discovery_info"}
        published[agent] = pub_topics
    for agent in agents:  # no agent reads what another agent writes
        _, _, sub = _grant_topics(enclaves / f"cotransport/{agent}/controller/permissions.xml")
        others = set().union(*(p for a, p in published.items() if a != agent))
        assert not _split(sub)[0] & others
    sensors = {odom_topic(a) for a in agents} | {scan_topic(a) for a, c in agents.items()
                                                  if c.lasers} | {"/clock", "/load/odom",
                                                                  "/obstacles"}  # fmt: skip
    _, sim_pub, sim_sub = _grant_topics(enclaves / "cotransport/cotransport_sim/permissions.xml")
    assert sensors <= _split(sim_pub)[0]
    assert _split(sim_sub)[0] == {wrench_topic(a) for a in agents} | {
        diagnostics_topic(a) for a in agents
    } | {DIAGNOSTICS_BUS}  # the bus, to record it in a bag
    for perm in enclaves.rglob("permissions.xml"):  # only the simulator publishes sensors
        if perm.parent.name != SIM_NODE:
            _, pub, _ = _grant_topics(perm)
            assert not _split(pub)[0] & sensors, perm


def test_the_policy_and_the_permissions_say_the_same(tmp_path):
    """policy.xml, as SROS2's permissions template mangles it (rt/, rq/..Request, rr/..Reply,
    ``~`` the node's own name), gives each enclave's permissions.xml."""
    deploy.main(["sros2", "--out", str(tmp_path)])
    policy = ET.parse(tmp_path / "policy.xml").getroot()
    assert policy.get("version") == "0.2.0"
    for enc in policy.findall("enclaves/enclave"):
        (profile,) = enc.findall("profiles/profile")
        pub, sub = {"ros_discovery_info"}, {"ros_discovery_info"}
        for block in profile:
            names = {e.text for e in block}
            if block.tag == "topics":
                (pub if block.get("publish") == "ALLOW" else sub).update(f"rt{n}" for n in names)
            elif block.get("reply") == "ALLOW":
                pub |= {f"rr{n}Reply" for n in names}
                sub |= {f"rq{n}Request" for n in names}
            else:
                pub |= {f"rq{n}Request" for n in names}
                sub |= {f"rr{n}Reply" for n in names}
        path = tmp_path / "keystore/enclaves" / enc.get("path").lstrip("/") / "permissions.xml"
        assert _grant_topics(path) == (enc.get("path"), pub, sub)
    gov = ET.parse(tmp_path / "keystore/enclaves/governance.xml").getroot()
    assert gov.findtext("domain_access_rules/domain_rule/enable_join_access_control") == "true"
    script = (tmp_path / "create_keystore.sh").read_text()
    for enc in policy.findall("enclaves/enclave"):
        assert f"create_permission keystore {enc.get('path')} policy.xml" in script


@pytest.mark.parametrize(
    "args, key",
    [
        (["sros2", "--node", "follower_9", "--out", "{tmp}"], "--node"),
        (["compose", "--node", "nobody"], "--node"),
        (["compose", "--set", "timing.control_hz=-1"], "timing.control_hz"),
        (["sros2", "--set", "no.such.key=1", "--out", "{tmp}"], "no"),
        (["compose", "--config", "config/missing.yaml"], "config/missing.yaml"),
        (["compose", "--domain-id", "300"], "--domain-id"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, key):
    args = [a.replace("{tmp}", str(tmp_path / "o")) for a in args]
    if args[0] == "compose":
        args += ["--out", str(tmp_path / "c.yaml")]
    proc = subprocess.run([sys.executable, "-m", "cotransport_sim.deploy", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert lines[0].startswith(f"config error: {key}")
    assert not (tmp_path / "c.yaml").exists() and not (tmp_path / "o").exists()


def test_the_simulator_may_serve_its_trigger_and_simulation_interfaces_services():
    """The image installs simulation_interfaces, so under Enforce the simulator's grant must
    cover those four services too, or creating them would be refused."""
    from cotransport_sim.deploy import grants
    from cotransport_sim.sim_control import SERVICES, TRIGGER_SERVICES

    sim = grants(load_scenario(DEFAULT_CONFIG))["cotransport_sim"]
    own = {s.rsplit("/", 1)[1] for s in sim.reply if s.startswith("/cotransport_sim/")}
    assert set(TRIGGER_SERVICES) | set(SERVICES) <= own
    assert "step_simulation" in own and "step" in own and "get_simulator_features" in own
    action = "/cotransport_sim/simulate_steps/_action/"  # SimulateSteps: its services, topics
    assert {f"{action}{s}" for s in ("send_goal", "cancel_goal", "get_result")} <= sim.reply
    assert {f"{action}feedback", f"{action}status"} <= sim.publish


def test_a_cmd_vel_leader_gets_an_operator_enclave_that_may_publish_only_its_cmd_vel():
    from cotransport_sim.deploy import OPERATOR, grants

    human = grants(load_scenario(CONFIG_DIR / "human_leader.yaml"))
    op = human[OPERATOR]
    assert op.publish == {"/leader/cmd_vel", "/rosout", "/parameter_events"}
    assert op.subscribe == {"/clock"} and not op.reply and not op.request
    assert "/leader/cmd_vel" in human["leader"].subscribe
    assert OPERATOR not in grants(load_scenario(DEFAULT_CONFIG))  # no cmd_vel leader
