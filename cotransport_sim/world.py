"""The transport world: a pymunk load pushed by held wrenches, obstacles, lasers, ground truth.

Joint model of section II-B: agents are massless points rigidly attached to the load, so the
team's wrenches simply add at the COM (eqs. 1-3, 6-8). Each control period every agent's wrench
is held (zero-order hold) while physics substeps at ``physics_hz``. Within a substep the force is
constant, so the load is integrated exactly (not by pymunk's explicit Euler): a constant wrench
reproduces the analytic motion to rounding error. While the load touches an obstacle, pymunk's
own update and contact solver take over.

Far from every obstacle (``sim.fast_free_flight``, the default) a control period is integrated
in closed form at once instead of in substeps: the substeps of that exact integration compose
to the same motion (up to rounding), and no contact can begin within the period when the
load's clearance exceeds the farthest any point of it or of a moving obstacle can travel in it
(plus ``FREE_FLIGHT_MARGIN_M``). Near an obstacle the substeps and pymunk's contact solver run
as before.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
import pymunk

from cotransport_msgs_py.topics import laser_frame
from cotransport_msgs_py.types import LoadState, Scan, Wrench
from cotransport_msgs_py.wire import period_ns
from cotransport_sim.geometry import polygon_segments_distance, to_world
from cotransport_sim.lidar import Laser
from cotransport_sim.obstacles import ObstacleField
from cotransport_sim.scenario import Scenario

_FAULT_STREAM = 0xFA17
"""Extra entropy of the faults' random streams (kept apart from the noise streams)."""
LOAD_COLLISION = 1
OBSTACLE_COLLISION = 2
FREE_FLIGHT_MARGIN_M = 0.02
"""Clearance kept beyond the worst-case travel of one period before it is integrated at once."""


@dataclass(frozen=True, slots=True)
class SensorReading:
    """What one agent's own sensors give at ``stamp_ns``: the load state as it senses it and its
    scans (float32 ranges)."""

    stamp_ns: int
    odom: LoadState
    scans: tuple[Scan, ...]


@dataclass(frozen=True, slots=True)
class Truth:
    """Ground truth at ``t_ns`` for metrics and tools (never for controllers)."""

    t_ns: int
    state: LoadState
    speed: float
    omega: float
    min_clearance: float
    """Distance between the load outline and the nearest obstacle (0 when touching)."""
    collisions: int
    """Load-obstacle collision events so far: each time the load goes from touching nothing
    to touching an obstacle counts once (however many edges it touches)."""
    in_contact: bool


def _drift(v: float, a: float, c: float, dt: float) -> tuple[float, float]:
    """Exact displacement and end velocity under v_dot = a - c v over ``dt``."""
    if c == 0.0:
        return v * dt + 0.5 * a * dt * dt, v + a * dt
    e = math.exp(-c * dt)
    g = (1.0 - e) / c
    return v * g + a * (dt - g) / c, v * e + a * g


