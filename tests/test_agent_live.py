"""An agent node as a ROS user drives it, in-process (its callbacks called with the simulator's
own bytes, no discovery in the way): live parameters validated and applied at the next control
step, read-only ones saying why, unknown parameters found with public rclpy API only (a shared
``/**`` file and ``qos_overrides`` accepted), ``~/deactivate`` (zero wrenches, the controller kept
in step), and ``cmd_vel`` as TwistStamped or Twist."""

from __future__ import annotations

import pytest
import yaml

from cotransport_agent.params import (
    ParameterError,
    fixed_reason,
    given_parameters,
    interface_parameters,
    parameter_specs,
    to_parameters,
)
from cotransport_sim.scenario import CONFIG_DIR, DEFAULT_CONFIG, load_scenario

AGENT = "follower_1"


# -- which parameters a command line gives a node (pure) ---------------------------------------
def test_given_parameters_reads_ros_args_and_params_files_as_rcl_does(tmp_path):
    own = tmp_path / "own.yaml"
    own.write_text(
        yaml.safe_dump(
            {
                "/follower_1/controller": {
                    "ros__parameters": {"follower": {"k_a": 5.0}, "qos_overrides": {"x": 1}}
                },
                "/follower_2/controller": {"ros__parameters": {"other": 1}},
            }
        )
    )
    shared = tmp_path / "shared.yaml"
    shared.write_text(
        yaml.safe_dump(
            {
                "/**": {"ros__parameters": {"use_sim_time": True, "sim_only": 3}},
                "/*/controller": {"ros__parameters": {"diagnostics_batch": 5}},
                "follower_1": {"controller": {"ros__parameters": {"nested": 1.0}}},
            }
        )
    )
    argv = ["prog", "--ros-args", "-r", "__ns:=/follower_1", "--params-file", str(own),
            "-p", "typo:=1", "--params-file", str(shared), "-p", "controller:mine:=2",
            "-p", "someone_else:theirs:=3", "--", "--params-file", "not-ros-args.yaml"]  # fmt: skip
    given = given_parameters(argv, "controller", "/follower_1", ["from_kwargs"])
    assert given.explicit == {"follower.k_a", "qos_overrides.x", "typo", "mine", "nested",
                              "from_kwargs"}  # fmt: skip
    assert given.shared == {"use_sim_time", "sim_only", "diagnostics_batch"}
    # the same files for another node: its own section, and the shared ones
    other = given_parameters(argv, "controller", "/follower_2", [])
    assert other.explicit == {"other", "typo", "mine"} and "sim_only" in other.shared
    # nothing from a section that matches neither
    assert given_parameters(argv, "cotransport_sim", "/", []).explicit == {"typo"}


@pytest.fixture
def agent_factory(rclpy_context):
    """Agent nodes in this test's rclpy context (the tests that use it are marked ros)."""
    from rclpy.parameter import Parameter

    from cotransport_agent.node import AgentNode

    made = []

    def make(name=AGENT, config=DEFAULT_CONFIG, argv=(), namespace=None, **params):
        cfg = load_scenario(config).agent_configs()[name]
        values = {**to_parameters(cfg), "use_sim_time": True, **params}
        node = AgentNode(
            argv=list(argv),
            context=rclpy_context,
            namespace=namespace or name,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
        )
        made.append(node)
        return node

    yield make
    for node in made:
        node.destroy_node()


@pytest.mark.ros
def test_a_shared_params_file_and_qos_overrides_are_accepted_a_typo_is_not(agent_factory, tmp_path):
    shared = tmp_path / "shared.yaml"
    shared.write_text(
        yaml.safe_dump(
            {
                "/**": {"ros__parameters": {"use_sim_time": True, "scenario_file": "x.yaml"}},
                "/follower_1/controller": {
                    "ros__parameters": {"qos_overrides": {"/clock": {"subscription": {"depth": 1}}}}
                },
            }
        )
    )
    agent = agent_factory(argv=["prog", "--ros-args", "--params-file", str(shared)])
    assert not agent.has_parameter("scenario_file")  # the simulator's, in a shared section
    with pytest.raises(ParameterError) as err:
        agent_factory(argv=["prog", "--ros-args", "-p", "follower.k_aa:=1.0"])
    assert str(err.value) == "follower.k_aa: unknown parameter (a typo?)"


