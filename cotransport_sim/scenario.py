"""Scenario configuration: load a YAML file, validate every field, derive each agent's knowledge.

A bad value raises :class:`ConfigError` naming its key path and the rule it broke; command-line
tools turn that into ``config error: <key.path>: <rule>`` on stderr and exit code 2.
"""

from __future__ import annotations

import copy
import itertools
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn

import numpy as np
import pymunk
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cotransport_agent.config import (
    AgentConfig,
    FiniteFloat,
    FollowerGains,
    LaserSpec,
    LeaderGains,
    LoadModel,
    NonNegFloat,
    PositiveFloat,
)
from cotransport_sim.share import data_dir
from cotransport_sim.team import LaserView, Outline, plan_team, uncovered

CONFIG_DIR = data_dir("config")
"""The scenarios: ``share/cotransport/config`` of a ROS install, else the checkout's ``config/``."""
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"
_TAGS = {
    "circle",
    "waypoints",
    "segment",
    "polygon",
    "rectangle",
    "constant_velocity",
    "path",
    "crossing",
}

Point = tuple[FiniteFloat, FiniteFloat]


class ConfigError(ValueError):
    """A configuration value broke a rule; ``str()`` is ``<key.path>: <rule>``."""

    def __init__(self, path: str, rule: str) -> None:
        super().__init__(f"{path}: {rule}" if path else rule)
        self.path = path
        self.rule = rule


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class Timing(Strict):
    control_hz: PositiveFloat = 100.0
    """Control rate: every agent's wrench is held for one period."""
    physics_hz: PositiveFloat = 1000.0
    """Physics substep rate, a whole multiple of ``control_hz``."""
    duration_s: PositiveFloat = 30.0
    """Simulated time of a run."""

    @model_validator(mode="after")
    def _substeps(self):
        ratio = self.physics_hz / self.control_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("physics_hz must be a whole multiple of control_hz")
        return self

    @property
    def substeps(self) -> int:
        return round(self.physics_hz / self.control_hz)


class OdomNoise(Strict):
    """Gaussian noise on the load state each agent senses (its own draw)."""

    position_std: NonNegFloat = 0.0
    """Std of the sensed load position [m]."""
    yaw_std: NonNegFloat = 0.0
    """Std of the sensed load yaw [rad]."""
    velocity_std: NonNegFloat = 0.0
    """Std of the sensed load velocity [m/s]."""
    omega_std: NonNegFloat = 0.0
    """Std of the sensed load angular velocity [rad/s]."""
    covariance_floor: PositiveFloat = 1.0e-6
    """Least variance on every diagonal entry of the published odometry's pose and twist
    covariances (each std squared, at least this; the planar z, roll and pitch this): an
    estimator (robot_localization) cannot fuse a zero covariance [m^2, rad^2, (m/s)^2,
    (rad/s)^2]."""


class Noise(Strict):
    odom: OdomNoise = OdomNoise()
    laser_range_std: NonNegFloat = 0.0
    """Gaussian noise on every laser range, unless the laser sets its own ``noise_std`` [m]."""


NOISE_LEVELS: dict[str, dict[str, float]] = {
    "L0": {},
    "L1": {
        "noise.odom.position_std": 0.005,
        "noise.odom.yaw_std": 0.0025,
        "noise.odom.velocity_std": 0.01,
        "noise.odom.omega_std": 0.01,
        "noise.laser_range_std": 0.01,
    },
    "L2": {
        "noise.odom.position_std": 0.01,
        "noise.odom.yaw_std": 0.005,
        "noise.odom.velocity_std": 0.02,
        "noise.odom.omega_std": 0.02,
        "noise.laser_range_std": 0.02,
    },
    "L3": {
        "noise.odom.position_std": 0.02,
        "noise.odom.yaw_std": 0.01,
        "noise.odom.velocity_std": 0.03,
        "noise.odom.omega_std": 0.03,
        "noise.laser_range_std": 0.03,
    },
}
"""The noise levels of docs/robustness.md, as overrides of :func:`load_scenario` (L0: the
scene's own noise). Read them, do not change them: sweeps and tests share them."""


def _check_polyline(points: list[tuple[float, float]], closed: bool) -> None:
    n = len(points)
    for a in range(n if closed else n - 1):
        (x0, y0), (x1, y1) = points[a], points[(a + 1) % n]
        if math.hypot(x1 - x0, y1 - y0) < 1e-9:
            raise ValueError("consecutive points coincide")


