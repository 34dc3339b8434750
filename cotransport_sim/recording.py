"""Per-step records of a run (ground truth, applied wrenches, controller diagnostics) and the
metrics computed from them. Both the in-process runner and the ROS launcher fill a
:class:`RunRecord`, so both write the same ``metrics.json``, ``trajectory.csv`` and report."""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cotransport_agent.allocation import wrench_limits
from cotransport_msgs_py.types import Wrench
from cotransport_sim.geometry import polyline_distances
from cotransport_sim.safety import is_collision_free, safety_failures
from cotransport_sim.scenario import Scenario
from cotransport_sim.world import Truth


@dataclass
class AgentTrace:
    role: str
    forces: list[tuple[float, float, float]] = field(default_factory=list)
    trust: list[float] = field(default_factory=list)
    h_v: list[float] = field(default_factory=list)
    h_omega: list[float] = field(default_factory=list)
    h_d_min: list[float] = field(default_factory=list)
    qp_failures: int = 0
    qp_relaxed: int = 0
    backup_steps: int = 0
    """Steps on which the agent's QP could not keep h_d and it braked (the backup)."""
    backup: list[bool] = field(default_factory=list)
    saturated_steps: int = 0
    """Steps whose command had an attachment force at the actuator bound."""
    missed_commands: int = 0
    """Lockstep steps that timed out waiting for this agent's wrench (it applied zero)."""
    late_commands: int = 0
    """Steps that held a wrench answering an older sensor time (realtime: no answer yet)."""
    rejected_commands: int = 0
    """Commands refused (non-finite, beyond the actuator bound, or stamped with no step's
    time): the agent applied zero for that step."""
    rejected_inputs: int = 0
    """Malformed sensor messages the agent refused (its own count, from its diagnostics)."""
    step_time_s: list[float] = field(default_factory=list)


@dataclass
class RunRecord:
    """Everything a run produced, step by step (index k = control step)."""

    scenario: Scenario
    mode: str = "in_process"
    """``in_process``, ``lockstep`` or ``realtime`` (the ROS timing modes)."""
    t: list[float] = field(default_factory=list)
    states: list[tuple[float, ...]] = field(default_factory=list)
    clearance: list[float] = field(default_factory=list)
    collisions: int = 0
    desired: list[tuple[float, float]] = field(default_factory=list)
    """The leader's reference p_d(tau) per step, as it reported it."""
    path_delay: list[float] = field(default_factory=list)
    """The leader's reference governor delay t - tau per step (s)."""
    obstacles: list[np.ndarray] = field(default_factory=list)
    """Moving obstacles' origins per step (M, 2)."""
    hits: list[np.ndarray] = field(default_factory=list)
    agents: dict[str, AgentTrace] = field(default_factory=dict)
    first_intervention_s: float | None = None
    """First time a follower's safety QP changed its nominal input."""
    faults: dict[str, Any] = field(default_factory=dict)
    """What the injected faults did (``Episode.fault_report``)."""
    lost_agents: list[dict[str, Any]] = field(default_factory=list)
    """Agents lost during the run: ``agent``, ``t_s`` and ``reason``."""
    status: str = "completed"
    status_time_s: float | None = None
    status_reason: str = ""
    wall_time_s: float = 0.0

    def __post_init__(self) -> None:
        for name, spec in zip(self.scenario.agent_names(), self.scenario.agents, strict=True):
            self.agents.setdefault(name, AgentTrace(spec.role))

    def add(
        self,
        truth: Truth,
        applied: dict[str, Wrench],
        diagnostics: dict[str, dict[str, Any]],
        moving: np.ndarray | None = None,
    ) -> None:
        """Record one control step: the truth at its end and what was applied during it."""
        self.t.append(truth.t_ns * 1e-9)
        s = truth.state
        self.states.append((s.x, s.y, s.theta, s.vx, s.vy, s.omega))
        self.clearance.append(truth.min_clearance)
        self.collisions = truth.collisions
        if moving is not None:
            self.obstacles.append(moving)
        nan = math.nan
        for name, tr in self.agents.items():
            w = applied.get(name, Wrench(0.0, 0.0, 0.0))
            tr.forces.append((w.fx, w.fy, w.mz))
            d = diagnostics.get(name, {})
            tr.saturated_steps += bool(d.get("saturated", False))
            tr.rejected_inputs = max(tr.rejected_inputs, int(d.get("rejected_inputs", 0)))
            if tr.role == "leader":
                self.desired.append(tuple(d.get("p_d", (nan, nan))))
                self.path_delay.append(float(d.get("path_delay_s", nan)))
            else:
                tr.trust.append(float(d.get("psi", nan)))
                tr.h_v.append(float(d.get("h_v", nan)))
                tr.h_omega.append(float(d.get("h_omega", nan)))
                tr.h_d_min.append(float(d.get("h_d_min", nan)))
                tr.qp_failures += d.get("qp_status") == "failed"
                tr.qp_relaxed += d.get("qp_status") == "relaxed"
                on_backup = d.get("qp_status") == "backup"
                tr.backup_steps += on_backup
                tr.backup.append(on_backup)
                if self.first_intervention_s is None and d.get("qp_status", "nominal") != "nominal":
                    self.first_intervention_s = self.t[-1]
            if "step_time_s" in d:
                tr.step_time_s.append(float(d["step_time_s"]))


