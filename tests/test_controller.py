"""Per-agent controllers: the information boundary, the nominal leader, the safe follower."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cotransport_agent.config import AgentConfig
from cotransport_agent.controller import (
    FollowerController,
    LeaderController,
    make_controller,
    warm_up,
)
from cotransport_agent.observation import Observation
from cotransport_msgs_py.types import LoadState, Scan, Wrench
from cotransport_sim.lidar import Laser
from cotransport_sim.scenario import DEFAULT_CONFIG, load_scenario

SECOND = 1_000_000_000


# The paper's team (Fig. 3) as in config/default.yaml, with the values these tests rely on pinned.
PINNED = {
    "load.shape": {"type": "rectangle", "width": 1.0, "height": 0.8},
    "load.mass": 20.0,
    "load.protected_spacing_m": 0.25,
    "agents": [
        {"role": "leader", "attachments": [[0.5, 0.15], [0.5, -0.15]]},
        {
            "role": "follower",
            "attachments": [[0.15, 0.4], [-0.15, 0.4]],
            "lasers": [
                {"mount": [0.0, 0.4, math.pi / 2], "fov_deg": 270, "beams": 109, "range_max": 4.0}
            ],
        },
        {
            "role": "follower",
            "attachments": [[-0.5, 0.15], [-0.5, -0.15]],
            "lasers": [
                {"mount": [-0.5, 0.0, math.pi], "fov_deg": 180, "beams": 73, "range_max": 4.0}
            ],
        },
        {"role": "follower", "attachments": [[-0.15, -0.4], [0.15, -0.4]]},
    ],
    "controller.leader.trajectory": {
        "type": "circle",
        "center": [0.0, 3.0],
        "radius": 3.0,
        "period_s": 30.0,
        "phase": -math.pi / 2,
        "direction": "ccw",
    },
    "controller.follower.trust": {
        "enabled": True,
        "tau_max": 0.2,
        "apply_to": "input",
        "update": "paper",
        "psi_max": 10.0,
        "start": "team",
    },
    "controller.follower.max_point_force_n": None,
    "controller.leader.max_point_force_n": None,
    # the paper's literal method (config/paper.yaml); the defaults beyond it are tested below
    # and in test_robustness.py
    "controller.follower.estimator": {"kind": "finite_difference"},
    "controller.follower.robust": {"kappa": 0.0, "obstacle_margin_m": 0.0},
    "controller.follower.perception": {
        "nearest": "points",
        "geometry": "points",
        "point_filter_s": 0.0,
        "fusion_s": 0.0,
        "obstacle_motion": "static",
    },
    "controller.follower.k_a": 10.0,
    "controller.follower.assist_accel_mps2": None,
    "controller.follower.circulation_mps2": 0.0,
    "controller.leader.law": "paper",
    "controller.leader.kp": [15.0, 15.0],
    "controller.leader.kd": [20.0, 20.0],
    "controller.leader.k_theta": 20.0,
    "controller.leader.k_omega": 15.0,
    "controller.leader.governor": {"enabled": False},
}


@pytest.fixture(scope="module")
def configs() -> dict[str, AgentConfig]:
    return load_scenario(DEFAULT_CONFIG, PINNED).agent_configs()


def rot(theta: float, p) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


def cross(r, f) -> float:
    return float(r[0] * f[1] - r[1] * f[0])


def least_norm(force, moment, r1, r2) -> np.ndarray:
    """Eq. (24) solved independently: pseudo-inverse of the hand-built 3x4 matrix."""
    w = np.array([[1, 1, 0, 0], [0, 0, 1, 1], [-r1[1], -r2[1], r1[0], r2[0]]], dtype=float)
    return np.linalg.pinv(w) @ np.array([force[0], force[1], moment])


def net_wrench(u, r1, r2) -> np.ndarray:
    f1, f2 = np.array([u[0], u[2]]), np.array([u[1], u[3]])
    return np.array([u[0] + u[1], u[2] + u[3], cross(r1, f1) + cross(r2, f2)])


def own_scans(cfg: AgentConfig, pose, segments: np.ndarray, stamp_ns: int) -> tuple[Scan, ...]:
    """Noise-free scans of the agent's own lasers (frames ``<name>/laser_<k>``)."""
    return tuple(
        Laser(spec, f"{cfg.name}/laser_{k}", 0.0, np.random.default_rng(k)).scan(
            pose, segments, stamp_ns
        )
        for k, spec in enumerate(cfg.lasers)
    )