def _check_convex_ccw(points: list[tuple[float, float]]) -> None:
    n = len(points)
    for a in range(n):
        (x0, y0), (x1, y1), (x2, y2) = points[a], points[(a + 1) % n], points[(a + 2) % n]
        if (x1 - x0) * (y2 - y1) - (y1 - y0) * (x2 - x1) <= 0:
            raise ValueError("polygon must be convex with counter-clockwise vertices")


def _centroid(points: list[tuple[float, float]]) -> tuple[float, float]:
    """Area centroid of a simple polygon."""
    a = cx = cy = 0.0
    for (x0, y0), (x1, y1) in zip(points, points[1:] + points[:1], strict=True):
        c = x0 * y1 - x1 * y0
        a += c
        cx += (x0 + x1) * c
        cy += (y0 + y1) * c
    return cx / (3.0 * a), cy / (3.0 * a)


class SegmentShape(Strict):
    """A thin wall between two points."""

    type: Literal["segment"]
    points: Annotated[list[Point], Field(min_length=2, max_length=2)]
    """The two end points (world frame; a moving obstacle's own frame) [m]."""

    @field_validator("points")
    @classmethod
    def _len(cls, v):
        _check_polyline(v, closed=False)
        return v


class PolygonShape(Strict):
    """A closed polygon (any simple polygon; its edges are the obstacle)."""

    type: Literal["polygon"]
    points: Annotated[list[Point], Field(min_length=3)]
    """Vertices (world frame; a moving obstacle's own frame) [m]."""

    @field_validator("points")
    @classmethod
    def _edges(cls, v):
        _check_polyline(v, closed=True)
        return v


ObstacleShapeSpec = Annotated[SegmentShape | PolygonShape, Field(discriminator="type")]


class ConstantVelocity(Strict):
    type: Literal["constant_velocity"]
    velocity: Point
    """Velocity of the obstacle's origin [m/s]."""


class CrossingMotion(Strict):
    """Constant velocity at ``speed`` along ``heading_deg`` (from the world's +x axis,
    counter-clockwise), through the point ``through`` at time ``at_s``: an encounter fixed in
    place and time, whatever the speed (the moving-obstacle sweeps vary speed and heading)."""

    type: Literal["crossing"]
    through: Point
    """A point on the obstacle origin's line of travel [m]."""
    at_s: NonNegFloat
    """When the origin passes ``through`` [s]."""
    heading_deg: FiniteFloat
    """Direction of travel, from +x counter-clockwise [deg]."""
    speed: NonNegFloat
    """Speed [m/s]."""

    def velocity(self) -> tuple[float, float]:
        a = math.radians(self.heading_deg)
        return (self.speed * math.cos(a), self.speed * math.sin(a))

    def start(self) -> tuple[float, float]:
        """Where the origin is at t = 0."""
        vx, vy = self.velocity()
        return (self.through[0] - vx * self.at_s, self.through[1] - vy * self.at_s)


class PathMotion(Strict):
    """Move through ``points`` at ``speed``: ``loop`` back to the first or ``back_and_forth``."""

    type: Literal["path"]
    points: Annotated[list[Point], Field(min_length=1)]
    """Points the origin moves through, after ``start`` if given [m]."""
    speed: PositiveFloat
    """Speed along the path [m/s]."""
    mode: Literal["loop", "back_and_forth"] = "back_and_forth"
    """After the last point: ``loop`` goes on to the first, ``back_and_forth`` retraces the
    path."""


Motion = Annotated[ConstantVelocity | PathMotion | CrossingMotion, Field(discriminator="type")]


class MovingObstacle(Strict):
    """A kinematic obstacle: ``shape`` in its own frame, whose origin starts at ``start``
    (or the first path point), waits ``delay_s``, then follows ``motion``."""

    shape: ObstacleShapeSpec
    start: Point | None = None
    """Initial position of the obstacle's origin; ``None``: the first path point [m]."""
    motion: Motion
    delay_s: NonNegFloat = 0.0
    """Time the obstacle stays at its start before it moves [s]."""

    @model_validator(mode="after")
    def _start(self):
        if self.start is None and isinstance(self.motion, ConstantVelocity):
            raise ValueError("a constant_velocity obstacle needs start")
        if isinstance(self.motion, CrossingMotion) and (
            self.start is not None or self.delay_s != 0.0
        ):
            raise ValueError("a crossing obstacle takes neither start nor delay_s")
        if isinstance(self.motion, PathMotion):
            pts = ([self.start] if self.start is not None else []) + list(self.motion.points)
            if len(pts) < 2:
                raise ValueError("a path needs two points (start and one more, or two)")
            _check_polyline(pts, closed=False)
        return self