def _violation_time(values: np.ndarray, limit: float, dt: float) -> float:
    return float(np.count_nonzero(values > limit) * dt)


def _longest_run(mask: np.ndarray) -> int:
    longest = run = 0
    for v in mask:
        run = run + 1 if v else 0
        longest = max(longest, run)
    return longest


def barrier_stats(h: np.ndarray, dt: float) -> dict[str, float | None]:
    """Time below zero, longest stretch below zero (s) and minimum of one barrier's trace
    (non-finite samples are not counted)."""
    h = np.asarray(h, dtype=float)
    h = h[np.isfinite(h)]
    below = h < 0.0
    return {
        "below_zero_s": float(np.count_nonzero(below) * dt),
        "longest_below_zero_s": _longest_run(below) * dt,
        "min": float(h.min()) if h.size else None,
    }


def true_barriers(
    states: np.ndarray, clearance: np.ndarray, delta_p: float, delta_v: float, delta_omega: float
) -> dict[str, np.ndarray]:
    """The barriers (27)-(29) of the ground truth at every step: h_d from the clearance between
    the load's outline and the nearest obstacle, h_v and h_omega from the true velocity."""
    st = np.asarray(states, dtype=float).reshape(-1, 6)
    clear = np.asarray(clearance, dtype=float)
    return {
        "d": clear * clear - delta_p * delta_p,
        "v": delta_v * delta_v - (st[:, 3] ** 2 + st[:, 4] ** 2),
        "omega": delta_omega * delta_omega - st[:, 5] ** 2,
    }


def force_total_variation(forces: np.ndarray, duration_s: float) -> float:
    """Mean of sum_k |F[k] - F[k-1]| per second (N/s) of an (K, >=2) force history."""
    if len(forces) < 2 or duration_s <= 0.0:
        return 0.0
    f = np.asarray(forces, dtype=float).reshape(len(forces), -1)[:, :2]
    steps = np.hypot(*np.diff(f, axis=0).T)
    return float(np.sum(steps[np.isfinite(steps)]) / duration_s)


def command_limits(sc: Scenario) -> dict[str, tuple[float, float] | None]:
    """Each agent's largest net force and moment (N, N m) with both attachment forces within
    ``max_point_force_n`` (``None``: unbounded)."""
    out: dict[str, tuple[float, float] | None] = {}
    for name, cfg in sc.agent_configs().items():
        gains = cfg.leader if cfg.role == "leader" else cfg.follower
        out[name] = wrench_limits(cfg.attachments, gains.max_point_force_n)
    return out


def actuator_bounds(sc: Scenario) -> dict[str, float | None]:
    """Each agent's bound on its net force (N): two attachment points at
    ``max_point_force_n`` each; ``None`` where the agent has no bound."""
    return {name: None if lim is None else lim[0] for name, lim in command_limits(sc).items()}


def leader_trajectory(sc: Scenario):
    """The leader's desired trajectory of the scenario (its own config, ``None`` for a leader
    driven by ``cmd_vel`` or a team without a leader)."""
    from cotransport_agent.trajectory import make_trajectory

    for cfg in sc.agent_configs().values():
        if cfg.role == "leader" and not cfg.takes_cmd_vel and cfg.leader.trajectory is not None:
            return make_trajectory(cfg.leader.trajectory)
    return None