# -- read-only or not ------------------------------------------------------------------------------
def test_what_the_agent_is_is_read_only_its_gains_are_not():
    cfg = load_scenario(DEFAULT_CONFIG).agent_configs()[AGENT]
    values = to_parameters(cfg)
    specs = {s.name: s for s in parameter_specs(values.get)}
    fixed = {n for n, s in specs.items() if fixed_reason(s)}
    assert {"role", "team_size", "control_hz", "attachments", "lasers.count", "load.mass"} <= fixed
    assert all(n.split(".")[0] in ("follower",) for n in set(specs) - fixed)
    assert {"follower.k_a", "follower.c1", "follower.trust.tau_max"} <= set(specs) - fixed
    assert "what the agent is" in fixed_reason(specs["load.protected_points"])
    assert interface_parameters(AGENT, values) == {}  # no follower choice changes its topics
    human = load_scenario(CONFIG_DIR / "human_leader.yaml").agent_configs()["leader"]
    leader = to_parameters(load_scenario(DEFAULT_CONFIG).agent_configs()["leader"])
    assert set(interface_parameters("leader", leader)) == {"leader.input"}  # a cmd_vel topic
    assert "subscriptions" in interface_parameters("leader", leader)["leader.input"]
    assert "leader.trajectory.type" in {
        s.name for s in parameter_specs(leader.get) if fixed_reason(s)
    }
    assert human.takes_cmd_vel


@pytest.mark.ros
def test_descriptors_say_read_only_and_why_and_a_set_is_validated_whole(agent_factory):
    from rclpy.parameter import Parameter

    agent = agent_factory()

    def describe(name):
        return agent.describe_parameter(name)

    for name in ("attachments", "lasers.0.beams", "load.mass", "mode", "use_sim_time"):
        d = describe(name)
        assert d.read_only and "Read-only: " in d.description, name
    for name in ("follower.k_a", "follower.trust.tau_max", "diagnostics_batch"):
        d = describe(name)
        assert not d.read_only and "applied at its next control step" in d.description, name

    def set1(name, value):
        (result,) = agent.set_parameters([Parameter(name, value=value)])
        return result

    r = set1("follower.trust.tau_max", 1.5)  # the descriptor's range, by rclpy
    assert not r.successful and "follower.trust.tau_max out of range" in r.reason
    r = set1("follower.c1", 0.0)  # within [0, inf] but the schema's c1 > 0
    assert not r.successful and r.reason == "follower.c1: Input should be greater than 0"
    r = set1("follower.trust.psi_min", 50.0)  # a rule across the team size and the trust
    assert not r.successful and "psi_min" in r.reason and r.reason.startswith("follower")
    r = set1("attachments", [0.0, 0.0, 1.0, 1.0])
    assert not r.successful and "read-only parameter: attachments" in r.reason
    r = set1("use_sim_time", False)
    assert not r.successful and "read-only parameter: use_sim_time" in r.reason
    assert agent.config.follower.c1 == agent.get_parameter("follower.c1").value  # untouched
    # two that must change together: atomically
    r = agent.set_parameters_atomically(
        [
            Parameter("follower.trust.psi_max", value=60.0),
            Parameter("follower.trust.psi_min", value=50.0),
        ]
    )
    assert r.successful, r.reason
    assert set1("diagnostics_batch", 3).successful and agent.diagnostics_batch == 3


def _sensor_feed(agent_name=AGENT, steps=40):
    """The simulator's own bytes of ``agent_name``'s sensors for each step of the default
    scene (an in-process episode stepped with the default controllers)."""
    from cotransport_agent.controller import make_controller
    from cotransport_sim.bag import StepMessages
    from cotransport_sim.episode import Episode

    scenario = load_scenario(DEFAULT_CONFIG)
    ep = Episode(scenario, 0)
    messages = StepMessages(ep)
    ctrls = {n: make_controller(c) for n, c in scenario.agent_configs().items()}
    from cotransport_agent.observation import Observation

    feed = []
    previous = {}
    for _ in range(steps):
        feed.append(messages.sensors(agent_name))
        wrenches = {}
        for n, r in ep.readings.items():
            obs = Observation(n, r.stamp_ns, r.odom, tuple(r.scans), previous.get(n))
            w = ctrls[n].step(obs).wrench
            wrenches[n] = type(w)(w.fx, w.fy, w.mz, r.stamp_ns)
        previous = wrenches
        ep.step(wrenches)
    return feed


def _answer(agent, step_messages):
    """Hand one step's sensor bytes to the agent as its executor would; its wrench."""
    from cotransport_msgs_py.step_cdr import read_wrench_stamped

    for topic, msg in step_messages:
        (agent._on_scan if topic.endswith("/scan") else agent._on_odom)(msg.data)
    return read_wrench_stamped(agent._last_msg).wrench()