class Bounds(Strict):
    x_min: FiniteFloat = -10.0
    """World extent [m]."""
    x_max: FiniteFloat = 10.0
    """World extent [m]."""
    y_min: FiniteFloat = -10.0
    """World extent [m]."""
    y_max: FiniteFloat = 10.0
    """World extent [m]."""
    walls: bool = False
    """Add the boundary as four static wall segments."""

    @model_validator(mode="after")
    def _order(self):
        if self.x_min >= self.x_max or self.y_min >= self.y_max:
            raise ValueError("need x_min < x_max and y_min < y_max")
        return self


class World(Strict):
    bounds: Bounds = Bounds()
    obstacles: list[ObstacleShapeSpec] = Field(default_factory=list)
    """Static obstacles."""
    moving_obstacles: list[MovingObstacle] = Field(default_factory=list)


class RectangleLoad(Strict):
    type: Literal["rectangle"]
    width: PositiveFloat
    """Extent along the load's x axis [m]."""
    height: PositiveFloat
    """Extent along the load's y axis [m]."""


class PolygonLoad(Strict):
    type: Literal["polygon"]
    points: Annotated[list[Point], Field(min_length=3)]
    """Vertices in the load frame (origin = COM), convex, counter-clockwise [m]."""

    @field_validator("points")
    @classmethod
    def _convex(cls, v):
        _check_polyline(v, closed=True)
        _check_convex_ccw(v)
        cx, cy = _centroid(v)
        size = max(math.hypot(x, y) for x, y in v)
        if math.hypot(cx, cy) > 1e-6 * size:
            raise ValueError(
                f"the load frame's origin is the COM: shift the points by ({-cx:.6g}, {-cy:.6g})"
            )
        return v


class InitialState(Strict):
    x: FiniteFloat = 0.0
    """Initial COM position in the world frame [m]."""
    y: FiniteFloat = 0.0
    """Initial COM position in the world frame [m]."""
    theta: FiniteFloat = 0.0
    """Initial yaw [rad]."""
    vx: FiniteFloat = 0.0
    """Initial COM velocity [m/s]."""
    vy: FiniteFloat = 0.0
    """Initial COM velocity [m/s]."""
    omega: FiniteFloat = 0.0
    """Initial angular velocity [rad/s]."""


class Load(Strict):
    shape: Annotated[RectangleLoad | PolygonLoad, Field(discriminator="type")]
    mass: PositiveFloat
    """Load mass [kg]."""
    inertia: PositiveFloat | None = None
    """About the COM; ``None`` computes it from the shape (uniform density) [kg m^2]."""
    protected_points: Annotated[list[Point], Field(min_length=1)] | None = None
    """Points of the load kept away from obstacles (h_d, eq. 27), in the load frame; default:
    the vertices [m]."""
    protected_spacing_m: PositiveFloat | None = None
    """With default protected points: also protect points along each edge, at most this far
    apart (corners alone leave an obstacle's tip free to touch the middle of an edge)."""
    initial: InitialState = InitialState()
    linear_damping: NonNegFloat = 0.0
    """Viscous damping rate: v_dot = F/m - c v. 0 = frictionless (the paper) [1/s]."""
    angular_damping: NonNegFloat = 0.0
    """Viscous damping rate of the rotation: omega_dot = M/I - c omega [1/s]."""
    friction: NonNegFloat = 0.0
    """Coulomb friction coefficient of load-obstacle contacts."""
    elasticity: Annotated[float, Field(ge=0, le=1)] = 0.0
    """Restitution of load-obstacle contacts (0: inelastic, 1: elastic)."""

    def vertices(self) -> list[tuple[float, float]]:
        if isinstance(self.shape, RectangleLoad):
            w, h = 0.5 * self.shape.width, 0.5 * self.shape.height
            return [(-w, -h), (w, -h), (w, h), (-w, h)]
        return [tuple(p) for p in self.shape.points]

    def moment(self) -> float:
        if self.inertia is not None:
            return self.inertia
        return float(pymunk.moment_for_poly(self.mass, self.vertices()))

    def protected(self) -> list[tuple[float, float]]:
        if self.protected_points is not None:
            return [tuple(p) for p in self.protected_points]
        verts = self.vertices()
        if self.protected_spacing_m is None:
            return verts
        out = []
        for a, b in zip(verts, verts[1:] + verts[:1], strict=True):
            n = max(1, math.ceil(math.dist(a, b) / self.protected_spacing_m))
            out += [(a[0] + (b[0] - a[0]) * j / n, a[1] + (b[1] - a[1]) * j / n) for j in range(n)]
        return out