NO_SEGMENTS = np.zeros((0, 2, 2))


# -- the information boundary ----------------------------------------------------------------
def test_observation_has_exactly_own_data_fields():
    names = [f.name for f in dataclasses.fields(Observation)]
    # cmd_vel: a cmd_vel leader's own operator input (tests/test_human_leader.py)
    assert names == ["agent", "stamp_ns", "odom", "scans", "previous", "cmd_vel"]


def test_observation_rejects_another_agents_scan(configs):
    f1, f2 = configs["follower_1"], configs["follower_2"]
    odom = LoadState(0, 0, 0, 0, 0, 0)
    mine = own_scans(f1, (0, 0, 0), NO_SEGMENTS, 0)
    Observation("follower_1", 0, odom, mine)  # fine
    theirs = own_scans(f2, (0, 0, 0), NO_SEGMENTS, 0)
    with pytest.raises(ValueError, match="follower_2/laser_0"):
        Observation("follower_1", 0, odom, theirs)
    with pytest.raises(ValueError):
        Observation("follower_1", 0, odom, (*mine, *theirs))
    # a prefix of the name is not the name: follower_1 does not own follower_10's laser
    alias = dataclasses.replace(mine[0], frame_id="follower_10/laser_0")
    with pytest.raises(ValueError):
        Observation("follower_1", 0, odom, (alias,))


def test_observation_rejects_foreign_types():
    with pytest.raises(TypeError):
        Observation("follower_1", 0, (0, 0, 0, 0, 0, 0))  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        Observation("follower_1", 0, np.zeros(6))  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        Observation("follower_1", 0, LoadState(0, 0, 0, 0, 0, 0), (np.ones(3),))  # type: ignore[arg-type]


def test_make_controller_by_role(configs):
    assert isinstance(make_controller(configs["leader"]), LeaderController)
    assert isinstance(make_controller(configs["follower_2"]), FollowerController)
    with pytest.raises(ValueError):
        FollowerController(configs["leader"])
    with pytest.raises(ValueError):
        LeaderController(configs["follower_1"])


