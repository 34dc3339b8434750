"""The follower's control step, replayed on the observations of a real run, and its QP against
exact active-set solvers (daqp, quadprog) on the very same problems."""

from __future__ import annotations

import statistics
import time

import numpy as np

from benchmarks.common import Row
from cotransport_agent.config import AgentConfig
from cotransport_agent.controller import FollowerController, make_controller
from cotransport_agent.observation import Observation
from cotransport_agent.qp import SafetyQP
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import load_scenario


class _Recorder:
    """A controller that records every observation it is given."""

    def __init__(self, config: AgentConfig, log: dict[str, list[Observation]]) -> None:
        self.inner = make_controller(config)
        self.name = self.inner.name
        self.log = log.setdefault(config.name, [])
        self.config = config

    def reset(self) -> None:
        self.inner.reset()

    def step(self, obs: Observation):
        self.log.append(obs)
        return self.inner.step(obs)


def record_observations(config: str, duration_s: float, overrides: dict | None = None):
    """Every agent's observations over an in-process run, and the agents' configs."""
    sc = load_scenario(config, overrides or {})
    log: dict[str, list[Observation]] = {}
    configs: dict[str, AgentConfig] = {}

    def factory(cfg: AgentConfig):
        configs[cfg.name] = cfg
        return _Recorder(cfg, log)

    run_scenario(sc, duration_s=duration_s, factory=factory)
    return log, configs


EVICT_BYTES = 16 * 1024 * 1024
"""Written between the steps of a cold replay: four times this machine's L2 cache per core."""


def replay(
    cfg: AgentConfig,
    observations: list[Observation],
    record: bool = False,
    evict: np.ndarray | None = None,
) -> tuple[list[float], list]:
    """Step times of a fresh follower over ``observations`` (s) and, with ``record``, the QPs
    it solved (from a second, untimed pass). With ``evict``, every element of that array is
    written before each step (untimed), so that each step starts with cold caches, as it does
    when other processes ran on the core in between."""
    ctrl = FollowerController(cfg)
    times = []
    for obs in observations:
        if evict is not None:
            evict += 1.0
        t0 = time.perf_counter()
        ctrl.step(obs)
        times.append(time.perf_counter() - t0)
    problems: list[tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]] = []
    if record:
        solve = ctrl.qp.solve

        def recording_solve(u_nom, a, b, kinds, contact=None, backup=None):
            problems.append((u_nom.copy(), a.copy(), b.copy(), list(kinds)))
            return solve(u_nom, a, b, kinds, contact, backup)

        ctrl.qp.solve = recording_solve
        ctrl.reset()
        for obs in observations:
            ctrl.step(obs)
    return times, problems


def _violation(qp: SafetyQP, a: np.ndarray, b: np.ndarray, u: np.ndarray) -> float:
    norms = np.maximum(np.linalg.norm(a, axis=1), 1e-12)
    viol = np.max(np.maximum((b - a @ u) / norms, 0.0), initial=0.0)
    if qp.nb:
        viol = max(viol, float(np.max(np.abs(qp.bound_a @ u) - qp.bound_c, initial=0.0)))
    return float(viol)


def _exact_solvers():
    out = {}
    try:
        import daqp

        def solve_daqp(u_nom, a, b, bound_a, bound_c):
            h = np.eye(4)
            f = -u_nom
            big = 1e30
            amat = np.vstack([a, bound_a])
            bupper = np.concatenate([np.full(len(b), big), bound_c])
            blower = np.concatenate([b, -bound_c])
            sense = np.zeros(len(bupper), dtype=np.int32)
            x, _, exitflag, _ = daqp.solve(h, f, amat, bupper, blower, sense)
            return np.asarray(x), exitflag == 1

        out["daqp"] = solve_daqp
    except ImportError:
        pass
    try:
        import quadprog

        def solve_quadprog(u_nom, a, b, bound_a, bound_c):
            c = np.vstack([a, bound_a, -bound_a]).T
            d = np.concatenate([b, -bound_c, -bound_c])
            try:
                x = quadprog.solve_qp(np.eye(4), u_nom, c, d)[0]
            except ValueError:
                return np.full(4, np.nan), False
            return x, True

        out["quadprog"] = solve_quadprog
    except ImportError:
        pass
    return out


def _time_safety_qp(qp: SafetyQP, active: list) -> tuple[float, float]:
    times, viol = [], 0.0
    for u_nom, a, b, kinds in active:
        t0 = time.perf_counter()
        res = qp.solve(u_nom, a, b, kinds)
        times.append(time.perf_counter() - t0)
        viol = max(viol, _violation(qp, a, b, res.u))
    return statistics.median(times) * 1e6, viol