class AgentSpec(Strict):
    name: str | None = None
    """Default: ``leader`` and ``follower_1`` ... ``follower_N`` in file order."""
    role: Literal["leader", "follower"]
    """``leader`` (at most one: tracks the trajectory blindly) or ``follower`` (assists and
    keeps the load safe)."""
    attachments: tuple[Point, Point]
    """r_{i,1}, r_{i,2} in the load frame (eqs. 6-8) [m]."""
    lasers: list[LaserSpec] = Field(default_factory=list)
    controller: dict[str, Any] = Field(default_factory=dict)
    """Overrides of ``controller.<role>`` for this agent only (deep-merged)."""

    @property
    def midpoint(self) -> np.ndarray:
        """Where the agent is drawn: the midpoint of its attachments, load frame [m]."""
        return 0.5 * (
            np.asarray(self.attachments[0], float) + np.asarray(self.attachments[1], float)
        )

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        from cotransport_msgs_py.topics import check_agent_name

        return None if v is None else check_agent_name(v)


ControllerKind = Literal["paper", "no_safety", "no_trust", "centralized_oracle"]

_KIND_FOLLOWER: dict[str, dict[str, Any]] = {
    "paper": {},
    "no_safety": {"safety_filter": False},
    "no_trust": {"trust": {"enabled": False}},
    "centralized_oracle": {},
}
"""What each kind sets in every follower's own config (it overrides the follower settings)."""


class ControllerSection(Strict):
    kind: ControllerKind = "paper"
    """``paper``: the method; ``no_safety``: followers run the assist law (25)-(26) only;
    ``no_trust``: psi = 1; ``centralized_oracle``: one QP over all followers with the truth
    (breaks the no-communication rule: in-process only, ``cotransport_sim.oracle``)."""
    leader: LeaderGains = LeaderGains()
    follower: FollowerGains = FollowerGains()


class SimOptions(Strict):
    load_occludes_lasers: bool = False
    """Whether the load's own outline blocks its agents' laser beams."""
    mode: Literal["lockstep", "realtime"] = "lockstep"
    """ROS runs: ``lockstep`` waits for every wrench each step; ``realtime`` steps on the
    clock with whatever wrench has arrived."""
    lockstep_timeout_s: PositiveFloat = 5.0
    """Lockstep: how long the simulator waits for a missing wrench before holding zero."""
    on_agent_lost: Literal["abort", "continue"] = "abort"
    """What a lost agent does to the run (its process exited, or it missed
    ``lost_after_missed_steps`` lockstep steps in a row): ``abort`` ends the run, ``continue``
    goes on with its wrench at zero; either way ``lost_agents`` in metrics.json says when."""
    lost_after_missed_steps: Annotated[int, Field(ge=1)] = 10
    """Lockstep: consecutive timed-out steps after which an agent is declared lost."""
    liveliness_lease_s: NonNegFloat = 1.5
    """ROS runs: the QoS liveliness lease (AUTOMATIC) of every agent's wrench publisher, which
    the simulator watches: an agent whose process is killed or stopped (SIGKILL, SIGSTOP, a
    crash) is lost within it (plus a 0.25 s poll) [s]; 0: no lease and no watch (a killed
    agent is then noticed when DDS drops its participant, about 20 s, or after
    ``lost_after_missed_steps``)."""
    cmd_vel_stamped: bool = True
    """ROS runs: a ``cmd_vel`` leader takes ``geometry_msgs/TwistStamped`` (Nav2's default in
    Jazzy); ``false``: ``geometry_msgs/Twist`` (teleop_twist_keyboard without ``stamped``)."""
    fast_free_flight: bool = True
    """Integrate a control period in closed form at once while no contact can begin in it
    (far from obstacles); ``false`` always takes the ``physics_hz`` substeps."""


class RunOptions(Strict):
    divergence_force_n: PositiveFloat = 1.0e5
    """An applied force (one agent's |F|) beyond this ends the run as ``diverged``."""
    divergence_speed_mps: PositiveFloat = 100.0
    """A load speed beyond this ends the run as ``diverged``."""
    stop_on_collision: bool = False
    """End the run at the first load-obstacle contact."""


