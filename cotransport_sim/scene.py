"""What a viewer draws of one step, in the world frame (pure, no ROS): the load outline, every
agent at its attachment midpoint with the force it applies, each agent's laser hits and the
leader's desired path. The RViz markers (``/scene_markers``) are built from it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cotransport_agent.perception import scan_points
from cotransport_agent.trajectory import make_trajectory
from cotransport_sim.geometry import to_world
from cotransport_sim.world import SensorReading, World

PATH_STEP_S = 0.1
"""Sampling of the desired path."""
FORCE_SCALE_M_PER_N = 0.02
"""Length of a drawn force arrow per newton (RViz and the live view)."""


@dataclass(frozen=True, slots=True)
class AgentView:
    name: str
    role: str
    position: np.ndarray
    """The attachment midpoint, world frame (m)."""
    force: np.ndarray
    """The force it applied during the last control period, world frame (N)."""
    force_tip: np.ndarray
    """Where its force arrow ends: ``position + FORCE_SCALE_M_PER_N * force`` (m)."""


@dataclass(frozen=True, slots=True)
class SceneView:
    load: np.ndarray
    """The load outline, world frame, (N, 2) (m)."""
    agents: tuple[AgentView, ...]
    hits: dict[str, np.ndarray]
    """Each agent's laser hits of this step, placed with the pose it senses, (K, 2) (m)."""
    desired: np.ndarray
    """The leader's desired path over the run, (M, 2) (m); empty without a trajectory."""


def desired_path(scenario, duration_s: float) -> np.ndarray:
    """The leader's trajectory sampled every :data:`PATH_STEP_S` over ``duration_s`` (empty for
    a leader driven over cmd_vel)."""
    for cfg in scenario.agent_configs().values():
        lead = cfg.leader
        if (
            cfg.role == "leader"
            and lead is not None
            and lead.trajectory is not None
            and not cfg.takes_cmd_vel  # a cmd_vel leader ignores its trajectory
        ):
            traj = make_trajectory(lead.trajectory)
            times = np.arange(0.0, duration_s + 0.5 * PATH_STEP_S, PATH_STEP_S)
            return np.array([traj(float(t))[0] for t in times], dtype=float).reshape(-1, 2)
    return np.zeros((0, 2))


class SceneBuilder:
    """Builds the :class:`SceneView` of a world's current step."""

    def __init__(self, scenario, duration_s: float) -> None:
        self.names = scenario.agent_names()
        self.roles = [a.role for a in scenario.agents]
        self.midpoints = [a.midpoint for a in scenario.agents]
        self.desired = desired_path(scenario, duration_s)

    def view(self, world: World, readings: dict[str, SensorReading]) -> SceneView:
        s = world.state()
        pose = (s.x, s.y, s.theta)
        mids = to_world(pose, np.array(self.midpoints).reshape(-1, 2))
        applied = world.applied()
        agents = []
        for i, (name, role) in enumerate(zip(self.names, self.roles, strict=True)):
            w = applied.get(name)
            force = np.array([w.fx, w.fy]) if w is not None else np.zeros(2)
            agents.append(
                AgentView(name, role, mids[i], force, mids[i] + FORCE_SCALE_M_PER_N * force)
            )
        hits = {}
        for name, r in readings.items():
            sensed = (r.odom.x, r.odom.y, r.odom.theta)
            parts = [scan_points(scan, sensed) for scan in r.scans]
            hits[name] = np.concatenate(parts) if parts else np.zeros((0, 2))
        return SceneView(world.load_outline(), tuple(agents), hits, self.desired)
