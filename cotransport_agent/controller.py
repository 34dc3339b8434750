"""Per-agent controllers: ``step(observation) -> command`` once per control period.

The leader blindly tracks its trajectory (section IV-A). A follower pushes along the load's
motion (25)-(26) and keeps the load safe: zeroth-order prediction of the team (IV-C), barriers
(IV-B) with ECBF gains placed at instantiation (44), the QP (43) and dynamic trust (IV-E).
A controller knows only its :class:`~cotransport_agent.config.AgentConfig` and what it is given
in each :class:`~cotransport_agent.observation.Observation`.
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np

from cotransport_agent.allocation import allocate, wrench_of
from cotransport_agent.barrier import Barrier, distance_barriers, omega_barrier, velocity_barrier
from cotransport_agent.config import AgentConfig
from cotransport_agent.ecbf import EcbfGains, place_poles
from cotransport_agent.nominal import follower_force, heading_error, leader_force, leader_moment
from cotransport_agent.observation import BarrierReport, Command, Observation
from cotransport_agent.perception import Perception
from cotransport_agent.prediction import ZerothOrderPredictor, rotate
from cotransport_agent.qp import SafetyQP, octagon_rows
from cotransport_agent.trajectory import make_trajectory
from cotransport_agent.trust import TrustBank, apply_trust
from cotransport_msgs_py.types import Wrench


class Controller(Protocol):
    """What a drop-in controller implements."""

    name: str

    def reset(self) -> None: ...

    def step(self, observation: Observation) -> Command: ...


def _idle(obs: Observation, reason: str) -> Command:
    return Command(np.zeros(4), Wrench(0.0, 0.0, 0.0, obs.stamp_ns), {"status": reason})


class LeaderController:
    """Nominal leader: PD on position (20), heading law (21)-(23), least-norm allocation (24)."""

    def __init__(self, config: AgentConfig) -> None:
        if config.role != "leader" or config.leader.trajectory is None:
            raise ValueError("LeaderController needs a leader config with a trajectory")
        self.config = config
        self.name = config.name
        self.gains = config.leader
        self.trajectory = make_trajectory(config.leader.trajectory)
        self.a1 = np.asarray(config.attachments[0], dtype=float)
        self.a2 = np.asarray(config.attachments[1], dtype=float)

    def reset(self) -> None:
        """The leader keeps no state between steps."""

    def step(self, obs: Observation) -> Command:
        s = obs.odom
        if not s.is_finite():
            return _idle(obs, "invalid_observation")
        p_d, v_d = self.trajectory(obs.t)
        pos, vel = np.array([s.x, s.y]), np.array([s.vx, s.vy])
        force = leader_force(pos, vel, p_d, v_d, self.gains)
        r1, r2 = rotate(s.theta, self.a1), rotate(s.theta, self.a2)
        beta = heading_error(0.5 * (r1 + r2), p_d, v_d, self.gains.heading_sign_from)
        moment = leader_moment(beta, s.omega, self.gains)
        u = allocate(force, moment, r1, r2)
        fx, fy, mz = wrench_of(u, r1, r2)
        diag = {
            "status": "ok",
            "p_d": [float(p_d[0]), float(p_d[1])],
            "tracking_error_m": float(np.hypot(*(pos - p_d))),
            "heading_error_rad": beta,
        }
        return Command(u, Wrench(float(fx), float(fy), float(mz), obs.stamp_ns), diag)


class FollowerController:
    """Safe follower: nominal assist (25)-(26) filtered by the predictive ECBF-QP (43) and
    scaled by dynamic trust (49)."""

    def __init__(self, config: AgentConfig) -> None:
        if config.role != "follower":
            raise ValueError("FollowerController needs a follower config")
        self.config = config
        self.name = config.name
        self.g = config.follower
        self.dt = 1.0 / config.control_hz
        self.a1 = np.asarray(config.attachments[0], dtype=float)
        self.a2 = np.asarray(config.attachments[1], dtype=float)
        load = config.load
        self.protected = np.asarray(load.protected_points, dtype=float)
        self.predictor = ZerothOrderPredictor(self.a1, self.a2, load.mass, load.inertia)
        self.perception = Perception(self.g.perception, self.protected)
        self.qp = SafetyQP(self.g.qp, self.g.max_point_force_n)
        limit = self.g.max_point_force_n
        self._octagon = octagon_rows(limit) if limit is not None else None
        self.trust = TrustBank(self.g.trust, config.team_size)
        self.reset()

    def reset(self) -> None:
        self.predictor.reset()
        self.perception.reset()
        self.trust.reset()
        self.gains: dict[str, EcbfGains] = {}

    def _barriers(self, obs: Observation, pd) -> list[Barrier]:
        out = [velocity_barrier(pd, self.g.delta_v), omega_barrier(pd, self.g.delta_omega)]
        ops = self.perception.update(obs.odom, obs.scans)
        if ops:
            out += distance_barriers(
                pd,
                self.protected[[op.point for op in ops]],
                np.array([op.position for op in ops]),
                self.g.delta_p,
                [f"d/{op.track}/{op.point}" for op in ops],
            )
        room = self.g.qp.max_constraints - 2
        if len(out) - 2 > room:
            out = out[:2] + sorted(out[2:], key=lambda b: b.h)[:room]
        return out

    def _rows(self, barriers: list[Barrier], u_nom: np.ndarray):
        """Constraint rows A u >= b of (43); ECBF gains for new h_d by (44)."""
        live = {b.key for b in barriers}
        self.gains = {k: v for k, v in self.gains.items() if k in live}
        a = np.empty((len(barriers), 4))
        b = np.empty(len(barriers))
        for i, bar in enumerate(barriers):
            a[i] = bar.lg
            if bar.kind == "d":
                gains = self.gains.get(bar.key)
                if gains is None:
                    gains = place_poles(
                        bar.h,
                        bar.lf,
                        bar.top_derivative(u_nom),
                        self.g.c1,
                        self.g.c2,
                        self.g.pole_limit,
                        self.g.pole_rule,
                    )
                    self.gains[bar.key] = gains
                b[i] = gains.bound(bar.h, bar.lf) - bar.lf2
            else:
                alpha = self.g.alpha_v if bar.kind == "v" else self.g.alpha_omega
                b[i] = -alpha * bar.h - bar.lf
        return a, b

    def _limit(self, u: np.ndarray) -> np.ndarray:
        """Scale each attachment force into the octagon of the QP bounds (after 1/psi)."""
        if self._octagon is None:
            return u
        c_mat, c = self._octagon
        out = u.copy()
        for p in (0, 1):
            rows = c_mat[4 * p : 4 * p + 4]
            worst = float(np.max(np.abs(rows @ u) / c[:4]))
            if worst > 1.0:
                out[[p, 2 + p]] /= worst
        return out

    def step(self, obs: Observation) -> Command:
        t0 = time.perf_counter()
        s = obs.odom
        if not s.is_finite():
            return _idle(obs, "invalid_observation")
        pd = self.predictor.update(obs.stamp_ns, s, obs.previous)
        vel = np.array([s.vx, s.vy])
        u_nom = allocate(follower_force(vel, self.g.k_a, self.g.v_smoothing), 0.0, pd.r1, pd.r2)
        barriers = self._barriers(obs, pd)
        a, b = self._rows(barriers, u_nom)
        engaged = a @ u_nom < b
        psi, per_barrier = self.trust.aggregate(barriers, engaged)
        res = self.qp.solve(u_nom, a, b, [bar.kind for bar in barriers])
        u = self._limit(apply_trust(res.u, u_nom, psi, self.g.trust.apply_to))
        u_pred = res.u if self.g.trust.predict_with == "qp_solution" else u
        self.trust.predict(barriers, u_pred, self.dt)
        fx, fy, mz = wrench_of(u, pd.r1, pd.r2)
        d_values = [bar.h for bar in barriers if bar.kind == "d"]
        diag = {
            "status": "ok",
            "qp_status": res.status,
            "safe": res.safe,
            "qp_solve_time_s": res.solve_time_s,
            "qp_iterations": res.iterations,
            "step_time_s": time.perf_counter() - t0,
            "psi": psi,
            "h_v": barriers[0].h,
            "h_omega": barriers[1].h,
            "h_d_min": min(d_values) if d_values else math.inf,
            "n_constraints": len(barriers),
            "others": [float(v) for v in pd.others],
            "barriers": [
                BarrierReport(bar.key, bar.kind, bar.h, per_barrier[bar.key]) for bar in barriers
            ],
        }
        return Command(u, Wrench(float(fx), float(fy), float(mz), obs.stamp_ns), diag)


def make_controller(config: AgentConfig) -> LeaderController | FollowerController:
    """The controller for an agent's role."""
    if config.role == "leader":
        return LeaderController(config)
    return FollowerController(config)