class World:
    """Gymnasium-like stepping API: :meth:`reset`, :meth:`step`, :meth:`readings`, :meth:`truth`."""

    def __init__(self, scenario: Scenario | None = None) -> None:
        self.scenario: Scenario | None = None
        if scenario is not None:
            self.reset(scenario)

    # -- setup -----------------------------------------------------------------------------
    def reset(
        self, scenario: Scenario | None = None, seed: int | None = None
    ) -> dict[str, SensorReading]:
        """Rebuild the world for ``scenario`` (default: the current one) and ``seed`` (default:
        the scenario's). Returns every agent's sensor reading at t = 0."""
        if scenario is not None:
            self.scenario = scenario
        sc = self.scenario
        if sc is None:
            raise ValueError("reset() needs a scenario the first time")
        self.seed = sc.seed if seed is None else int(seed)
        self.names = sc.agent_names()
        self.control_period_ns = period_ns(sc.timing.control_hz)
        self.substeps = sc.timing.substeps
        self.dt = 1.0 / sc.timing.physics_hz
        self.t_ns = 0
        self.steps = 0
        self._build_space(sc)
        self._build_sensors(sc)
        self._applied = {n: Wrench(0.0, 0.0, 0.0, 0) for n in self.names}
        return self.readings()

    def _build_space(self, sc: Scenario) -> None:
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = 20
        load = sc.load
        self.mass = float(load.mass)
        self.inertia = float(load.moment())
        self.vertices = np.asarray(load.vertices(), dtype=float)
        self._radius = float(np.max(np.hypot(self.vertices[:, 0], self.vertices[:, 1])))
        body = pymunk.Body(self.mass, self.inertia)
        ini = load.initial
        body.position = (ini.x, ini.y)
        body.angle = ini.theta
        body.velocity = (ini.vx, ini.vy)
        body.angular_velocity = ini.omega
        shape = pymunk.Poly(body, [tuple(v) for v in self.vertices])
        shape.collision_type = LOAD_COLLISION
        shape.friction = load.friction
        shape.elasticity = load.elasticity
        self._lin_c = float(load.linear_damping)
        self._ang_c = float(load.angular_damping)
        body.position_func = self._integrate_position
        body.velocity_func = self._integrate_velocity
        space.add(body, shape)
        self.body, self.load_shape = body, shape

        self.obstacles = ObstacleField(sc.world)
        for a, b in self.obstacles.static_segments:
            seg = pymunk.Segment(space.static_body, tuple(a), tuple(b), 0.0)
            self._obstacle_shape(seg)
            space.add(seg)
        self.kinematic: list[pymunk.Body] = []
        for local, (pos, vel) in zip(
            self.obstacles.moving_local, self.obstacles.moving_offsets(0.0), strict=True
        ):
            kb = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            kb.position = tuple(pos)
            kb.velocity = tuple(vel)
            segs = [pymunk.Segment(kb, tuple(a), tuple(b), 0.0) for a, b in local]
            for s in segs:
                self._obstacle_shape(s)
            space.add(kb, *segs)
            self.kinematic.append(kb)

        self.collisions = 0
        self._contacts = 0
        self._clearance_at: int | None = None
        self._clearance = 0.0
        self.free_flight_steps = 0
        self._segments_at: int | None = None
        self._segments = np.zeros((0, 2, 2))

        def begin(arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
            if self._contacts == 0:
                self.collisions += 1
            self._contacts += 1

        def separate(arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
            self._contacts = max(0, self._contacts - 1)

        space.on_collision(LOAD_COLLISION, OBSTACLE_COLLISION, begin=begin, separate=separate)
        self.space = space

    @staticmethod
    def _obstacle_shape(shape: pymunk.Shape) -> None:
        shape.collision_type = OBSTACLE_COLLISION
        shape.friction = 1.0
        shape.elasticity = 1.0

    def _build_sensors(self, sc: Scenario) -> None:
        self._build_faults(sc)
        root = np.random.SeedSequence(self.seed)
        agent_seqs = root.spawn(len(self.names))
        self.lasers: dict[str, list[Laser]] = {}
        self.odom_rng: dict[str, np.random.Generator] = {}
        for name, spec, seq in zip(self.names, sc.agents, agent_seqs, strict=True):
            children = seq.spawn(1 + len(spec.lasers))
            self.odom_rng[name] = np.random.default_rng(children[0])
            self.lasers[name] = [
                Laser(
                    las,
                    laser_frame(name, k),
                    sc.noise.laser_range_std if las.noise_std is None else las.noise_std,
                    np.random.default_rng(children[1 + k]),
                )
                for k, las in enumerate(spec.lasers)
            ]

    def _build_faults(self, sc: Scenario) -> None:
        """Sensor faults of ``sc.faults``, with random streams of their own (so that turning
        them on does not change the noise draws)."""
        f = sc.faults
        self.faults = f
        stream = np.random.SeedSequence([self.seed, _FAULT_STREAM]).spawn(len(self.names))
        self._dropout_rng = {
            n: np.random.default_rng(q) for n, q in zip(self.names, stream, strict=True)
        }
        self._bias = {n: np.zeros(6) for n in self.names}
        for b in f.odom_bias:
            v = np.array(
                [b.position[0], b.position[1], b.yaw, b.velocity[0], b.velocity[1], b.omega]
            )
            for n in self.names if b.agent is None else [b.agent]:
                self._bias[n] = self._bias[n] + v
        self._failed = {(lf.agent, lf.laser): lf.at_s for lf in f.laser_failures}
        self._history: dict[str, list[SensorReading]] = {n: [] for n in self.names}
        self.dropped_scans = dict.fromkeys(self.names, 0)

    def _faulty(self, name: str, reading: SensorReading) -> SensorReading:
        """``reading`` through the sensor faults: bias, dropouts and failed lasers, delay."""
        f = self.faults
        odom = reading.odom
        if np.any(self._bias[name]):
            odom = LoadState.from_array(odom.as_array() + self._bias[name])
        scans = list(reading.scans)
        rng = self._dropout_rng[name]
        for k, scan in enumerate(scans):
            failed_at = self._failed.get((name, k))
            dropped = f.scan_dropout_probability > 0.0 and rng.random() < f.scan_dropout_probability
            if dropped or (failed_at is not None and self.t >= failed_at):
                scans[k] = dataclasses.replace(scan, ranges=np.zeros(0, dtype=np.float32))
                self.dropped_scans[name] += 1
        out = SensorReading(reading.stamp_ns, odom, tuple(scans))
        k = f.sensor_delay_steps
        if k == 0:
            return out
        hist = self._history[name]
        hist.append(out)
        del hist[: max(0, len(hist) - (k + 1))]
        old = hist[0]
        return SensorReading(
            reading.stamp_ns,
            old.odom,
            tuple(dataclasses.replace(sc, stamp_ns=reading.stamp_ns) for sc in old.scans),
        )

    # -- exact zero-order-hold integration (replaces pymunk's Euler update) -------------------
    def _integrate_position(self, body: pymunk.Body, dt: float) -> None:
        v0 = body.velocity
        w0 = body.angular_velocity
        f = body.force
        pymunk.Body.update_position(body, dt)  # adds (v + v_bias) dt and the contact bias
        if self._contacts:
            # in contact the solver's impulses, not the applied force alone, set the motion:
            # keep pymunk's own (symplectic Euler) update so contacts stay put
            return
        dx, _ = _drift(v0.x, f.x / self.mass, self._lin_c, dt)
        dy, _ = _drift(v0.y, f.y / self.mass, self._lin_c, dt)
        dth, _ = _drift(w0, body.torque / self.inertia, self._ang_c, dt)
        p = body.position
        body.position = (p.x + dx - v0.x * dt, p.y + dy - v0.y * dt)
        body.angle = body.angle + dth - w0 * dt

    def _integrate_velocity(
        self, body: pymunk.Body, gravity: pymunk.Vec2d, damping: float, dt: float
    ) -> None:
        v = body.velocity
        f = body.force
        _, vx = _drift(v.x, f.x / self.mass, self._lin_c, dt)
        _, vy = _drift(v.y, f.y / self.mass, self._lin_c, dt)
        _, w = _drift(body.angular_velocity, body.torque / self.inertia, self._ang_c, dt)
        body.velocity = (vx, vy)
        body.angular_velocity = w

    # -- stepping ----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.t_ns * 1e-9

    def step(self, wrenches: Mapping[str, Wrench]) -> dict[str, SensorReading]:
        """:meth:`advance`, then the sensor readings at the new time."""
        self.advance(wrenches)
        return self.readings()

    def advance(self, wrenches: Mapping[str, Wrench]) -> None:
        """Hold each agent's wrench for one control period and advance the physics (agents
        missing from ``wrenches`` apply zero)."""
        unknown = set(wrenches) - set(self.names)
        if unknown:
            raise KeyError(f"unknown agents {sorted(unknown)}")
        self._applied = {n: wrenches.get(n, Wrench(0.0, 0.0, 0.0, self.t_ns)) for n in self.names}
        fx = sum(w.fx for w in self._applied.values())
        fy = sum(w.fy for w in self._applied.values())
        mz = sum(w.mz for w in self._applied.values())
        if self.scenario.sim.fast_free_flight and self._free_flight(fx, fy, mz):
            self._step_closed_form(fx, fy, mz)
        else:
            self._step_substeps(fx, fy, mz)
        self.steps += 1
        self.t_ns = self.steps * self.control_period_ns

    def _step_substeps(self, fx: float, fy: float, mz: float) -> None:
        t0 = self.t
        nxt = self.obstacles.moving_offsets(t0) if self.kinematic else []
        for k in range(self.substeps):
            if self.kinematic:
                cur, nxt = nxt, self.obstacles.moving_offsets(t0 + (k + 1) * self.dt)
                for kb, (pos, _), (pos1, _) in zip(self.kinematic, cur, nxt, strict=True):
                    kb.position = (float(pos[0]), float(pos[1]))
                    kb.velocity = (
                        float((pos1[0] - pos[0]) / self.dt),
                        float((pos1[1] - pos[1]) / self.dt),
                    )
            self.body.force = (fx, fy)
            self.body.torque = mz
            self.space.step(self.dt)

    def _free_flight(self, fx: float, fy: float, mz: float) -> bool:
        """Whether no contact can begin during the coming period (see the module docstring)."""
        if self._contacts:
            return False
        period = self.substeps * self.dt
        b = self.body
        v, w = b.velocity, b.angular_velocity
        travel = (math.hypot(v.x, v.y) + 0.5 * math.hypot(fx, fy) / self.mass * period) * period
        turn = (abs(w) + 0.5 * abs(mz) / self.inertia * period) * period
        reach = travel + self._radius * min(turn, 2.0) + self.obstacles.max_speed * period
        return self.clearance() > reach + FREE_FLIGHT_MARGIN_M

    def _step_closed_form(self, fx: float, fy: float, mz: float) -> None:
        """One whole period of the exact zero-order-hold motion (no contact can occur)."""
        period = self.substeps * self.dt
        b = self.body
        v, w, p = b.velocity, b.angular_velocity, b.position
        dx, vx = _drift(v.x, fx / self.mass, self._lin_c, period)
        dy, vy = _drift(v.y, fy / self.mass, self._lin_c, period)
        dth, w1 = _drift(w, mz / self.inertia, self._ang_c, period)
        b.position = (p.x + dx, p.y + dy)
        b.angle = b.angle + dth
        b.velocity = (vx, vy)
        b.angular_velocity = w1
        if self.kinematic:
            t_end = self.t + period
            last = self.obstacles.moving_offsets(t_end - self.dt)
            end = self.obstacles.moving_offsets(t_end)
            for kb, (pos0, _), (pos1, _) in zip(self.kinematic, last, end, strict=True):
                kb.position = (float(pos1[0]), float(pos1[1]))
                kb.velocity = (
                    float((pos1[0] - pos0[0]) / self.dt),
                    float((pos1[1] - pos0[1]) / self.dt),
                )
        self.free_flight_steps += 1

    def clearance(self) -> float:
        """Distance between the load outline and the nearest obstacle now (once per step)."""
        if self._clearance_at != self.t_ns:
            self._clearance = polygon_segments_distance(
                self.load_outline(), self.obstacle_segments()
            )
            self._clearance_at = self.t_ns
        return self._clearance

    # -- observations and truth ----------------------------------------------------------------
    def state(self) -> LoadState:
        b = self.body
        return LoadState(
            b.position.x, b.position.y, b.angle, b.velocity.x, b.velocity.y, b.angular_velocity
        )

    def obstacle_segments(self) -> np.ndarray:
        """Every obstacle segment at the current time (computed once per control step)."""
        if self._segments_at != self.t_ns:
            self._segments = self.obstacles.segments(self.t)
            self._segments_at = self.t_ns
        return self._segments

    def sensed_state(self, agent: str, truth: np.ndarray | None = None) -> LoadState:
        """The load state as ``agent`` senses it: truth (``truth``: :meth:`state` as an array,
        if already taken) plus its own Gaussian noise draw."""
        s = self.state().as_array() if truth is None else truth
        n = self.scenario.noise.odom
        z = self.odom_rng[agent].standard_normal(6)
        std = np.array(
            [n.position_std, n.position_std, n.yaw_std, n.velocity_std, n.velocity_std, n.omega_std]
        )
        return LoadState.from_array(s + z * std)

    def readings(self) -> dict[str, SensorReading]:
        """Every agent's own sensor reading at the current time."""
        return dict(self.sense())

    def sense(self) -> Iterator[tuple[str, SensorReading]]:
        """``(agent, reading)`` of every agent at the current time, made one by one in team
        order. Each agent's reading comes from its own random streams, so whether they are
        taken at once or one by one (a node sends each as soon as it is made) changes
        nothing."""
        s = self.state()
        truth = s.as_array()
        pose = (s.x, s.y, s.theta)
        segs = self.obstacle_segments()
        if self.scenario.sim.load_occludes_lasers:
            outline = to_world(pose, self.vertices)
            segs = np.concatenate([segs, np.stack([outline, np.roll(outline, -1, 0)], 1)])
        for name in self.names:
            scans = tuple(las.scan(pose, segs, self.t_ns) for las in self.lasers[name])
            reading = SensorReading(self.t_ns, self.sensed_state(name, truth), scans)
            yield name, self._faulty(name, reading) if self.faults.any else reading

    def applied(self) -> dict[str, Wrench]:
        """The wrenches held during the last control period."""
        return dict(self._applied)

    def load_outline(self) -> np.ndarray:
        s = self.state()
        return to_world((s.x, s.y, s.theta), self.vertices)

    def truth(self) -> Truth:
        s = self.state()
        return Truth(
            t_ns=self.t_ns,
            state=s,
            speed=math.hypot(s.vx, s.vy),
            omega=abs(s.omega),
            min_clearance=self.clearance(),
            collisions=self.collisions,
            in_contact=self._contacts > 0,
        )