# -- leader ------------------------------------------------------------------------------------
def test_leader_at_trajectory_start_is_pd_feed_forward(configs):
    """Circle centre (0, 3), radius 3, phase -pi/2, period 30 s: p_d(0) = (0, 0) and
    v_d(0) = (3 * 2 pi / 30, 0). A load at rest there, its leader side (+x) along the tangent:
    F = kd v_d (no position or heading error), M = 0, split evenly by (24)."""
    cfg = configs["leader"]
    kd = cfg.leader.kd
    ctrl = LeaderController(cfg)
    cmd = ctrl.step(Observation("leader", 0, LoadState(0, 0, 0, 0, 0, 0)))
    speed = 3.0 * 2.0 * math.pi / 30.0
    fx = kd[0] * speed
    np.testing.assert_allclose(cmd.wrench.as_array(), [fx, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(cmd.u, [fx / 2, fx / 2, 0.0, 0.0], atol=1e-9)
    r1, r2 = np.array(cfg.attachments[0]), np.array(cfg.attachments[1])
    np.testing.assert_allclose(net_wrench(cmd.u, r1, r2), cmd.wrench.as_array(), atol=1e-12)
    assert cmd.wrench.stamp_ns == 0
    assert cmd.diagnostics["status"] == "ok"
    assert cmd.diagnostics["tracking_error_m"] == pytest.approx(0.0, abs=1e-12)


def test_leader_pd_and_heading_hand_worked(configs):
    """Off the path, turned 0.2 rad CCW from the tangent and spinning: eqs. (20)-(24)."""
    cfg = configs["leader"]
    g = cfg.leader
    ctrl = LeaderController(cfg)
    t_ns = 5 * SECOND
    state = LoadState(0.1, -0.2, 0.2, 0.3, 0.1, 0.1)
    # p_d, v_d of the circle at t = 5 s
    phi = -math.pi / 2 + 2 * math.pi * 5.0 / 30.0
    p_d = np.array([0.0, 3.0]) + 3.0 * np.array([math.cos(phi), math.sin(phi)])
    v_d = 3.0 * 2 * math.pi / 30.0 * np.array([-math.sin(phi), math.cos(phi)])
    pos, vel = np.array([state.x, state.y]), np.array([state.vx, state.vy])
    force = -np.array(g.kp) * (pos - p_d) - np.array(g.kd) * (vel - v_d)
    # r_l = mean attachment = (0.5, 0) rotated by theta; beta rotates it onto the tangent
    r_l_angle = state.theta
    tangent_angle = math.atan2(v_d[1], v_d[0])
    beta = (tangent_angle - r_l_angle + math.pi) % (2 * math.pi) - math.pi
    moment = g.k_theta * beta - g.k_omega * state.omega
    cmd = ctrl.step(Observation("leader", t_ns, state))
    np.testing.assert_allclose(cmd.wrench.as_array(), [*force, moment], atol=1e-9)
    r1, r2 = rot(state.theta, cfg.attachments[0]), rot(state.theta, cfg.attachments[1])
    np.testing.assert_allclose(cmd.u, least_norm(force, moment, r1, r2), atol=1e-9)
    np.testing.assert_allclose(net_wrench(cmd.u, r1, r2), cmd.wrench.as_array(), atol=1e-9)
    assert cmd.diagnostics["heading_error_rad"] == pytest.approx(beta, abs=1e-9)
    assert cmd.wrench.stamp_ns == t_ns


@pytest.mark.parametrize("name", ["leader", "follower_1"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_invalid_odom_gives_zero_wrench(configs, name, bad):
    ctrl = make_controller(configs[name])
    cmd = ctrl.step(Observation(name, 7, LoadState(0.0, bad, 0.0, 0.0, 0.0, 0.0)))
    assert cmd.diagnostics["status"] == "invalid_observation"
    np.testing.assert_array_equal(cmd.u, np.zeros(4))
    assert (cmd.wrench.fx, cmd.wrench.fy, cmd.wrench.mz, cmd.wrench.stamp_ns) == (0, 0, 0, 7)


# -- follower ----------------------------------------------------------------------------------
@pytest.mark.parametrize("theta", [0.0, 0.3, -2.0])
def test_follower_free_space_is_nominal_over_trust(configs, theta):
    """No obstacles, slow and not spinning: the QP keeps the nominal assist (25)-(26) and the
    agent applies it divided by psi = n - 1 = 3 (eq. 49, trust on)."""
    cfg = configs["follower_1"]
    assert cfg.follower.trust.enabled and cfg.follower.trust.apply_to == "input"
    ctrl = FollowerController(cfg)
    v = np.array([0.5, -0.2])
    state = LoadState(1.0, 2.0, theta, v[0], v[1], 0.0)
    scans = own_scans(cfg, (1.0, 2.0, theta), NO_SEGMENTS, 0)
    cmd = ctrl.step(Observation(cfg.name, 0, state, scans))
    g = cfg.follower
    push = g.k_a * v / math.sqrt(v @ v + g.v_smoothing**2)
    r1, r2 = rot(theta, cfg.attachments[0]), rot(theta, cfg.attachments[1])
    psi0 = cfg.team_size - 1
    assert cmd.diagnostics["psi"] == psi0
    assert cmd.diagnostics["qp_status"] == "nominal"
    assert cmd.diagnostics["safe"] is True
    np.testing.assert_allclose(cmd.u, least_norm(push, 0.0, r1, r2) / psi0, atol=1e-9)
    np.testing.assert_allclose(cmd.wrench.as_array(), [*(push / psi0), 0.0], atol=1e-9)
    np.testing.assert_allclose(net_wrench(cmd.u, r1, r2), cmd.wrench.as_array(), atol=1e-12)
    assert cmd.diagnostics["h_d_min"] == math.inf
    assert cmd.diagnostics["n_constraints"] == 2  # h_v and h_omega only


def follower_with(cfg: AgentConfig, **follower) -> AgentConfig:
    data = cfg.model_dump()
    data["follower"].update(follower)
    return AgentConfig.model_validate(data)


def test_follower_without_trust_applies_the_nominal(configs):
    cfg = configs["follower_2"]
    no_trust = follower_with(cfg, trust={**cfg.follower.trust.model_dump(), "enabled": False})
    state = LoadState(0.0, 0.0, 0.0, 0.4, 0.3, 0.0)
    cmd = FollowerController(no_trust).step(Observation(cfg.name, 0, state))
    push = cfg.follower.k_a * np.array([0.4, 0.3]) / math.sqrt(0.25 + cfg.follower.v_smoothing**2)
    np.testing.assert_allclose(cmd.wrench.as_array(), [*push, 0.0], atol=1e-9)
    assert cmd.diagnostics["psi"] == 1.0


@pytest.mark.parametrize(
    ("share", "initial", "divisor"),
    [("team", 2.0, "team"), ("initial", 2.0, 2.0), ("initial", None, 1.0), ("trust", 2.0, "psi")],
)
def test_nominal_share_divides_the_assist_by_the_team_initial_trust_or_psi(
    configs, share, initial, divisor
):
    """``apply_to: increment``: in free space the applied assist is u_nom / (n - 1)
    (``nominal_share: team``, whatever the trust), u_nom / psi_0 (``initial``: psi_0 = 2 when
    set, 1 under ``start: alone`` when not) or u_nom / psi (``trust``)."""
    cfg = configs["follower_1"]
    trust = {
        **cfg.follower.trust.model_dump(),
        "apply_to": "increment",
        "nominal_share": share,
        "initial": initial,
        "start": "alone",
    }
    ctrl = FollowerController(follower_with(cfg, trust=trust))
    v = np.array([0.5, -0.2])
    state = LoadState(1.0, 2.0, 0.0, v[0], v[1], 0.0)
    scans = own_scans(cfg, (1.0, 2.0, 0.0), NO_SEGMENTS, 0)
    ctrl.step(Observation(cfg.name, 0, state, scans))  # psi = psi_0 at the first step
    ctrl.trust.set_trust("v", 1.5)
    ctrl.trust.set_trust("omega", 1.5)
    ctrl.trust._applied = 1.5  # as if trust had fallen to 1.5 over the last steps
    cmd = ctrl.step(Observation(cfg.name, 10_000_000, state, scans))
    psi = cmd.diagnostics["psi"]
    assert psi == pytest.approx(1.5)
    push = cfg.follower.k_a * v / math.sqrt(v @ v + cfg.follower.v_smoothing**2)
    expected = {"team": cfg.team_size - 1, "psi": psi}.get(divisor, divisor)
    np.testing.assert_allclose(cmd.wrench.as_array()[:2], push / expected, rtol=1e-6)


def test_the_delta_u_penalty_blends_the_nominal_with_the_last_input(configs):
    """``qp.smoothing_s`` (no active row, trust off): the input minimises |u - u_nom|^2 +
    rho |u - u_prev|^2, rho = smoothing_s / dt = 10 at 100 Hz and 0.1 s, so it is
    (u_nom + rho u_prev) / (1 + rho); at the first step there is no u_prev and u = u_nom."""
    cfg = configs["follower_2"]
    trust = {**cfg.follower.trust.model_dump(), "enabled": False}
    qp = {**cfg.follower.qp.model_dump(), "smoothing_s": 0.1}
    ctrl = FollowerController(follower_with(cfg, trust=trust, qp=qp))
    rho = 0.1 * cfg.control_hz
    push = []
    for k, v in enumerate(([0.4, 0.3], [0.4, 0.31])):  # a gentle change: the observer calm
        v = np.array(v)
        push.append(cfg.follower.k_a * v / math.sqrt(v @ v + cfg.follower.v_smoothing**2))
        state = LoadState(0.0, 0.0, 0.0, v[0], v[1], 0.0)
        cmd = ctrl.step(Observation(cfg.name, k * 10_000_000, state))
        assert cmd.diagnostics["qp_status"] == "nominal"
        if k == 0:
            np.testing.assert_allclose(cmd.wrench.as_array(), [*push[0], 0.0], atol=1e-9)
    expected = (push[1] + rho * push[0]) / (1.0 + rho)
    np.testing.assert_allclose(cmd.wrench.as_array(), [*expected, 0.0], atol=1e-9)


def test_the_delta_u_penalty_never_gives_up_a_row(configs):
    """With ``qp.smoothing_s`` the rows of (43) are the same: a load too fast is slowed to meet
    h_v's row exactly though the last input pushed it on."""
    cfg = configs["follower_3"]
    trust = {**cfg.follower.trust.model_dump(), "enabled": False}
    qp = {**cfg.follower.qp.model_dump(), "smoothing_s": 0.5}
    ctrl = FollowerController(follower_with(cfg, trust=trust, qp=qp))
    ctrl.step(Observation(cfg.name, 0, LoadState(0, 0, 0, 0.5, 0.0, 0.0)))  # pushes along +x
    v = np.array([1.3, 0.0])
    cmd = ctrl.step(Observation(cfg.name, 10_000_000, LoadState(0, 0, 0, v[0], v[1], 0.0)))
    assert cmd.diagnostics["qp_status"] == "optimal"
    assert cmd.wrench.fx < 0
    h_v = cfg.follower.delta_v**2 - v @ v
    others = np.asarray(cmd.diagnostics["others"][:2])
    f = cmd.wrench.as_array()[:2]
    assert -2 * v @ (f + others) / cfg.load.mass >= -cfg.follower.alpha_v * h_v - 1e-6


def test_follower_too_fast_is_slowed(configs):
    """|v| > delta_v: the velocity barrier (28) forces a braking input."""
    cfg = configs["follower_3"]
    ctrl = FollowerController(cfg)
    v = np.array([1.3, 0.0])  # delta_v = 1.0
    cmd = ctrl.step(Observation(cfg.name, 0, LoadState(0, 0, 0, v[0], v[1], 0.0)))
    assert cmd.diagnostics["h_v"] < 0
    assert cmd.diagnostics["qp_status"] == "optimal"
    assert cmd.wrench.fx < 0  # decelerates instead of pushing along
    # the constraint of (43) for h_v: -2 v.(F_bar)/m >= -alpha_v h_v (others = 0 at step 1)
    f_bar = cmd.wrench.as_array()[:2] * cmd.diagnostics["psi"]
    h_v = cfg.follower.delta_v**2 - v @ v
    assert -2 * v @ f_bar / cfg.load.mass >= -cfg.follower.alpha_v * h_v - 1e-6


def test_follower_brakes_before_an_obstacle(configs):
    """follower_1 (laser on the left edge, facing +y) sees a wall across y = 1.2.

    Step 1: the load at rest at the origin: every h_d barrier is instantiated with
    h_dot = 0 and h_ddot(u_nom) = 0, so l1 = -c1, l2 = -c2. Step 2, one second later: the load at
    y = 0.3 rushes at the wall at 0.8 m/s (the team accelerated it). The nominal assist would
    push on; the follower's command decelerates the load instead, and the undivided QP input
    u_bar = psi u meets every ECBF constraint h_ddot >= -K eta of (43)."""
    cfg = configs["follower_1"]
    g = cfg.follower
    ctrl = FollowerController(cfg)
    wall = np.array([[[-2.0, 1.2], [2.0, 1.2]]])
    m, inertia = cfg.load.mass, cfg.load.inertia

    s1 = LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    c1 = ctrl.step(Observation(cfg.name, 0, s1, own_scans(cfg, (0, 0, 0), wall, 0)))
    assert c1.diagnostics["qp_status"] == "nominal"
    assert c1.diagnostics["h_d_min"] == pytest.approx(0.8**2 - g.delta_p**2, abs=0.02)

    s2 = LoadState(0.0, 0.3, 0.0, 0.0, 0.8, 0.0)
    scans2 = own_scans(cfg, (0.0, 0.3, 0.0), wall, SECOND)
    c2 = ctrl.step(Observation(cfg.name, SECOND, s2, scans2, c1.wrench))
    d = c2.diagnostics
    assert d["qp_status"] == "optimal"
    assert d["safe"] is True
    # others inferred from the own measurements: m a - own previous wrench (eq. 38)
    others = np.array([0.0, m * 0.8, 0.0]) - c1.wrench.as_array()
    np.testing.assert_allclose(d["others"], others, atol=1e-9)

    v = np.array([0.0, 0.8])
    push = g.k_a * v / math.sqrt(v @ v + g.v_smoothing**2)
    psi = d["psi"]
    assert c2.wrench.fy < push[1] / psi  # less push toward the wall than nominal ...
    assert c2.wrench.fy < 0  # ... in fact it brakes

    # Check (43) for u_bar by hand: each protected point against its nearest scan return.
    u_bar = c2.u * psi
    r1, r2 = np.array(cfg.attachments[0]), np.array(cfg.attachments[1])  # theta = 0
    fx, fy, mz = net_wrench(u_bar, r1, r2)
    acc = (others[:2] + np.array([fx, fy])) / m
    alpha = (others[2] + mz) / inertia
    (scan,) = scans2  # the returns as the follower got them (float32), in the world frame
    ranges = scan.ranges.astype(float)
    ok = np.isfinite(ranges)
    mx, my, myaw = scan.mount
    ang = myaw + scan.angles[ok]  # theta = 0
    returns = np.stack([mx + ranges[ok] * np.cos(ang), 0.3 + my + ranges[ok] * np.sin(ang)], 1)
    k0, k1 = (-g.c1) * (-g.c2), g.c1 + g.c2
    worst = math.inf
    for px, py in cfg.load.protected_points:
        p = np.array([px, 0.3 + py])
        o = returns[np.argmin(np.hypot(*(returns - p).T))]
        dd = p - o
        jr = np.array([-py, px])
        h = dd @ dd - g.delta_p**2
        h_dot = 2 * dd @ v
        h_ddot = 2 * v @ v + 2 * dd @ (acc + alpha * jr)
        slack = h_ddot - (-k0 * h - k1 * h_dot)
        worst = min(worst, slack)
        assert slack >= -1e-6 * (1 + abs(k0 * h) + abs(k1 * h_dot))
    assert worst == pytest.approx(0.0, abs=1e-5)  # some constraint is active
    assert d["h_d_min"] == pytest.approx(0.5**2 - g.delta_p**2, abs=0.02)


def test_follower_reset_forgets_history(configs):
    cfg = configs["follower_2"]
    ctrl = FollowerController(cfg)
    ctrl.step(Observation(cfg.name, 0, LoadState(0, 0, 0, 0, 0, 0)))
    c = ctrl.step(
        Observation(cfg.name, SECOND, LoadState(0, 0, 0, 1.0, 0, 0), previous=Wrench(0, 0, 0))
    )
    assert c.diagnostics["others"][0] == pytest.approx(cfg.load.mass)
    ctrl.reset()
    c = ctrl.step(Observation(cfg.name, 2 * SECOND, LoadState(0, 0, 0, 0.2, 0, 0)))
    assert c.diagnostics["others"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("config", [DEFAULT_CONFIG, "config/team.yaml"])
def test_a_warmed_up_controller_steps_exactly_as_a_fresh_one(config):
    """The agent nodes (and the launcher) warm every controller up on made-up steps before the
    first real one: after its reset, the closed loop is the same bit for bit."""
    from cotransport_sim.run import run_scenario

    def warmed(cfg: AgentConfig):
        controller = make_controller(cfg)
        warm_up(controller, cfg)
        return controller

    sc = load_scenario(config, {"noise.odom.velocity_std": 0.02})
    fresh = run_scenario(sc, duration_s=1.5, seed=3)
    again = run_scenario(sc, duration_s=1.5, seed=3, factory=warmed)
    np.testing.assert_array_equal(fresh.states, again.states)
    assert [a.forces for a in fresh.agents.values()] == [a.forces for a in again.agents.values()]


_NEW_SIGNATURES = """
import json, sys
from numba.core.registry import CPUDispatcher
import cotransport_agent, importlib, importlib.util, pkgutil
from cotransport_agent.controller import make_controller, warm_up
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import load_scenario
modules = []
for m in pkgutil.iter_modules(cotransport_agent.__path__):
    try:
        modules.append(importlib.import_module(f"cotransport_agent.{m.name}"))
    except ModuleNotFoundError:  # without the ros extra: a node module (no kernels there)
        if importlib.util.find_spec("rclpy") is not None:
            raise
kernels = {f"{m.__name__}.{k}": v for m in modules for k, v in vars(m).items()
           if isinstance(v, CPUDispatcher)}
new = {}

class Watched:
    def __init__(self, cfg):
        self.inner = make_controller(cfg)
        warm_up(self.inner, cfg)

    def step(self, obs):
        before = {k: set(d.overloads) for k, d in kernels.items()}
        cmd = self.inner.step(obs)
        for k, d in kernels.items():
            for sig in set(d.overloads) - before[k]:
                new.setdefault(k, []).append(f"{obs.agent} at {obs.stamp_ns}: {sig}")
        return cmd

for config, overrides, duration in json.loads(sys.argv[1]):
    run_scenario(load_scenario(config, overrides), duration_s=duration, factory=Watched)
print(json.dumps(new))
"""


def test_after_warm_up_a_run_meets_no_new_kernel_signature():
    """A kernel that meets a new signature (read-only is part of an array's type) loads or
    compiles it in the middle of a run: 5-10 ms from numba's cache, seconds without it, the
    whole lockstep team waiting. Every path of a step (the steady-state Kalman gain, reached
    after about 530 steps; layouts taken from the caches and new ones) must be one that
    :func:`warm_up` has met. A fresh process, so that no other test's calls count."""
    import json
    import subprocess
    import sys

    noise = {"noise.odom.position_std": 0.01, "noise.odom.velocity_std": 0.02}
    scenes = [
        [str(DEFAULT_CONFIG), noise, 6.0],
        ["config/team.yaml", {}, 3.0],
        ["config/human_leader.yaml", {}, 3.0],
    ]
    out = subprocess.run(
        [sys.executable, "-c", _NEW_SIGNATURES, json.dumps(scenes)],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {}


def test_the_kernels_are_precompiled_once_per_sources_and_kind_of_agent(tmp_path, monkeypatch):
    """The launcher's precompile step notes what it did beside numba's cache: a second launch
    of the same sources does nothing, a new kind of agent (a cmd_vel leader) is warmed up alone,
    and a changed source (numba recompiles it), an emptied cache or ``force`` does it all
    again; a torn note is no note."""
    import json

    from cotransport_agent import controller
    from cotransport_sim import run

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # the note goes there
    cache = {"present": True}  # numba itself keeps its cache where it was at import
    monkeypatch.setattr(run, "_cache_present", lambda: cache["present"])
    warmed: list[str] = []
    real = controller.warm_up
    monkeypatch.setattr(
        controller, "warm_up", lambda c, cfg: warmed.append(cfg.name) or real(c, cfg)
    )
    default = load_scenario(DEFAULT_CONFIG)
    run.precompile_kernels(default)
    assert warmed == ["leader", "follower_1"]  # the followers are all of one kind
    run.precompile_kernels(default)
    assert warmed == ["leader", "follower_1"]
    run.precompile_kernels(load_scenario("config/human_leader.yaml"))
    assert warmed[2:] == ["leader"]
    run.precompile_kernels(default, force=True)
    assert warmed[3:] == ["leader", "follower_1"]
    marker = tmp_path / "cotransport-kernels.json"
    noted = json.loads(marker.read_text())
    noted["sources"][0][1] += 1
    marker.write_text(json.dumps(noted))
    run.precompile_kernels(default)
    assert warmed[5:] == ["leader", "follower_1"]
    cache["present"] = False
    run.precompile_kernels(default)
    assert warmed[7:] == ["leader", "follower_1"]
    cache["present"] = True
    marker.write_text(marker.read_text()[:40])
    run.precompile_kernels(default)
    assert warmed[9:] == ["leader", "follower_1"]
    assert not list(tmp_path.glob(".*.tmp"))
    run.precompile_kernels(default)
    assert len(warmed) == 11


class _Rows:
    """The two fields of a BarrierSet that the redirect reads: its length and h."""

    def __init__(self, h):
        self.h = np.asarray(h, dtype=float)

    def __len__(self) -> int:
        return self.h.size


@pytest.mark.parametrize(
    ("others", "trust", "h_extra", "options", "expected"),
    [
        ((12.0, 0.0, 0.0), 2.0, 0.0, {}, 12.0 * 0.84 / 2.0),  # hand-worked below
        ((12.0, 5.0, 3.0), 1.0, 0.0, {}, 12.0 * 0.84),  # only the part into the obstacle
        ((12.0, 0.0, 0.0), 0.5, 0.0, {}, 12.0 * 0.84),  # trust below 1 counts 1
        ((12.0, 0.0, 0.0), 1.0, -0.26, {}, 12.0),  # h < 0: w capped at 1
        ((12.0, 0.0, 0.0), 1.0, 0.9, {}, None),  # h beyond circulation_h: w < 0
        ((-12.0, 0.0, 0.0), 2.0, 0.0, {}, None),  # the others pull away: nothing to redirect
        ((12.0, 0.0, 0.0), 2.0, 0.0, {"circulation_redirect": False}, None),  # the option off
        ((12.0, 0.0, 0.0), 2.0, 0.0, {"circulation_mps2": 0.0}, None),  # no circulation
    ],
)
@pytest.mark.parametrize("theta", [0.0, 1.1])
def test_the_circulation_redirects_the_others_push_into_the_obstacle(
    configs, others, trust, h_extra, options, expected, theta
):
    """``circulation_redirect``: the load at the origin, its point (0.5, 0) (load frame, turned
    by theta) 0.5 m from the obstacle point at 1.5 times its position: the normal from the
    obstacle is -(cos theta, sin theta); the others push 12 N along +x (theta = 0) into it;
    h = 0.25 - 0.09 = 0.16 (delta_p 0.3, the row's h shifted by ``h_extra``), w = 1 - h /
    circulation_h = 0.84; the redirect is 12 w / trust along the tangent that keeps the
    obstacle on the right, as the follower's attachment forces (least norm, no moment). A
    second, farther row (h = 1.2, beyond circulation_h) is not the nearest and changes nothing."""
    cfg = configs["follower_1"]
    opts = {"circulation_redirect": True, "circulation_mps2": 1.5, **options}
    ctrl = FollowerController(follower_with(cfg, **opts))
    state = LoadState(0.0, 0.0, theta, 0.0, 0.0, 0.0)
    h_d = 0.5**2 - cfg.follower.delta_p**2 + h_extra
    rows = _Rows([1.0, 1.0, 1.2, h_d])
    out = np.array([math.cos(theta), math.sin(theta)])  # the load point's direction, world
    geometry = np.zeros((2, 5, 2))
    geometry[0, 0], geometry[0, 1] = (0.0, 0.5), (0.0, 5.0)  # the farther row
    geometry[1, 0] = (0.5, 0.0)  # load point, load frame
    geometry[1, 1] = 1.0 * out  # obstacle point, world: 0.5 m beyond the load point
    r1, r2 = np.array(cfg.attachments[0], float), np.array(cfg.attachments[1], float)
    force = rot(theta, others[:2])
    pd = dataclasses.make_dataclass("P", ["others", "r1", "r2"])(
        np.array([*force, others[2]]), r1, r2
    )
    nearest = ctrl._nearest_normal(rows, geometry, state)
    u = ctrl._redirect(nearest, pd, np.array([1.0, 1.0, 3.0, trust]))
    if expected is None:
        assert u is None
        return
    tangent = np.array([-out[1], out[0]])  # J(-n) with n = -out: the obstacle on the right
    push = expected * tangent
    np.testing.assert_allclose(net_wrench(u, r1, r2), [*push, 0.0], atol=1e-9)
    np.testing.assert_allclose(u, least_norm(push, 0.0, r1, r2), atol=1e-9)


@pytest.mark.parametrize(
    ("v_t", "v_n", "side", "g"),
    [
        (0.0, 0.0, "along_motion", 1.0),  # at rest: the obstacle on the right
        (0.3, 0.0, "along_motion", 1.0),  # sliding along the right tangent already: kept
        (0.0, 0.5, "along_motion", 1.0),  # moving along the normal only: as at rest
        (-0.025, 0.0, "along_motion", 0.5),  # against it at v_s / 4: g = 1 - 2 / 4
        (-0.05, 0.3, "along_motion", 0.0),  # at v_s / 2 (the normal part changes nothing)
        (-0.1, 0.0, "along_motion", -1.0),  # at v_s: wholly turned round
        (-0.4, 0.0, "along_motion", -1.0),  # beyond v_s: still turned, not more
        (-0.4, 0.0, "right", 1.0),  # the literal rule: the obstacle on the right
    ],
)
@pytest.mark.parametrize("theta", [0.0, 1.1])
def test_the_circulation_keeps_the_way_the_load_slides(configs, v_t, v_n, side, g, theta):
    """The geometry of the redirect's test: the load point (0.5, 0) turned by theta, the
    obstacle point 0.5 m beyond it, so n = -(cos theta, sin theta) and the tangent that keeps
    the obstacle on the right is t = -J n = (-sin theta, cos theta); h = 0.16, w = 0.84. The
    load moves at v = v_t t + v_n n: with ``along_motion`` and v_s = 0.1 m/s the push is
    m a_c w g t, g = 1 - 2 min(1, -v_t / v_s) for v_t < 0, else 1."""
    cfg = configs["follower_1"]
    opts = {"circulation_mps2": 1.5, "circulation_side": side, "circulation_side_speed_mps": 0.1}
    ctrl = FollowerController(follower_with(cfg, **opts))
    out = np.array([math.cos(theta), math.sin(theta)])
    t = np.array([-out[1], out[0]])
    v = v_t * t - v_n * out
    state = LoadState(0.0, 0.0, theta, float(v[0]), float(v[1]), 0.0)
    rows = _Rows([1.0, 1.0, 0.5**2 - cfg.follower.delta_p**2])
    geometry = np.zeros((1, 5, 2))
    geometry[0, 0] = (0.5, 0.0)
    geometry[0, 1] = 1.0 * out
    push = ctrl._circulation(ctrl._nearest_normal(rows, geometry, state))
    np.testing.assert_allclose(push, cfg.load.mass * 1.5 * 0.84 * g * t, atol=1e-12)