@pytest.mark.ros
def test_a_set_gain_reaches_the_next_command_as_the_nodes_rule_gives_it(agent_factory):
    """The node's rule: at the next control step, ``reconfigure`` if the controller has it
    (its state kept), else a new controller from the factory (state afresh). Checked against a
    reference controller that follows the same rule on the same observations."""
    from rclpy.parameter import Parameter

    from cotransport_agent.controller import make_controller
    from cotransport_agent.observation import Observation
    from cotransport_msgs_py.step_cdr import read_laser_scan, read_odometry

    agent = agent_factory()
    old = agent.config
    feed = _sensor_feed()
    answers = [_answer(agent, feed[k]) for k in range(20)]
    (result,) = agent.set_parameters([Parameter("follower.k_a", value=2.5)])
    assert result.successful and agent.reconfigured == 0  # not yet: at the next step
    after = _answer(agent, feed[20])
    assert agent.reconfigured == 1 and agent.config.follower.k_a == 2.5
    mounts = {f"{AGENT}/laser_{i}": tuple(las.mount) for i, las in enumerate(old.lasers)}

    def observation(k: int) -> Observation:
        scans, odom = feed[k][:-1], read_odometry(feed[k][-1][1].data)
        return Observation(
            AGENT,
            odom.stamp_ns,
            odom.load_state(),
            tuple(
                read_laser_scan(m.data).scan(mounts[read_laser_scan(m.data).frame_id])
                for _, m in scans
            ),
            previous=answers[k - 1] if k else None,
        )

    reference = make_controller(old)
    reconfigure = getattr(reference, "reconfigure", None)
    if callable(reconfigure):  # the same history, then the new gains on its own state
        for k in range(20):
            reference.step(observation(k))
        reconfigure(agent.config)
    else:  # a new controller, from this step on
        reference = make_controller(agent.config)
    expected = reference.step(observation(20)).wrench
    assert (after.fx, after.fy, after.mz) == (expected.fx, expected.fy, expected.mz)


@pytest.mark.ros
def test_a_deactivated_agent_answers_zero_and_says_so_and_resumes(agent_factory):
    from std_srvs.srv import Trigger

    agent = agent_factory(diagnostics_batch=100)
    feed = _sensor_feed()
    for k in range(10):
        _answer(agent, feed[k])
    res = agent._srv_deactivate(Trigger.Request(), Trigger.Response())
    assert res.success and res.message.startswith("inactive from the step after t=0.090 s")
    zeros = [_answer(agent, feed[k]) for k in range(10, 20)]
    assert all((w.fx, w.fy, w.mz) == (0.0, 0.0, 0.0) for w in zeros)
    assert agent.inactive_steps == 10 and agent.previous.fx == 0.0
    steps = agent._diagnostics.take(0)  # the per-step statuses say inactive (WARN)
    from cotransport_msgs_py.diagnostics_cdr import steps_from_cdr

    statuses = [d["status"] for _, _, d in steps_from_cdr(steps)]
    assert statuses[-10:] == ["inactive"] * 10
    assert agent._srv_deactivate(Trigger.Request(), Trigger.Response()).message.startswith(
        "already inactive"
    )
    agent._srv_activate(Trigger.Request(), Trigger.Response())
    back = [_answer(agent, feed[k]) for k in range(20, 30)]
    assert any(w.fx != 0.0 or w.fy != 0.0 for w in back)


@pytest.mark.ros
def test_cmd_vel_is_twist_stamped_by_default_a_wrong_frame_refused_once(agent_factory, capfd):
    from geometry_msgs.msg import Twist, TwistStamped

    human = CONFIG_DIR / "human_leader.yaml"
    leader = agent_factory("leader", human)
    kinds = {s.topic_name: s.msg_type for s in leader.subscriptions}
    assert kinds["/leader/cmd_vel"] is TwistStamped
    msg = TwistStamped()
    msg.twist.linear.x = 0.3
    for frame in ("base_link", "map"):
        msg.header.frame_id = frame
        leader._on_cmd_vel(msg)
    assert leader.cmd_vel is None and leader.rejected_inputs == 2
    for frame, vx in (("", 0.1), ("load", 0.2), ("leader/load", 0.3)):
        msg.header.frame_id, msg.twist.linear.x = frame, vx
        leader._on_cmd_vel(msg)
        assert leader.cmd_vel.vx == vx
    err = capfd.readouterr().err
    assert err.count("rejected a cmd_vel with frame_id") == 1  # once per cause
    assert "expected 'load' or 'leader/load' or empty" in err
    # one type per topic in a process: this one on a topic of its own
    twist = agent_factory("leader", human, namespace="operator_2", cmd_vel_stamped=False)
    kinds = {s.topic_name: s.msg_type for s in twist.subscriptions}
    assert kinds["/operator_2/cmd_vel"] is Twist
    t = Twist()
    t.linear.x = 0.25
    twist._on_cmd_vel(t)
    assert twist.cmd_vel.vx == 0.25
