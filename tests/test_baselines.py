"""Baselines selected by ``controller.kind``: the assist-only follower (no_safety), psi = 1
(no_trust) and the centralized oracle (its joint QP, its rows, closed loop, the launcher's
refusal)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from cotransport_agent.allocation import allocate, wrench_of
from cotransport_agent.baselines import AssistFollower
from cotransport_agent.config import QPConfig
from cotransport_agent.controller import make_controller
from cotransport_agent.nominal import follower_force
from cotransport_agent.observation import Observation
from cotransport_agent.params import from_parameters, to_parameters
from cotransport_agent.perception import Perception
from cotransport_agent.prediction import rotate
from cotransport_agent.qp import SafetyQP, octagon_rows
from cotransport_msgs_py.types import LoadState, Wrench
from cotransport_sim.oracle import N_U, CentralizedOracle
from cotransport_sim.recording import compute_metrics
from cotransport_sim.run import run_scenario
from cotransport_sim.safety import is_safe, safety_failures
from cotransport_sim.scenario import DEFAULT_CONFIG, ConfigError, load_scenario
from cotransport_sim.world import World

KINDS = ("paper", "no_safety", "no_trust", "centralized_oracle")
FOLLOWERS = ("follower_1", "follower_2", "follower_3")


def _scenario(kind: str, **overrides):
    return load_scenario(DEFAULT_CONFIG, {"controller.kind": kind, **overrides})


# -- the kind reaches each follower through its own AgentConfig ------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_kind_sets_the_followers_own_config(kind: str) -> None:
    cfgs = _scenario(kind).agent_configs()
    paper = load_scenario(DEFAULT_CONFIG).agent_configs()
    assert cfgs["leader"] == paper["leader"]
    for name in FOLLOWERS:
        g = cfgs[name].follower
        assert g.safety_filter is (kind != "no_safety")
        assert g.trust.enabled is (kind != "no_trust")
        ref = paper[name].follower
        assert g.model_copy(update={"safety_filter": True, "trust": ref.trust}) == ref


def test_default_kind_is_paper_and_unknown_kinds_are_refused() -> None:
    assert load_scenario(DEFAULT_CONFIG).controller.kind == "paper"
    with pytest.raises(ConfigError) as e:
        _scenario("telepathy")
    assert e.value.path == "controller.kind"


def test_the_kind_wins_over_a_per_agent_override() -> None:
    sc = _scenario(
        "no_trust", **{"agents[1].controller": {"follower": {"trust": {"enabled": True}}}}
    )
    assert sc.agent_configs()["follower_1"].follower.trust.enabled is False


def test_ros_parameters_carry_the_kind_and_build_the_same_controller() -> None:
    """The agent node rebuilds the AgentConfig from its parameters and calls make_controller."""
    for kind in KINDS:
        cfg = _scenario(kind).agent_configs()["follower_2"]
        params = to_parameters(cfg)
        assert params["follower.safety_filter"] is (kind != "no_safety")
        assert params["follower.trust.enabled"] is (kind != "no_trust")
        assert from_parameters("follower_2", params) == cfg
    cfg = _scenario("no_safety").agent_configs()["follower_2"]
    assert isinstance(
        make_controller(from_parameters("follower_2", to_parameters(cfg))), AssistFollower
    )


def test_no_safety_builds_the_assist_follower() -> None:
    cfgs = _scenario("no_safety").agent_configs()
    for name in FOLLOWERS:
        assert isinstance(make_controller(cfgs[name]), AssistFollower)
    with pytest.raises(ValueError):
        AssistFollower(cfgs["leader"])


# -- AssistFollower: (24)-(26) and nothing else ----------------------------------------------------
def test_assist_follower_applies_the_assist_law() -> None:
    cfg = _scenario("no_safety").agent_configs()["follower_1"]
    ctrl = AssistFollower(cfg)
    g = cfg.follower
    state = LoadState(1.0, -2.0, 0.7, 0.3, -0.4, 0.2)
    cmd = ctrl.step(Observation("follower_1", 5, state))
    v = np.array([0.3, -0.4])
    k_a = g.assist_force(cfg.load.mass)
    force = k_a * v / math.sqrt(0.25 + g.v_smoothing**2)
    assert np.allclose([cmd.wrench.fx, cmd.wrench.fy], force, atol=1e-12)
    assert abs(cmd.wrench.mz) < 1e-12
    r1, r2 = (rotate(0.7, np.asarray(p)) for p in cfg.attachments)
    assert np.allclose(cmd.u, allocate(follower_force(v, k_a, g.v_smoothing), 0.0, r1, r2))
    assert cmd.wrench.stamp_ns == 5
    assert "psi" not in cmd.diagnostics and "qp_status" not in cmd.diagnostics
    rest = ctrl.step(Observation("follower_1", 6, LoadState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    assert np.all(rest.u == 0.0)
    bad = ctrl.step(Observation("follower_1", 7, LoadState(math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)))
    assert bad.diagnostics["status"] == "invalid_observation" and np.all(bad.u == 0.0)


# -- closed loop on config/default.yaml ------------------------------------------------------------
@pytest.mark.slow
def test_no_safety_collides_on_default() -> None:
    """The assist law alone runs into the wall at (3, 3) about 5.2 s in, behind the paper's
    blind leader (its followers each push the whole k_a, n times the push the protocol
    promises, which a yielding leader would feel as the team holding it back: it then pulls
    less and the team reaches the wall later, at 12.6 s)."""
    sc = _scenario(
        "no_safety",
        **{"run.stop_on_collision": True, "controller.leader.yield_to_team.enabled": False},
    )
    rec = run_scenario(sc, duration_s=7.0)
    m = compute_metrics(rec)
    assert m["status"] == "collision" and m["collisions"] >= 1
    assert 4.5 < m["sim_time_s"] < 6.0
    assert m["first_intervention_s"] is None


@pytest.mark.slow
def test_no_trust_keeps_psi_at_one() -> None:
    rec = run_scenario(_scenario("no_trust"), duration_s=6.5)
    assert rec.first_intervention_s is not None  # the first wall is met about 5.6 s in
    for name in FOLLOWERS:
        trust = rec.agents[name].trust
        assert len(trust) == len(rec.t) and all(psi == 1.0 for psi in trust)


@pytest.mark.slow
def test_oracle_is_safe_on_default() -> None:
    rec = run_scenario(_scenario("centralized_oracle"))
    m = compute_metrics(rec)
    assert m["barrier_safe"] and is_safe(m), safety_failures(m)
    assert m["sim_time_s"] == pytest.approx(30.0)
    assert m["max_speed_mps"] <= m["delta_v"]
    assert m["min_clearance_m"] > 0.25
    assert m["qp_failures"] == 0 and m["first_intervention_s"] is not None
    for name in FOLLOWERS:
        tr = rec.agents[name]
        assert all(psi == 1.0 for psi in tr.trust)
        assert len(tr.h_v) == len(rec.t) and all(math.isfinite(h) for h in tr.h_v)
        assert tr.backup_steps == 0  # h_d is never given up


# -- the oracle's joint QP against an independent solver -------------------------------------------
def _slsqp(u_nom, a, b, bounds, start):
    """min |u - u_nom|^2 s.t. a u >= b and -c <= C u <= c by scipy's SLSQP (unit rows, the
    objective scaled to order one)."""
    norms = np.linalg.norm(a, axis=1)
    a, b = a / norms[:, None], b / norms
    c_mat, c = bounds
    g_mat = np.vstack([a, -c_mat, c_mat])
    g_vec = np.concatenate([b, -c, -c])
    scale = 1.0 / (1.0 + u_nom @ u_nom)
    res = minimize(
        lambda u: scale * float((u - u_nom) @ (u - u_nom)),
        start,
        jac=lambda u: 2.0 * scale * (u - u_nom),
        constraints=[{"type": "ineq", "fun": lambda u: g_mat @ u - g_vec, "jac": lambda u: g_mat}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 1000},
    )
    assert res.success, res.message
    return res.x


def test_joint_qp_hand_worked_case() -> None:
    """One row, no bounds: the projection u_nom + (b - a.u_nom)/|a|^2 a."""
    qp = SafetyQP(QPConfig(max_constraints=4), [None, None])
    u_nom = np.arange(8.0)
    a = np.zeros((1, 8))
    a[0, 1], a[0, 6] = 1.0, -2.0
    b = np.array([3.0])
    res = qp.solve(u_nom, a, b, ["d"])
    expected = u_nom.copy()
    expected[1] += (3.0 + 11.0) / 5.0
    expected[6] -= 2.0 * (3.0 + 11.0) / 5.0
    assert res.status == "optimal"
    assert np.allclose(res.u, expected, atol=1e-7)
    assert qp.solve(expected + a[0], a, b, ["d"]).status == "nominal"


@pytest.mark.parametrize("seed", range(8))
def test_joint_qp_matches_slsqp(seed: int) -> None:
    """Random feasible instances over three followers (u in R^12), two of them bounded."""
    rng = np.random.default_rng(seed)
    limits = [None, 40.0, 25.0]
    qp = SafetyQP(QPConfig(max_constraints=8), limits)
    n = N_U * len(limits)
    blocks = []
    for i, lim in ((1, 40.0), (2, 25.0)):
        blk = np.zeros((8, n))
        blk[:, N_U * i : N_U * (i + 1)] = octagon_rows(lim)[0]
        blocks.append(blk)
    bounds = (np.vstack(blocks), np.concatenate([octagon_rows(40.0)[1], octagon_rows(25.0)[1]]))
    u_f = rng.normal(0.0, 5.0, n)
    u_f[4:] = np.clip(u_f[4:], -8.0, 8.0)
    a = rng.normal(0.0, 1.0, (5, n)) * rng.choice([1e-3, 1.0, 30.0], size=(5, 1))
    b = a @ u_f - rng.uniform(0.0, 2.0, 5) * np.linalg.norm(a, axis=1)
    u_nom = rng.normal(0.0, 20.0, n)
    res = qp.solve(u_nom, a, b, ["v", "omega", "d", "d", "d"])
    ref = _slsqp(u_nom, a, b, bounds, u_f)
    assert res.status in ("optimal", "nominal"), res.status
    assert qp.feasible(a, b, res.u, 1e-7)
    assert np.linalg.norm(res.u - ref) <= 1e-5 * max(1.0, np.linalg.norm(ref))


def test_joint_qp_relaxes_an_infeasible_problem_and_keeps_the_bounds() -> None:
    qp = SafetyQP(QPConfig(max_constraints=4), [10.0, 10.0])
    u_nom = np.zeros(8)
    a = np.zeros((2, 8))
    a[0, 0] = a[1, 0] = 1.0
    a[1] *= -1.0
    b = np.array([1.0, 1.0])
    res = qp.solve(u_nom, a, b, ["v", "d"])
    assert res.status == "relaxed" and res.safe  # h_d kept exactly, the speed row given up
    assert res.u[0] == pytest.approx(-1.0, abs=1e-9)
    assert np.all(np.abs(qp.bound_a @ res.u) <= qp.bound_c * (1 + 1e-9))


# -- the oracle's rows are the true team dynamics --------------------------------------------------
def _near_wall_world():
    # fixed points (the paper's rows); the sliding rows of ``geometry: outline`` have their own
    # finite-difference tests (tests/test_sliding.py)
    paper_rows = {
        "controller.follower.perception.geometry": "points",
        "controller.follower.perception.nearest": "points",
        "controller.follower.perception.point_filter_s": 0.0,
        "controller.follower.perception.fusion_s": 0.0,
        "controller.follower.perception.obstacle_motion": "static",
        "controller.follower.robust.obstacle_margin_m": 0.0,
    }
    sc = _scenario(
        "centralized_oracle",
        **{"load.initial": {"x": 3.0, "y": 2.25, "theta": 0.3}, **paper_rows},
    )
    world = World(sc)
    return sc, world


def test_oracle_rows_are_the_derivatives_of_the_true_motion() -> None:
    """h_v, h_omega, h_d along the exact motion under the leader's wrench plus every follower's
    u (finite differences), so L_G over the joint input is ordered and complete."""
    sc, world = _near_wall_world()
    oracle = CentralizedOracle(sc)
    rng = np.random.default_rng(3)
    state = LoadState(3.0, 2.25, 0.3, 0.2, 0.35, -0.15)
    lead = Wrench(4.0, -2.0, 0.7)
    pds = oracle._dynamics(np.array([3.0, 0.2, 2.25, 0.35, 0.3, -0.15]), 0.3, lead.as_array())
    scans = [s for r in world.readings().values() for s in r.scans]
    barriers = oracle.barriers(pds, state, scans)
    assert [b.kind for b in barriers[:2]] == ["v", "omega"] and len(barriers) > 2
    u = rng.normal(0.0, 5.0, N_U * 3)
    w = lead.as_array() + sum(
        wrench_of(u[4 * i : 4 * i + 4], pd.r1, pd.r2) for i, pd in enumerate(pds)
    )
    m, inertia = oracle.mass, oracle.inertia
    acc, alpha = w[:2] / m, w[2] / inertia
    v, omega = np.array([0.2, 0.35]), -0.15
    assert barriers[0].top_derivative(u) == pytest.approx(-2.0 * v @ acc, rel=1e-12)
    assert barriers[1].top_derivative(u) == pytest.approx(-2.0 * omega * alpha, rel=1e-12)

    ops = Perception(sc.controller.follower.perception, oracle.protected, dt=oracle.dt).update(
        state, scans
    )
    where = {f"d/{op.track}/{op.point}": op for op in ops}

    def h_d(t: float, op) -> float:
        p = np.array([3.0, 2.25]) + v * t + 0.5 * acc * t * t
        th = 0.3 + omega * t + 0.5 * alpha * t * t
        d = p + rotate(th, oracle.protected[op.point]) - op.position
        return float(d @ d - sc.controller.follower.delta_p**2)

    for bar in barriers[2:]:
        op = where[bar.key]
        assert bar.h == pytest.approx(h_d(0.0, op), abs=1e-12)
        h_dot = (h_d(1e-5, op) - h_d(-1e-5, op)) / 2e-5
        h_ddot = (h_d(1e-3, op) - 2 * h_d(0.0, op) + h_d(-1e-3, op)) / 1e-6
        assert bar.lf == pytest.approx(h_dot, abs=1e-6)
        assert bar.top_derivative(u) == pytest.approx(h_ddot, abs=1e-4)


def _at_speed_limit(exact_hold: bool) -> tuple[float, float]:
    """One oracle step with the load at delta_v and a leader pushing sideways and forward:
    (speed after the held period, delta_v)."""
    sc = _scenario("centralized_oracle")
    oracle = CentralizedOracle(sc, exact_hold=exact_hold)
    dv = sc.controller.follower.delta_v
    state = LoadState(0.0, 0.0, 0.0, dv, 0.0, 0.0)
    lead = Wrench(15.0, 40.0, 0.0, 0)
    cmds = oracle.step(state, 0, {}, {"leader": lead})
    w = lead.as_array() + sum(
        np.array([c.wrench.fx, c.wrench.fy, c.wrench.mz]) for c in cmds.values()
    )
    v1 = np.array([dv, 0.0]) + w[:2] / oracle.mass * oracle.dt
    assert all(c.diagnostics["psi"] == 1.0 for c in cmds.values())
    return float(np.hypot(*v1)), dv


def test_oracle_holds_the_speed_limit_over_the_held_period() -> None:
    """The relative-degree-1 row alone lets |v| creep over delta_v by dt^2 |a|^2 per period;
    with the hold term (``exact_hold``) the sampled speed stays within it."""
    speed, dv = _at_speed_limit(exact_hold=True)
    assert speed <= dv
    speed_literal, _ = _at_speed_limit(exact_hold=False)
    assert speed_literal > dv


# -- the oracle stays in the harness ---------------------------------------------------------------
def test_only_the_in_process_runner_builds_the_oracle() -> None:
    from test_boundaries import source_modules, within

    users = {
        rel
        for rel, (_, imports) in source_modules().items()
        if any(within(m, "cotransport_sim.oracle") for m in imports)
    }
    assert users == {"cotransport_sim/run.py"}


def test_launcher_refuses_the_oracle(processes, tmp_path) -> None:
    out = tmp_path / "run"
    args = ["-m", "cotransport_sim.launch", "--set", "controller.kind=centralized_oracle"]
    proc = processes.start([*args, "--out", str(out), "--quiet"])
    proc.wait(timeout=120)
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    assert proc.returncode == 2
    assert stdout == ""
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(
        "launch error: controller.kind: centralized_oracle breaks the no-communication rule"
    )
    assert "python -m cotransport_sim.run" in lines[0]
    assert not out.exists()
    assert processes.running() == []


def test_launch_function_refuses_the_oracle(tmp_path) -> None:
    from cotransport_sim.launch import launch

    with pytest.raises(ConfigError) as e:
        launch(_scenario("centralized_oracle"), tmp_path, mode="lockstep", duration_s=1.0)
    assert e.value.path == "controller.kind"
    assert list(tmp_path.iterdir()) == []


def test_in_process_runner_builds_only_the_leader_with_the_oracle() -> None:
    built = []

    def factory(cfg):
        built.append(cfg.name)
        return make_controller(cfg)

    rec = run_scenario(_scenario("centralized_oracle"), duration_s=0.05, factory=factory)
    assert built == ["leader"]
    assert len(rec.t) == 5
    for name in FOLLOWERS:
        assert rec.agents[name].trust == [1.0] * 5
        assert any(f != (0.0, 0.0, 0.0) for f in rec.agents[name].forces)