def qp_anchors(cfg: AgentConfig, problems: list) -> list[Row]:
    """The project's QP (``SafetyQP``: the nominal check, row scaling, the solve and the
    solution check), with each solver it offers, and the exact solvers called bare on the same
    problems: median time and largest constraint violation."""
    qp = SafetyQP(cfg.follower.qp, cfg.follower.max_point_force_n)
    active = [p for p in problems if not qp.feasible(p[1], p[2], p[0], 0.0)]
    if not active:
        return [Row("QP: no active problem in the recorded run", 0.0, "µs")]
    rows = []
    ours, viol = _time_safety_qp(qp, active)
    rows.append(
        Row(
            f"QP alone, SafetyQP with {cfg.follower.qp.solver} (default; {len(active)} "
            "active problems)",
            ours,
            "µs",
            note=f"max violation {viol:.1e} N",
            extra={"max_violation_n": viol},
        )
    )
    other = "osqp" if cfg.follower.qp.solver == "daqp" else "daqp"
    alt = SafetyQP(
        cfg.follower.qp.model_copy(update={"solver": other}), cfg.follower.max_point_force_n
    )
    t_alt, v_alt = _time_safety_qp(alt, active)
    rows.append(
        Row(
            f"QP alone, SafetyQP with {other}",
            t_alt,
            "µs",
            anchor="the default",
            anchor_value=ours,
            note=f"max violation {v_alt:.1e} N",
            extra={"max_violation_n": v_alt},
        )
    )
    for name, solver in _exact_solvers().items():
        t, v, fails = [], 0.0, 0
        for u_nom, a, b, _ in active:
            norms = np.maximum(np.linalg.norm(a, axis=1), 1e-12)
            an, bn = a / norms[:, None], b / norms
            t0 = time.perf_counter()
            x, ok = solver(u_nom, an, bn, qp.bound_a, qp.bound_c)
            t.append(time.perf_counter() - t0)
            if ok and np.all(np.isfinite(x)):
                v = max(v, _violation(qp, a, b, x))
            else:
                fails += 1
        rows.append(
            Row(
                f"QP alone, {name} called bare (exact active set)",
                statistics.median(t) * 1e6,
                "µs",
                anchor="the default",
                anchor_value=ours,
                note=f"max violation {v:.1e} N, {fails} infeasible/failed",
                extra={"max_violation_n": v, "failed": fails},
            )
        )
    return rows


def run(quick: bool) -> list[Row]:
    """Follower step on config/default.yaml: every follower's observations of one in-process
    run, replayed through fresh controllers (``repeats`` times; the median of the medians)."""
    duration, repeats = (10.0, 2) if quick else (30.0, 5)
    log, configs = record_observations("config/default.yaml", duration)
    followers = [(cfg, log[name]) for name, cfg in configs.items() if cfg.role == "follower"]
    medians, all_times, problems = [], [], []
    for r in range(repeats):
        times = []
        for cfg, observations in followers:
            t, probs = replay(cfg, observations, record=r == 0)
            times += t
            problems += probs
        medians.append(statistics.median(times))
        all_times += times
    med = statistics.median(medians) * 1e6
    p90 = float(np.percentile(all_times, 90)) * 1e6
    rows = [
        Row(
            "follower control step, default scene (median)",
            med,
            "µs",
            target="≤ 150 µs (stretch 60)",
            met=med <= 150.0,
            note=f"p90 {p90:.0f} µs, mean {statistics.mean(all_times) * 1e6:.0f} µs; "
            f"{len(all_times) // repeats} steps x {repeats}",
            extra={"p90_us": p90, "mean_us": statistics.mean(all_times) * 1e6},
        )
    ]
    rows.append(_cold_row(followers, 200 if quick else 600))
    return rows + qp_anchors(followers[0][0], problems)


def _cold_row(followers: list, steps: int) -> Row:
    """Steps with cold caches (:data:`EVICT_BYTES` written before each) against the same steps
    warm: over ROS the simulator and the other agents run on the core between two steps of an
    agent."""
    evict = np.zeros(EVICT_BYTES // 8)
    warm, cold = [], []
    for cfg, observations in followers:
        warm += replay(cfg, observations[:steps])[0]
        cold += replay(cfg, observations[:steps], evict=evict)[0]
    med, warm_us = statistics.median(cold) * 1e6, statistics.median(warm) * 1e6
    return Row(
        f"follower control step, caches cold ({EVICT_BYTES >> 20} MiB written before each)",
        med,
        "µs",
        anchor="the same steps warm",
        anchor_value=warm_us,
        note=f"{med / warm_us:.1f}× the warm median; {len(cold)} steps (the first {steps} of "
        "each follower): the cost of a step when other processes ran on the core in between, "
        "as in the ROS lockstep run",
        extra={"ratio": med / warm_us},
    )