def path_deviation(positions: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each position (K, 2) from the polyline ``path`` (P, 2): how far the load is
    from the desired path as a curve, whenever it is there."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    if path.shape[0] < 2:
        return np.hypot(*(pos - path[:1]).T) if path.size else np.full(len(pos), np.nan)
    # fresh, writable copies: a read-only array is another numba signature, compiled on the spot
    return polyline_distances(
        np.array(pos, np.float64, order="C"), np.array(path, np.float64, order="C")
    )


def tracking_metrics(rec: RunRecord, st: np.ndarray) -> dict[str, float | None]:
    """The transport's tracking: ``tracking_rmse_m`` against the time-indexed p_d(t) of the
    leader's trajectory (or, without one, against what the leader reported), the deviation
    from the desired path as a curve (RMS and max, ``path_deviation_*``) and the reference
    governor's delay (``path_delay_*``: t - tau as the leader reports it)."""
    out: dict[str, float | None] = {
        "tracking_rmse_m": math.nan,
        "path_deviation_rms_m": None,
        "path_deviation_max_m": None,
        "path_delay_max_s": None,
        "path_delay_final_s": None,
    }
    if not st.size:
        return out
    traj = leader_trajectory(rec.scenario)
    t = np.asarray(rec.t, dtype=float) - 1.0 / rec.scenario.timing.control_hz
    pos = st[:, :2]
    if traj is not None:
        desired = np.array([traj(float(tk))[0] for tk in t])
        end = min(float(rec.t[-1]), traj.end_s)
        grid = np.linspace(0.0, end, max(2, int(end * 50) + 1))
        curve = np.array([traj(float(tk))[0] for tk in grid])
        dev = path_deviation(pos, curve)
        out["path_deviation_rms_m"] = float(np.sqrt(np.nanmean(dev**2)))
        out["path_deviation_max_m"] = float(np.nanmax(dev))
    elif rec.desired:
        desired = np.asarray(rec.desired, dtype=float)[: len(pos)]
    else:
        return out
    n = min(len(desired), len(pos))
    sq = np.sum((pos[:n] - desired[:n]) ** 2, axis=1)
    sq = sq[np.isfinite(sq)]
    out["tracking_rmse_m"] = float(np.sqrt(np.mean(sq))) if sq.size else math.nan
    delay = np.asarray(rec.path_delay, dtype=float)
    delay = delay[np.isfinite(delay)]
    if delay.size:
        out["path_delay_max_s"] = float(delay.max())
        out["path_delay_final_s"] = float(delay[-1])
    return out


def compute_metrics(rec: RunRecord) -> dict[str, Any]:
    """The metrics.json schema (key names are fixed; tools read them)."""
    sc = rec.scenario
    follower = sc.controller.follower
    dt = 1.0 / sc.timing.control_hz
    st = np.asarray(rec.states, dtype=float).reshape(-1, 6)
    speed = np.hypot(st[:, 3], st[:, 4]) if st.size else np.zeros(0)
    omega = np.abs(st[:, 5]) if st.size else np.zeros(0)
    finite = np.isfinite(speed) & np.isfinite(omega)

    def fmax(a: np.ndarray) -> float:
        a = a[np.isfinite(a)]
        return float(a.max()) if a.size else 0.0

    duration = rec.t[-1] if rec.t else 0.0
    bounds = actuator_bounds(sc)
    peaks, agents, within = [], {}, True
    for name, tr in rec.agents.items():
        f = np.asarray(tr.forces, dtype=float).reshape(-1, 3)
        peak = fmax(np.hypot(f[:, 0], f[:, 1])) if f.size else 0.0
        peaks.append(peak)
        bound = bounds.get(name)
        ok = bound is None or (peak <= bound * (1.0 + 1e-9) and np.all(np.isfinite(f)))
        within = within and bool(ok)
        trust = np.asarray(tr.trust, dtype=float)
        trust = trust[np.isfinite(trust)]
        agents[name] = {
            "role": tr.role,
            "peak_force_n": peak,
            "force_bound_n": bound,
            "force_tv_nps": force_total_variation(f, duration),
            "saturation_s": tr.saturated_steps * dt,
            "mean_trust": float(np.mean(trust)) if trust.size else None,
            "min_trust": float(np.min(trust)) if trust.size else None,
            "qp_failures": tr.qp_failures,
            "qp_relaxed": tr.qp_relaxed,
            "backup_steps": tr.backup_steps,
            "backup_s": tr.backup_steps * dt,
            "missed_commands": tr.missed_commands,
            "late_commands": tr.late_commands,
            "rejected_commands": tr.rejected_commands,
            "rejected_inputs": tr.rejected_inputs,
            "mean_step_time_s": float(np.mean(tr.step_time_s)) if tr.step_time_s else None,
        }
    h_d = [v for tr in rec.agents.values() for v in tr.h_d_min if math.isfinite(v)]
    traces = [np.asarray(tr.h_d_min, dtype=float) for tr in rec.agents.values() if tr.h_d_min]
    # fmin: a step where some agent reported nothing (NaN) still counts the others' h_d
    worst_h_d = np.fmin.reduce(np.vstack(traces), axis=0) if traces else np.zeros(0)
    truth = true_barriers(
        st, np.asarray(rec.clearance, dtype=float), follower.delta_p, follower.delta_v,
        follower.delta_omega,
    )  # fmt: skip
    barriers = {kind: barrier_stats(h, dt) for kind, h in truth.items()}
    tracking = tracking_metrics(rec, st)
    clear = np.asarray(rec.clearance, dtype=float)
    m = {
        "status": rec.status,
        "status_time_s": rec.status_time_s,
        "status_reason": rec.status_reason,
        "scenario": sc.name,
        "seed": sc.seed,
        "mode": rec.mode,
        "sim_time_s": rec.t[-1] if rec.t else 0.0,
        "first_intervention_s": rec.first_intervention_s,
        "wall_time_s": rec.wall_time_s,
        "steps": len(rec.t),
        "control_hz": sc.timing.control_hz,
        "collisions": rec.collisions,
        "min_clearance_m": float(np.nanmin(clear)) if clear.size else math.inf,
        "barriers": barriers,
        **{
            f"{name}{kind}{suffix}": barriers[kind][key]
            for kind in ("d", "v", "omega")
            for name, key, suffix in (
                ("min_h_", "min", ""),
                ("h_", "below_zero_s", "_violation_s"),
                ("h_", "longest_below_zero_s", "_longest_violation_s"),
            )
        },
        "perceived_min_h_d": min(h_d) if h_d else None,
        "perceived_h_d_violation_s": float(np.count_nonzero(worst_h_d < 0.0) * dt),
        "max_speed_mps": fmax(speed),
        "max_omega_radps": fmax(omega),
        "speed_violation_s": _violation_time(speed[finite], follower.delta_v, dt),
        "omega_violation_s": _violation_time(omega[finite], follower.delta_omega, dt),
        "delta_p": follower.delta_p,
        "delta_v": follower.delta_v,
        "delta_omega": follower.delta_omega,
        "peak_force_n": max(peaks) if peaks else 0.0,
        "force_within_bound": within,
        "max_follower_force_tv_nps": max(
            (a["force_tv_nps"] for a in agents.values() if a["role"] == "follower"), default=0.0
        ),
        "saturation_s": max((a["saturation_s"] for a in agents.values()), default=0.0),
        **tracking,
        "qp_failures": sum(a["qp_failures"] for a in agents.values()),
        "backup_steps": sum(a["backup_steps"] for a in agents.values()),
        "rejected_commands": sum(a["rejected_commands"] for a in agents.values()),
        "lost_agents": [dict(x) for x in rec.lost_agents],
        "faults": dict(rec.faults),
        "agents": agents,
    }
    failures = safety_failures(m)
    m["barrier_safe"] = not failures
    m["collision_free"] = is_collision_free(m)
    m["safety_failures"] = failures
    return m


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def write_metrics(metrics: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(_json_safe(metrics), indent=2) + "\n")


def write_trajectory(rec: RunRecord, path: Path) -> None:
    """``t,x,y,theta,vx,vy,omega`` (load, ground truth), then ``Fx_<a>,Fy_<a>,Mz_<a>``."""
    names = list(rec.agents)
    header = ["t", "x", "y", "theta", "vx", "vy", "omega"]
    for n in names:
        header += [f"Fx_{n}", f"Fy_{n}", f"Mz_{n}"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for k, t in enumerate(rec.t):
            row = [repr(t), *(repr(v) for v in rec.states[k])]
            for n in names:
                row += [repr(v) for v in rec.agents[n].forces[k]]
            w.writerow(row)


def write_outputs(rec: RunRecord, out: Path, report: bool = True) -> dict[str, Any]:
    """Write trajectory.csv, (optionally) report.png and metrics.json into ``out``. Each file
    is written under a temporary name and renamed into place, so that none is ever seen half
    written; metrics.json comes last, so its presence means the outputs are complete."""
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(rec)
    _atomic(out / "trajectory.csv", lambda tmp: write_trajectory(rec, tmp))
    if report:
        from cotransport_sim.report import plot_report

        _atomic(out / "report.png", lambda tmp: plot_report(rec, tmp, metrics))
    _atomic(out / "metrics.json", lambda tmp: write_metrics(metrics, tmp))
    return metrics


def _atomic(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