class TeamLaser(Strict):
    """The laser of every generated follower; mount, field of view and beams come from the
    outline (``cotransport_sim.team``)."""

    min_fov_deg: Annotated[float, Field(gt=0, le=360)] = 180.0
    """Narrowest field of view; wider where the follower's share of the outline needs it."""
    fov_margin_deg: Annotated[float, Field(ge=0, le=90)] = 5.0
    """Added to the field of view the follower's share of the outline needs."""
    resolution_deg: Annotated[float, Field(ge=0.1, le=90)] = 2.5
    """Largest angle between beams: fov / resolution beams (+1 below 360 degrees)."""
    range_min: NonNegFloat = 0.05
    """Shortest range every generated laser reports [m]."""
    range_max: PositiveFloat = 4.0
    """Longest range every generated laser reports [m]."""
    noise_std: NonNegFloat | None = None
    """Gaussian range noise; ``None`` takes ``noise.laser_range_std`` [m]."""
    coverage_offset_m: PositiveFloat = 0.05
    """Every point this far outside the outline is within some follower laser's view and
    range."""

    @model_validator(mode="after")
    def _ranges(self):
        if self.range_min >= self.range_max:
            raise ValueError("range_min must be below range_max")
        if self.range_min > self.coverage_offset_m:
            raise ValueError(
                "range_min must not exceed coverage_offset_m (a laser could not see the outline "
                "next to it)"
            )
        return self


class TeamSpec(Strict):
    """A generated team, the alternative to an ``agents:`` list: a leader at the front (where
    the load's +x axis meets the outline) and followers spread evenly by arc length around the
    outline, starting half a spacing after the leader; names ``leader``, ``follower_1``..."""

    followers: Annotated[int, Field(ge=1, le=64)] = 3
    """Number of followers."""
    leader: bool = True
    """Whether the team has a leader (at the front)."""
    attachment_spread_m: PositiveFloat = 0.3
    """Distance along the outline between an agent's two attachment points; each point stays
    within a third of the arc to the nearest neighbour."""
    laser: TeamLaser = TeamLaser()


class LaserFailure(Strict):
    """From ``at_s`` on, laser ``laser`` of ``agent`` delivers empty scans (no beams)."""

    agent: str
    """Name of the agent whose laser fails."""
    laser: Annotated[int, Field(ge=0)] = 0
    """Index of the laser in that agent's ``lasers``."""
    at_s: NonNegFloat = 0.0
    """Time of the failure [s]."""


class OdomBias(Strict):
    """A constant error added to the odometry of ``agent`` (every agent when ``None``)."""

    agent: str | None = None
    """Name of the agent; ``None``: every agent."""
    position: tuple[FiniteFloat, FiniteFloat] = (0.0, 0.0)
    """Added to the sensed position [m]."""
    yaw: FiniteFloat = 0.0
    """Added to the sensed yaw [rad]."""
    velocity: tuple[FiniteFloat, FiniteFloat] = (0.0, 0.0)
    """Added to the sensed velocity [m/s]."""
    omega: FiniteFloat = 0.0
    """Added to the sensed angular velocity [rad/s]."""


class AgentFailure(Strict):
    """From ``at_s`` on, ``agent``'s commands are lost (``silent``: it applies zero) or
    ``frozen`` (its last command before ``at_s`` stays applied). Emulated where the simulator
    applies the wrenches, so the in-process and the ROS runs fail the same way."""

    agent: str
    """Name of the failing agent."""
    at_s: NonNegFloat = 0.0
    """Time of the failure [s]."""
    mode: Literal["silent", "frozen"] = "silent"
    """``silent``: zero from ``at_s`` on; ``frozen``: its last command before ``at_s`` held."""


class Faults(Strict):
    """Faults injected by the simulator (seeded; in-process and over ROS alike), each counted
    in metrics.json under ``faults``."""

    scan_dropout_probability: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.0
    """Each scan, independently: delivered empty (no beams) with this probability."""
    sensor_delay_steps: Annotated[int, Field(ge=0, le=100)] = 0
    """Every agent's readings are this many control steps old (stamped with the current step)."""
    laser_failures: list[LaserFailure] = []
    odom_bias: list[OdomBias] = []
    agent_failures: list[AgentFailure] = []

    @property
    def any(self) -> bool:
        return bool(
            self.scan_dropout_probability
            or self.sensor_delay_steps
            or self.laser_failures
            or self.odom_bias
            or self.agent_failures
        )


