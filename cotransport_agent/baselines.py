"""Baseline followers that keep the no-communication rule (chosen by ``make_controller``).

``AssistFollower`` is the ``no_safety`` baseline: the communication-free follower of Force-ANTS
(Wang and Schwager 2016) that the paper's followers start from, the assist law (25)-(26) with
the allocation (24) and nothing else: no prediction, no barriers, no QP, no trust.
The centralized oracle breaks the rule and therefore lives in the harness
(``cotransport_sim.oracle``), never here.
"""

from __future__ import annotations

import time

import numpy as np

from cotransport_agent.allocation import allocate, wrench_of
from cotransport_agent.config import AgentConfig
from cotransport_agent.nominal import follower_force
from cotransport_agent.observation import Command, Observation
from cotransport_agent.prediction import rotate
from cotransport_msgs_py.types import Wrench


class AssistFollower:
    """Force-ANTS follower: u = allocation (24) of F_d = k_a v/|v| (25), M_d = 0 (26),
    regularised at v = 0 as in :func:`~cotransport_agent.nominal.follower_force`."""

    def __init__(self, config: AgentConfig) -> None:
        if config.role != "follower":
            raise ValueError("AssistFollower needs a follower config")
        self.config = config
        self.name = config.name
        self.g = config.follower
        self.a1 = np.asarray(config.attachments[0], dtype=float)
        self.a2 = np.asarray(config.attachments[1], dtype=float)

    def reset(self) -> None:
        """The assist law keeps no state between steps."""

    def step(self, obs: Observation) -> Command:
        """One period of (24)-(26) from the agent's own odometry."""
        t0 = time.perf_counter()
        s = obs.odom
        if not s.is_finite():
            return Command(
                np.zeros(4), Wrench(0.0, 0.0, 0.0, obs.stamp_ns), {"status": "invalid_observation"}
            )
        vel = np.array([s.vx, s.vy])
        r1, r2 = rotate(s.theta, self.a1), rotate(s.theta, self.a2)
        u = allocate(
            follower_force(vel, self.g.assist_force(self.config.load.mass), self.g.v_smoothing),
            0.0,
            r1,
            r2,
        )
        fx, fy, mz = wrench_of(u, r1, r2)
        diag = {
            "status": "ok",
            "h_v": float(self.g.delta_v**2 - vel @ vel),
            "h_omega": float(self.g.delta_omega**2 - s.omega * s.omega),
            "step_time_s": time.perf_counter() - t0,
        }
        return Command(u, Wrench(float(fx), float(fy), float(mz), obs.stamp_ns), diag)
