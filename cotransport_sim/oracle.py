"""The centralized oracle (``controller.kind: centralized_oracle``): what communication would buy.

It **breaks the no-communication rule on purpose** and so lives in the harness, never in
``cotransport_agent``; only the in-process runner builds it and the ROS launcher refuses it.
Each control step it computes every follower's input at once from:

- the true load state (the world's, no sensor noise);
- every agent's scans (the union, each placed with the true load pose), through the followers'
  own perception code (:class:`~cotransport_agent.perception.Perception`: clusters, tracks,
  nearest point per protected point), so it sees what the team's lasers see together;
- the exact wrench of every agent it does not command (the leader's actual command of this
  step), the only "others" term of the dynamics (32), hence no prediction and no trust.

The joint QP over U = [u_1; ...; u_N] in R^{4N} is (43) for the whole team:

    minimize    sum_i |u_i - u_nom,i|^2
    subject to  L_f h_v + L_G h_v U >= -alpha_v h_v                 (h_v, eq. 28)
                L_f h_omega + L_G h_omega U >= -alpha_omega h_omega (h_omega, eq. 29)
                L_f^2 h_d + L_G L_f h_d U >= -K eta   (27), every detected and protected point
                |F_i,c| <= max_point_force_n          each follower's octagon, when set

with G = [g_1 ... g_N] (41), u_nom,i the assist law (25)-(26) on the true velocity, K by the
followers' pole placement (44) at a barrier's instantiation with h_ddot at the joint nominal
input. It is solved with a persistent OSQP problem; every solution is checked, and when the
exact QP is infeasible or unsolved a slack-relaxed QP is solved exactly (as in
:mod:`cotransport_agent.qp`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

import numpy as np

from cotransport_agent.allocation import allocate, wrench_of
from cotransport_agent.barrier import Barrier, distance_barriers, omega_barrier, velocity_barrier
from cotransport_agent.config import AgentConfig, FollowerGains
from cotransport_agent.ecbf import EcbfGains, constraint_rows
from cotransport_agent.nominal import follower_force
from cotransport_agent.observation import BarrierReport, Command
from cotransport_agent.perception import Perception
from cotransport_agent.prediction import PredictiveDynamics, f_vector, g_matrix, state_vector
from cotransport_agent.qp import (
    N_U,
    QPResult,
    SafetyQP,
)
from cotransport_msgs_py.types import LoadState, Scan, Wrench
from cotransport_msgs_py.wire import period_ns
from cotransport_sim.scenario import Scenario
from cotransport_sim.world import SensorReading

HOLD_MARGIN = 1.01
"""Over-estimate of the hold term dt |a|^2 (it moves a little between iterations)."""
HOLD_ITERATIONS = 4


class CentralizedOracle:
    """Every follower's command from one joint QP over the truth (see the module docstring).

    Barrier gains (delta, alpha, c1, c2, pole rule), perception and QP settings are the
    scenario's ``controller.follower`` section; each follower's nominal gains (k_a,
    v_smoothing) and force bound are its own config's."""

    def __init__(self, scenario: Scenario, exact_hold: bool = True) -> None:
        configs = scenario.agent_configs()
        self.exact_hold = exact_hold
        self.dt = period_ns(scenario.timing.control_hz) * 1e-9
        self.followers: dict[str, AgentConfig] = {
            n: c for n, c in configs.items() if c.role == "follower"
        }
        self.g: FollowerGains = scenario.controller.follower
        self.mass = float(scenario.load.mass)
        self.inertia = float(scenario.load.moment())
        self.protected = np.asarray(scenario.load.protected(), dtype=float)
        self.points = [
            (np.asarray(c.attachments[0], float), np.asarray(c.attachments[1], float))
            for c in self.followers.values()
        ]
        any_follower = next(iter(self.followers.values()))
        self.perception = Perception(
            self.g.perception, self.protected, any_follower.load.outline, self.dt
        )
        self.qp = SafetyQP(
            self.g.qp, [c.follower.max_point_force_n for c in self.followers.values()]
        )
        self.reset()

    def reset(self) -> None:
        """Forget tracks and barrier gains (a new run)."""
        self.perception.reset()
        self.gains: dict[str, EcbfGains] = {}

    def _dynamics(
        self, z: np.ndarray, theta: float, others: np.ndarray
    ) -> list[PredictiveDynamics]:
        """Follower i's control-affine model (31)-(41) with the exact others' wrench."""
        f = f_vector(z, others, self.mass, self.inertia)
        out = []
        for a1, a2 in self.points:
            g, r1, r2 = g_matrix(theta, a1, a2, self.mass, self.inertia)
            out.append(PredictiveDynamics(z, f, g, others, r1, r2, self.mass, self.inertia))
        return out

    def barriers(
        self, pds: list[PredictiveDynamics], state: LoadState, scans: Sequence[Scan]
    ) -> list[Barrier]:
        """h_v (28), h_omega (29) and h_d (27) rows with L_G over the joint input (4N)."""
        per = [
            [velocity_barrier(pd, self.g.delta_v), omega_barrier(pd, self.g.delta_omega)]
            for pd in pds
        ]
        ops = self.perception.points(state, tuple(scans))
        if len(ops):
            keys = [
                f"d/{t}/{k}" for t, k in zip(ops.track.tolist(), ops.point.tolist(), strict=True)
            ]
            for row, pd in zip(per, pds, strict=True):
                row += distance_barriers(
                    pd,
                    ops.body,
                    ops.position,
                    self.g.delta_p + self.g.robust.obstacle_margin_m,
                    keys,
                    ops.velocity,
                    ops.obstacle_tangent,
                    ops.body_tangent,
                )
        joint = [
            Barrier(
                b.key, b.kind, b.degree, b.h, b.lf, np.concatenate([r[j].lg for r in per]), b.lf2
            )
            for j, b in enumerate(per[0])
        ]
        room = self.g.qp.max_constraints - 2
        if len(joint) - 2 > room:
            joint = joint[:2] + sorted(joint[2:], key=lambda b: b.h)[:room]
        return joint

    def rows(self, barriers: list[Barrier], u_nom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A u >= b of the joint QP; ECBF gains of a new h_d by pole placement (44)."""
        a, b, _ = constraint_rows(barriers, self.gains, self.g, u_nom)
        return a, b

    def hold_terms(
        self, u: np.ndarray, rest: np.ndarray, pds: list[PredictiveDynamics]
    ) -> np.ndarray:
        """dt |a|^2 and dt alpha^2 of input u: under a wrench held for one period dt,
        (h[k+1] - h[k]) / dt = h_dot - dt |a|^2 for h_v (28) and likewise for h_omega (29)."""
        w = rest + sum(
            wrench_of(u[N_U * i : N_U * (i + 1)], pd.r1, pd.r2) for i, pd in enumerate(pds)
        )
        acc, ang = w[:2] / self.mass, w[2] / self.inertia
        return self.dt * np.array([float(acc @ acc), float(ang * ang)])

    def solve(
        self,
        u_nom: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        kinds: list[str],
        rest: np.ndarray,
        pds: list[PredictiveDynamics],
    ) -> tuple[QPResult, int]:
        """The joint QP; with ``exact_hold`` the h_v, h_omega rows (first two) then demand the
        sampled condition h[k+1] >= (1 - alpha dt) h[k] exactly: their right-hand side gets
        the hold term of the previous solution, until the solution meets it (fixed point)."""
        res = self.qp.solve(u_nom, a, b, kinds)
        done = 0
        while self.exact_hold and done < HOLD_ITERATIONS and res.status in ("nominal", "optimal"):
            extra = self.hold_terms(res.u, rest, pds)
            if np.all(a[:2] @ res.u - b[:2] >= extra):
                break
            tight = b.copy()
            tight[:2] += HOLD_MARGIN * extra
            res = self.qp.solve(u_nom, a, tight, kinds)
            done += 1
        return res, done

    def step(
        self,
        state: LoadState,
        stamp_ns: int,
        readings: Mapping[str, SensorReading],
        others: Mapping[str, Wrench],
    ) -> dict[str, Command]:
        """Every follower's command at ``stamp_ns`` from the true ``state``, all agents'
        ``readings`` (their scans) and the exact wrenches ``others`` of the remaining agents."""
        t0 = time.perf_counter()
        if not state.is_finite():
            return {
                n: Command(
                    np.zeros(N_U), Wrench(0.0, 0.0, 0.0, stamp_ns), {"status": "invalid_truth"}
                )
                for n in self.followers
            }
        rest = np.zeros(3)
        for w in others.values():
            rest = rest + w.as_array()
        z = state_vector(state)
        pds = self._dynamics(z, state.theta, rest)
        vel = np.array([state.vx, state.vy])
        u_nom = np.concatenate(
            [
                allocate(
                    follower_force(
                        vel, c.follower.assist_force(c.load.mass), c.follower.v_smoothing
                    ),
                    0.0,
                    pd.r1,
                    pd.r2,
                )
                for c, pd in zip(self.followers.values(), pds, strict=True)
            ]
        )
        scans = [s for r in readings.values() for s in r.scans]
        barriers = self.barriers(pds, state, scans)
        a, b = self.rows(barriers, u_nom)
        res, hold_iterations = self.solve(u_nom, a, b, [bar.kind for bar in barriers], rest, pds)
        wrenches = [
            wrench_of(res.u[N_U * i : N_U * (i + 1)], pd.r1, pd.r2) for i, pd in enumerate(pds)
        ]
        total = rest + np.sum(wrenches, axis=0)
        d_values = [bar.h for bar in barriers if bar.kind == "d"]
        reports = [BarrierReport(bar.key, bar.kind, bar.h, 1.0) for bar in barriers]
        common = {
            "status": "ok",
            "qp_status": res.status,
            "safe": res.safe,
            "qp_solve_time_s": res.solve_time_s,
            "qp_iterations": res.iterations,
            "hold_iterations": hold_iterations,
            "step_time_s": time.perf_counter() - t0,
            "psi": 1.0,
            "h_v": barriers[0].h,
            "h_omega": barriers[1].h,
            "h_d_min": min(d_values) if d_values else math.inf,
            "n_constraints": len(barriers),
        }
        out = {}
        for i, name in enumerate(self.followers):
            fx, fy, mz = wrenches[i]
            diag = {
                **common,
                "others": [float(v) for v in total - wrenches[i]],
                "barriers": list(reports),
            }
            u = res.u[N_U * i : N_U * (i + 1)].copy()
            out[name] = Command(u, Wrench(float(fx), float(fy), float(mz), stamp_ns), diag)
        return out