class Scenario(Strict):
    """A validated scenario: world, load, team, timing, noise, controllers."""

    name: str = "scenario"
    """Shown in the report and metrics.json."""
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0
    """Seed of every random draw (noise, faults)."""
    timing: Timing = Timing()
    world: World = World()
    load: Load
    agents: Annotated[list[AgentSpec], Field(min_length=1)]
    """The team, one entry per agent (or a generated ``team:``)."""
    noise: Noise = Noise()
    faults: Faults = Faults()
    controller: ControllerSection = ControllerSection()
    sim: SimOptions = SimOptions()
    run: RunOptions = RunOptions()

    @model_validator(mode="before")
    @classmethod
    def _generate_team(cls, data: Any) -> Any:
        return expand_team(data) if isinstance(data, dict) else data

    def check_team(self) -> None:
        """Team rules across agents (raised with the offending agent's key path)."""
        leaders = [i for i, a in enumerate(self.agents) if a.role == "leader"]
        if len(leaders) > 1:
            raise ConfigError(
                f"agents[{leaders[1]}].role", "at most one agent may have role leader"
            )
        seen: dict[str, int] = {}
        for i, name in enumerate(self.agent_names()):
            if name in seen:
                raise ConfigError(
                    f"agents[{i}].name",
                    f"agent names must be unique: {name!r} is agents[{seen[name]}] already",
                )
            seen[name] = i
        for i, a in enumerate(self.agents):
            for key, value in a.controller.items():
                if key not in ("leader", "follower"):
                    raise ConfigError(
                        f"agents[{i}].controller.{key}", "must be 'leader' or 'follower'"
                    )
                if not isinstance(value, Mapping):
                    raise ConfigError(f"agents[{i}].controller.{key}", "must be a mapping")
                if key != a.role:
                    raise ConfigError(
                        f"agents[{i}].controller.{key}", f"a {a.role} takes only {a.role} settings"
                    )

    def check_faults(self) -> None:
        """Faults name agents and lasers that exist."""
        names = self.agent_names()
        f = self.faults
        for key, items in (
            ("laser_failures", f.laser_failures),
            ("odom_bias", f.odom_bias),
            ("agent_failures", f.agent_failures),
        ):
            for i, item in enumerate(items):
                if item.agent is not None and item.agent not in names:
                    raise ConfigError(
                        f"faults.{key}[{i}].agent", f"no agent {item.agent!r} (agents: {names})"
                    )
        for i, lf in enumerate(f.laser_failures):
            lasers = len(self.agents[names.index(lf.agent)].lasers)
            if lf.laser >= lasers:
                raise ConfigError(
                    f"faults.laser_failures[{i}].laser", f"{lf.agent} has {lasers} laser(s)"
                )

    def agent_names(self) -> list[str]:
        names, k = [], 0
        for a in self.agents:
            if a.name is not None:
                names.append(a.name)
            elif a.role == "leader":
                names.append("leader")
            else:
                k += 1
                names.append(f"follower_{k}")
        return names

    def load_model(self) -> LoadModel:
        return LoadModel(
            mass=self.load.mass,
            inertia=self.load.moment(),
            protected_points=self.load.protected(),
            outline=self.load.vertices(),
        )

    def check_estimators(self) -> None:
        """Every agent's config builds (``agents[i]...`` errors), and every follower's
        disturbance observer has a random-walk scale that keeps the worst-case team loop
        stable (``controller.follower.estimator``: a clear error, not a silently frozen
        observer)."""
        from cotransport_agent.estimation import UnstableTeamLoop, make_estimator

        for cfg in self.agent_configs().values():
            if cfg.role != "follower" or not cfg.follower.safety_filter:
                continue
            trust = cfg.follower.trust
            try:
                make_estimator(
                    cfg.follower.estimator,
                    cfg.load.mass,
                    cfg.load.inertia,
                    cfg.control_hz,
                    reacting_others=max(0, cfg.team_size - 2),
                    psi_min=trust.psi_min if trust.enabled else 1.0,
                )
            except UnstableTeamLoop as e:
                raise ConfigError("controller.follower.estimator", str(e)) from None

    def authority_warnings(self) -> list[str]:
        """Where the followers' summed actuator bound cannot overpower the leader's (section
        V: with bounded inputs no follower law can then keep h >= 0 against a leader pushing
        into an obstacle): one line each, for the loaders to print."""
        from cotransport_agent.allocation import wrench_limits

        leader, followers = None, []
        for cfg in self.agent_configs().values():
            gains = cfg.leader if cfg.role == "leader" else cfg.follower
            lim = wrench_limits(cfg.attachments, gains.max_point_force_n)
            if cfg.role == "leader":
                leader = lim
            elif cfg.follower.safety_filter:
                followers.append(lim)
        if leader is None or any(f is None for f in followers):
            return []
        total_f = sum(f[0] for f in followers)
        total_m = sum(f[1] for f in followers)
        out = []
        if total_f <= leader[0]:
            out.append(
                f"the followers' summed force bound {total_f:g} N cannot overpower the "
                f"leader's {leader[0]:g} N: no follower law can keep h_d >= 0 against a leader "
                "pushing into an obstacle (controller.*.max_point_force_n)"
            )
        if total_m <= leader[1]:
            out.append(
                f"the followers' summed moment bound {total_m:g} N m cannot overpower the "
                f"leader's {leader[1]:g} N m (controller.*.max_point_force_n)"
            )
        return out

    def agent_configs(self) -> dict[str, AgentConfig]:
        """Each agent's own knowledge (validated; errors name ``agents[i]...``)."""
        return {name: _agent_config(self, i, name) for i, name in enumerate(self.agent_names())}


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` merged onto ``base``, mapping by mapping. A tagged section (one with a ``type``)
    whose type differs from the base's replaces it instead: its fields belong to another
    shape, trajectory or motion."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        old = out.get(k)
        retyped = (
            isinstance(old, dict)
            and isinstance(v, Mapping)
            and v.get("type", old.get("type")) != old.get("type")
        )
        if isinstance(v, Mapping) and isinstance(old, dict) and not retyped:
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _agent_config(sc: Scenario, index: int, name: str) -> AgentConfig:
    spec = sc.agents[index]
    raw: dict[str, Any] = {
        "name": name,
        "role": spec.role,
        "team_size": len(sc.agents),
        "control_hz": sc.timing.control_hz,
        "attachments": spec.attachments,
        "lasers": [las.model_dump() for las in spec.lasers],
        "load": sc.load_model().model_dump(),
    }
    # an agent gets its own role's section only: a follower never learns the leader's plan
    section = sc.controller.leader if spec.role == "leader" else sc.controller.follower
    raw[spec.role] = _deep_merge(
        section.model_dump(exclude_none=True), spec.controller.get(spec.role, {})
    )
    if spec.role == "follower":
        raw["follower"] = _deep_merge(raw["follower"], _KIND_FOLLOWER[sc.controller.kind])
    try:
        return AgentConfig.model_validate(raw)
    except ValidationError as e:
        path, rule = _first_error(e)
        if path.startswith(("leader", "follower")):
            path = "controller." + path
        elif not path or path == "role":
            path = "controller.leader.trajectory" if "trajectory" in rule else path
        raise ConfigError(f"agents[{index}]" + (f".{path}" if path else ""), rule) from None


def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _TAGS or str(part).startswith("function-") or part == "[key]":
            continue
        else:
            out += f".{part}" if out else str(part)
    return out


def _first_error(e: ValidationError) -> tuple[str, str]:
    err = e.errors()[0]
    msg = err["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
    return _format_loc(tuple(err["loc"])), msg


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``a.b[2].c`` (or ``a.b.2.c``) in nested dicts/lists, creating dicts on the way."""
    parts: list[str | int] = []
    for token in dotted.replace("]", "").replace("[", ".").split("."):
        if token:
            parts.append(int(token) if token.isdigit() else token)
    node: Any = data
    for a, b in itertools.pairwise(parts):
        if isinstance(a, int):
            node = node[a]
        else:
            node = node.setdefault(a, [] if isinstance(b, int) else {})
    node[parts[-1]] = value


_BOTH_FORMS = "give either agents or team, not both"


def _check_one_team_form(data: Mapping[str, Any]) -> None:
    if "agents" in data and "team" in data:
        raise ConfigError("team", _BOTH_FORMS)


def _validate_section(model: type[BaseModel], value: Any, key: str) -> Any:
    try:
        return model.model_validate(value)
    except ValidationError as e:
        path, rule = _first_error(e)
        raise ConfigError(f"{key}.{path}" if path else key, rule) from None


def team_agents(team: TeamSpec, load: Load) -> list[dict[str, Any]]:
    """The ``agents:`` list a ``team:`` section stands for, as plain data."""
    las = team.laser
    plans = plan_team(
        load.vertices(),
        followers=team.followers,
        leader=team.leader,
        spread=team.attachment_spread_m,
        min_fov_deg=las.min_fov_deg,
        resolution_deg=las.resolution_deg,
        fov_margin_deg=las.fov_margin_deg,
        offset=las.coverage_offset_m,
    )
    agents: list[dict[str, Any]] = []
    views: list[LaserView] = []
    for plan in plans:
        spec: dict[str, Any] = {
            "name": plan.name,
            "role": plan.role,
            "attachments": [list(p) for p in plan.attachments],
        }
        if plan.laser is not None:
            if plan.laser.range_needed > las.range_max:
                raise ConfigError(
                    "team.laser.range_max",
                    f"too short: {plan.name} needs {plan.laser.range_needed:.3g} m to see its "
                    "share of the outline",
                )
            laser = {
                "mount": list(plan.laser.mount),
                "fov_deg": plan.laser.fov_deg,
                "beams": plan.laser.beams,
                "range_min": las.range_min,
                "range_max": las.range_max,
            }
            if las.noise_std is not None:
                laser["noise_std"] = las.noise_std
            spec["lasers"] = [laser]
            views.append(
                LaserView(plan.laser.mount, plan.laser.fov_deg, las.range_min, las.range_max)
            )
        agents.append(spec)
    outline = Outline(load.vertices())
    gaps = uncovered(outline, views, las.coverage_offset_m, min(0.01, outline.perimeter / 400))
    if len(gaps):
        x, y = gaps[0]
        raise ConfigError("team", f"the lasers leave the outline unseen near ({x:.3g}, {y:.3g})")
    return agents


def expand_team(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with its ``team:`` section replaced by the ``agents:`` list it generates
    (unchanged without one); errors name ``team.<key>``."""
    if "team" not in data:
        return data
    _check_one_team_form(data)
    team = _validate_section(TeamSpec, data["team"], "team")
    if "load" not in data:
        raise ConfigError("load", "Field required")
    load = _validate_section(Load, data["load"], "load")
    out = {k: v for k, v in data.items() if k != "team"}
    out["agents"] = team_agents(team, load)
    return out


def _override(data: dict[str, Any], key: str, value: Any) -> None:
    try:
        set_path(data, key, value)
    except (IndexError, KeyError, TypeError, AttributeError, ValueError):
        raise ConfigError(key, "no such key path to override") from None


def apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Set each dotted key path. A ``team...`` key on a scenario with ``agents:`` makes a team
    that replaces them; ``agents`` as a whole replaces a ``team:``; ``agents[i]...`` on a team
    edits the agents it generates (after every other override)."""
    heads = {key: key.replace("[", ".").split(".")[0] for key in overrides}
    if "team" in heads.values() and "agents" in overrides:
        raise ConfigError("team", _BOTH_FORMS)
    later = []
    for key, value in sorted(overrides.items(), key=lambda kv: heads[kv[0]] != "team"):
        if heads[key] == "team" and "team" not in data:
            data.pop("agents", None)
        elif heads[key] == "agents" and "team" in data:
            if key != "agents":
                later.append((key, value))
                continue
            if "agents" not in data:
                data.pop("team")
        _override(data, key, value)
    if later:
        data = expand_team(data)
        for key, value in later:
            _override(data, key, value)
    return data


def scenario_from_dict(data: Any, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Validate a scenario given as plain data; ``overrides`` maps dotted key paths to values."""
    if not isinstance(data, dict):
        raise ConfigError("", "the scenario must be a mapping at top level")
    data = expand_team(apply_overrides(copy.deepcopy(data), overrides or {}))
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as e:
        raise ConfigError(*_first_error(e)) from None
    sc.check_team()
    sc.check_faults()
    sc.check_estimators()
    return sc


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a YAML scenario file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(str(p), f"cannot read file ({e.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(str(p), f"invalid YAML{where}") from None
    if isinstance(data, dict):
        _check_one_team_form(data)
    if isinstance(data, dict) and "extends" in data:
        data = _extend(p, data, depth=0)
    try:
        return scenario_from_dict(data, overrides)
    except ConfigError as e:
        if e.path:
            raise
        raise ConfigError(str(p), e.rule) from None


def _extend(path: Path, data: dict[str, Any], depth: int) -> dict[str, Any]:
    """``extends: other.yaml`` (relative to this file): this file deep-merged onto that one."""
    base_name = data.pop("extends")
    if not isinstance(base_name, str):
        raise ConfigError("extends", "must be a file name")
    if depth > 8:
        raise ConfigError("extends", "too deeply nested (a cycle?)")
    base_path = (path.parent / base_name).resolve()
    try:
        base = yaml.safe_load(base_path.read_text())
    except OSError as e:
        raise ConfigError("extends", f"cannot read {base_name} ({e.strerror})") from None
    except yaml.YAMLError:
        raise ConfigError("extends", f"invalid YAML in {base_name}") from None
    if not isinstance(base, dict):
        raise ConfigError("extends", f"{base_name} is not a mapping")
    _check_one_team_form(base)
    if "extends" in base:
        base = _extend(base_path, base, depth + 1)
    if "team" in data:
        base.pop("agents", None)
    if "agents" in data:
        base.pop("team", None)
    return _deep_merge(base, data)


def exit_config_error(err: ConfigError) -> NoReturn:
    """Print ``config error: <key.path>: <rule>`` and exit with code 2 (no traceback)."""
    print(f"config error: {err}", file=sys.stderr)
    raise SystemExit(2)


def warn_authority(sc: Scenario) -> None:
    """Print the scenario's :meth:`Scenario.authority_warnings` to stderr."""
    for line in sc.authority_warnings():
        print(f"warning: {line}", file=sys.stderr)


def load_scenario_or_exit(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    try:
        sc = load_scenario(path, overrides)
    except ConfigError as e:
        exit_config_error(e)
    warn_authority(sc)
    return sc
