"""Per-agent controllers: ``step(observation) -> command`` once per control period.

The leader blindly tracks its trajectory (section IV-A), or, with ``input: cmd_vel``, an
operator's desired velocity (beyond the paper: a human leader). A follower pushes along the load's
motion (25)-(26) and keeps the load safe: zeroth-order prediction of the team (IV-C), barriers
(IV-B) with ECBF gains placed at instantiation (44), the QP (43) and dynamic trust (IV-E).
A controller knows only its :class:`~cotransport_agent.config.AgentConfig` and what it is given
in each :class:`~cotransport_agent.observation.Observation`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from typing import Any, Protocol

import numpy as np

from cotransport_agent.allocation import allocate, within_limits, wrench_limits, wrench_of
from cotransport_agent.barrier import BarrierSet, approaching_velocities, step_barriers
from cotransport_agent.config import AgentConfig, FollowerGains, LeaderGains
from cotransport_agent.ecbf import EcbfGains, constraint_rows
from cotransport_agent.estimation import make_estimator
from cotransport_agent.nominal import (
    commanded_velocity,
    desired_yaw_rate,
    follower_force,
    heading_error,
    leader_force,
    leader_moment,
    tracking_force,
    tracking_moment,
    velocity_force,
    yaw_rate_moment,
)
from cotransport_agent.observation import BarrierReports, Command, Observation, Twist2D
from cotransport_agent.perception import Perception
from cotransport_agent.prediction import PredictiveDynamics, ZerothOrderPredictor, rotate
from cotransport_agent.qp import SafetyQP, allocate_force_first, scale_into_octagon
from cotransport_agent.robust import row_margins
from cotransport_agent.trajectory import make_trajectory
from cotransport_agent.trust import TrustBank, apply_trust
from cotransport_msgs_py.topics import laser_frame
from cotransport_msgs_py.types import LoadState, Scan, Wrench
from cotransport_msgs_py.wire import period_ns


class Controller(Protocol):
    """What a drop-in controller implements."""

    name: str

    def reset(self) -> None: ...

    def step(self, observation: Observation) -> Command: ...


Nearest = tuple[int, float, np.ndarray, np.ndarray]
"""The nearest h_d row of a follower's step (``FollowerController._nearest_normal``): its
index, its circulation weight, the unit normal from its obstacle point to its load point and
the circulation's tangent (world)."""


def _idle(obs: Observation, reason: str) -> Command:
    return Command(np.zeros(4), Wrench(0.0, 0.0, 0.0, obs.stamp_ns), {"status": reason})


ASSIST_SMOOTHING = FollowerGains.model_fields["v_smoothing"].default
"""The regularisation of (25) the leader assumes the followers use (their default)."""


class LeaderController:
    """Nominal leader: tracks its trajectory blindly, section IV-A, and allocates the wrench
    by the least-norm (24). ``law: paper`` is the PD force (20) and heading moment (21)-(23);
    ``law: rates`` (the default) the same loops with rates scaled by the load's mass and
    inertia, the desired acceleration fed forward and a bounded integral
    (:func:`~cotransport_agent.nominal.tracking_force`). The reference's clock runs at the rate
    of the reference governor (``leader.governor``), from the leader's own tracking error."""

    def __init__(self, config: AgentConfig) -> None:
        if config.role != "leader" or config.leader.trajectory is None:
            raise ValueError("LeaderController needs a leader config with a trajectory")
        self.config = config
        self.name = config.name
        self.gains = config.leader
        self.trajectory = make_trajectory(config.leader.trajectory)
        self.a1 = np.asarray(config.attachments[0], dtype=float)
        self.a2 = np.asarray(config.attachments[1], dtype=float)
        self.dt = 1.0 / config.control_hz
        self.estimator = (
            make_estimator(g.estimator, config.load.mass, config.load.inertia, config.control_hz)
            if (g := config.leader).odometry_filter and g.law == "rates"
            else None
        )
        self.reset()

    def reset(self) -> None:
        if self.estimator is not None:
            self.estimator.reset()
        self._tau: float | None = None
        self._last_t: float | None = None
        self._prev_tau: float | None = None
        self._prev_t = -math.inf
        self._integral = np.zeros(2)
        self._yield = 1.0

    def _give_way(self, force: np.ndarray, others: np.ndarray, promised: np.ndarray) -> np.ndarray:
        """The tracking force scaled by the leader's yield s (``leader.yield_to_team``, beyond
        the paper): s follows 1 - (1 - floor) ramp(R/m) through a first-order lag, R the
        part of the others' estimated force, beyond the push (25) the protocol promises
        (``promised``), that opposes the leader's force."""
        y = self.gains.yield_to_team
        if not y.enabled:
            return force
        mass = self.config.load.mass
        norm = float(np.hypot(*force))
        if norm > 0.0:
            resist = max(0.0, -float((others[:2] - promised) @ force) / norm) / mass
        else:
            resist = 0.0
        ramp = min(1.0, max(0.0, (resist - y.onset_mps2) / (y.full_mps2 - y.onset_mps2)))
        target = 1.0 - (1.0 - y.floor) * ramp
        tau = y.fall_s if target < self._yield else y.rise_s
        self._yield += (target - self._yield) * (1.0 - math.exp(-self.dt / tau))
        return force * self._yield

    def _reference_time(self, t: float, pos: np.ndarray) -> float:
        """tau, the reference governor's clock (``leader.governor``), advanced to ``t``."""
        gov = self.gains.governor
        if self._tau is None or self._last_t is None or not gov.enabled:
            self._tau, self._last_t = t, t
            return t
        dt = t - self._last_t
        self._last_t = t
        if dt <= 0.0:
            return self._tau
        p_d, _ = self.trajectory(self._tau)
        err = float(np.hypot(*(p_d - pos)))
        frac = min(1.0, max(0.0, (gov.error_stop_m - err) / (gov.error_stop_m - gov.error_free_m)))
        slow = gov.sigma_min + (1.0 - gov.sigma_min) * frac
        rate = slow * min(gov.sigma_max, 1.0 + gov.catch_up_per_s * max(0.0, t - self._tau))
        self._tau = min(self._tau + rate * dt, t)  # never ahead of the time-indexed reference
        return self._tau

    def step(self, obs: Observation) -> Command:
        s = obs.odom
        if not s.is_finite():
            return _idle(obs, "invalid_observation")
        g = self.gains
        others = None
        if self.estimator is not None:
            estimate = self.estimator.update(obs.stamp_ns, s, obs.previous)
            s, others = estimate.state, estimate.others
        pos, vel = np.array([s.x, s.y]), np.array([s.vx, s.vy])
        tau = self._reference_time(obs.t, pos)
        p_d, v_d = self.trajectory(tau)
        r1, r2 = rotate(s.theta, self.a1), rotate(s.theta, self.a2)
        beta = heading_error(0.5 * (r1 + r2), p_d, v_d, g.heading_sign_from)
        if g.law == "paper":
            force = leader_force(pos, vel, p_d, v_d, g)
            moment = leader_moment(beta, s.omega, g)
        else:
            load = self.config.load
            a_d = self.trajectory.acceleration(tau) if g.feedforward else np.zeros(2)
            # the governor's rate scales the reference's velocity; its acceleration is taken
            # at full rate (the governor changes slowly)
            rate = 1.0
            if self._prev_tau is not None and obs.t > self._prev_t:
                rate = (tau - self._prev_tau) / (obs.t - self._prev_t)
            v_d = v_d * rate
            a_d = a_d * rate * rate
            force = tracking_force(pos, vel, p_d, v_d, a_d, self._integral, load.mass, g)
            # the team's push along the motion (25) that the protocol promises, taken off
            promised = follower_force(vel, load.mass * g.expected_assist_mps2, ASSIST_SMOOTHING)
            force -= promised
            if others is not None:
                force = self._give_way(force, others, promised)
            moment = tracking_moment(beta, s.omega, desired_yaw_rate(v_d, a_d), load.inertia, g)
        u, saturated = bounded_allocation(force, moment, r1, r2, g)
        if g.law == "rates" and g.ki > 0.0:
            # integrate the error, bounded (anti-windup); not while the actuators saturate, nor
            # while the error is beyond the band (the followers are holding the load off)
            if not saturated and float(np.hypot(*(p_d - pos))) <= g.integral_band_m:
                self._integral = _clamp_norm(
                    self._integral + (p_d - pos) * self.dt, g.integral_limit_mps2 / g.ki
                )
        self._prev_tau, self._prev_t = tau, obs.t
        fx, fy, mz = wrench_of(u, r1, r2)
        diag = {
            "status": "ok",
            "saturated": saturated,
            "p_d": [float(p_d[0]), float(p_d[1])],
            "tracking_error_m": float(np.hypot(*(pos - p_d))),
            "heading_error_rad": beta,
            "path_delay_s": float(obs.t - tau),
            "yield": self._yield,
        }
        return Command(u, Wrench(float(fx), float(fy), float(mz), obs.stamp_ns), diag)


def bounded_allocation(
    force: np.ndarray, moment: float, r1: np.ndarray, r2: np.ndarray, gains: LeaderGains
) -> tuple[np.ndarray, bool]:
    """A leader's (24) within its actuator bound, as ``leader.saturation`` says."""
    if gains.saturation == "force_first":
        return allocate_force_first(force, moment, r1, r2, gains.max_point_force_n)
    return scale_into_octagon(allocate(force, moment, r1, r2), gains.max_point_force_n)


def _clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.hypot(*v))
    return v * (limit / n) if n > limit else v


class CmdVelLeader:
    """Leader driven by an operator's planar velocity (``controller.leader.input: cmd_vel``).

    It blindly tracks the commanded velocity as the paper's leader tracks p_d(t): the
    velocity laws :func:`~cotransport_agent.nominal.velocity_force` and
    :func:`~cotransport_agent.nominal.yaw_rate_moment` replace (20)-(23), on the agent's own
    odometry, and the least-norm allocation (24) and the actuator bound are those of
    :class:`LeaderController`. The command comes in ``Observation.cmd_vel`` (its frame is
    ``cmd_vel_frame``); none yet, or one older than ``cmd_vel_timeout_s`` (or non-finite),
    means stop: desired velocity zero. The integrals of the velocity errors are bounded by
    ``cmd_vel_integral_limit_m`` / ``_rad`` (anti-windup: while the followers hold the load
    off an obstacle, the leader's extra push stays bounded).
    """

    def __init__(self, config: AgentConfig) -> None:
        if not config.takes_cmd_vel:
            raise ValueError("CmdVelLeader needs a leader config with input cmd_vel")
        self.config = config
        self.name = config.name
        self.gains = config.leader
        self.dt = 1.0 / config.control_hz
        self.timeout_ns = round(config.leader.cmd_vel_timeout_s * 1e9)
        self.a1 = np.asarray(config.attachments[0], dtype=float)
        self.a2 = np.asarray(config.attachments[1], dtype=float)
        self.reset()

    def reset(self) -> None:
        self._int_v = np.zeros(2)
        self._int_w = 0.0

    def command_state(self, obs: Observation) -> str:
        """``active``, ``stale`` (older than the timeout, or newer by more than the timeout:
        from before a reset of the clock), ``invalid`` (non-finite) or ``none``. A command
        slightly newer than the observation (it arrived after the sensor time this step
        answers, as in realtime mode) is active."""
        cmd = obs.cmd_vel
        if cmd is None:
            return "none"
        if not cmd.is_finite():
            return "invalid"
        age = obs.stamp_ns - cmd.stamp_ns
        return "active" if abs(age) <= self.timeout_ns else "stale"

    def desired(self, obs: Observation) -> tuple[np.ndarray, float, str]:
        """The world-frame velocity and yaw rate asked of the load at this step, and the
        command's state (:meth:`command_state`); anything but ``active`` asks for rest."""
        state = self.command_state(obs)
        if state != "active":
            return np.zeros(2), 0.0, state
        cmd: Twist2D = obs.cmd_vel  # type: ignore[assignment]
        v, w = commanded_velocity(
            cmd.vx, cmd.vy, cmd.omega, obs.odom.theta, self.gains.cmd_vel_frame
        )
        return v, w, state

    def step(self, obs: Observation) -> Command:
        s = obs.odom
        if not s.is_finite():
            return _idle(obs, "invalid_observation")
        g = self.gains
        load = self.config.load
        v_des, w_des, state = self.desired(obs)
        vel = np.array([s.vx, s.vy])
        self._int_v = _clamp_norm(self._int_v + (v_des - vel) * self.dt, g.cmd_vel_integral_limit_m)
        lim_w = g.cmd_vel_integral_limit_rad
        self._int_w = min(lim_w, max(-lim_w, self._int_w + (w_des - s.omega) * self.dt))
        force = velocity_force(vel, v_des, self._int_v, load.mass, g.cmd_vel_kv, g.cmd_vel_ki)
        moment = yaw_rate_moment(
            s.omega, w_des, self._int_w, load.inertia, g.cmd_vel_k_omega, g.cmd_vel_ki_omega
        )
        r1, r2 = rotate(s.theta, self.a1), rotate(s.theta, self.a2)
        u, saturated = bounded_allocation(force, moment, r1, r2, g)
        fx, fy, mz = wrench_of(u, r1, r2)
        age = math.nan if obs.cmd_vel is None else (obs.stamp_ns - obs.cmd_vel.stamp_ns) * 1e-9
        diag = {
            "status": "ok",
            "saturated": saturated,
            "cmd_vel_state": state,
            "cmd_vel_age_s": age,
            "v_des": [float(v_des[0]), float(v_des[1]), float(w_des)],
            "velocity_error_mps": float(np.hypot(*(v_des - vel))),
            "yaw_rate_error_rad_s": float(w_des - s.omega),
        }
        return Command(u, Wrench(float(fx), float(fy), float(mz), obs.stamp_ns), diag)


class FollowerController:
    """Safe follower: nominal assist (25)-(26) filtered by the predictive ECBF-QP (43) and
    scaled by dynamic trust (49). The prediction (34)-(41) comes from the agent's estimator
    (``estimation``), the rows carry margins from its covariance (``robust``), and the command
    is kept within the actuator bound (docs/method.md)."""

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
        self.predictor = ZerothOrderPredictor(
            self.a1,
            self.a2,
            load.mass,
            load.inertia,
            make_estimator(
                self.g.estimator,
                load.mass,
                load.inertia,
                config.control_hz,
                reacting_others=max(0, config.team_size - 2),
                psi_min=self.g.trust.psi_min if self.g.trust.enabled else 1.0,
            ),
        )
        self.perception = Perception(
            self.g.perception, self.protected, load.outline, 1.0 / config.control_hz
        )
        self.qp = SafetyQP(self.g.qp, self.g.max_point_force_n)
        self.trust = TrustBank(self.g.trust, config.team_size, self.dt, load.mass)
        self._limit = wrench_limits(config.attachments, self.g.max_point_force_n)
        self.reset()

    def _as_applied(self, previous: Wrench | None) -> Wrench | None:
        """The agent's own last command as the simulator (or a robot's driver) applied it: a
        command it cannot give (non-finite, or beyond its own actuator bound) is refused and
        applies zero, so the prediction (38) takes zero for it."""
        if previous is None or within_limits(previous, self._limit):
            return previous
        return Wrench(0.0, 0.0, 0.0, previous.stamp_ns)

    def reset(self) -> None:
        self.predictor.reset()
        self.perception.reset()
        self.trust.reset()
        self.gains: dict[str, EcbfGains] = {}
        self._correction = np.zeros(4)
        self._previous_input: np.ndarray | None = None
        self._key_names: dict[tuple[int, int], str] = {}
        self._layout: tuple[bytes, bytes] | None = None
        self._layout_keys: tuple[str, ...] = ()
        self._k_memo: dict[str, Any] = {}

    def _barriers(self, state: LoadState, scans, pd) -> tuple[BarrierSet, np.ndarray]:
        """The barriers of this step: h_v, h_omega, then h_d per (track, row), the nearest
        ``qp.max_constraints - 2`` of them; and the h_d pairs' geometry (P, 5, 2): load point
        (load frame), obstacle point (world), obstacle velocity (world), the unit tangents of
        the obstacle face (world) and load edge (load frame) the points slide on."""
        ops = self.perception.points(state, scans)
        geometry = np.empty((len(ops), 5, 2))
        geometry[:, 0] = ops.body
        geometry[:, 1] = ops.position
        geometry[:, 2] = ops.velocity
        geometry[:, 3] = ops.obstacle_tangent
        geometry[:, 4] = ops.body_tangent
        layout = (ops.track.tobytes(), ops.point.tobytes())
        if layout == self._layout:
            keys = self._layout_keys
        else:
            names = self._key_names
            keys = tuple(
                names.get(tk) or names.setdefault(tk, f"d/{tk[0]}/{tk[1]}")
                for tk in zip(ops.track.tolist(), ops.point.tolist(), strict=True)
            )
            self._layout, self._layout_keys = layout, keys
        bs = step_barriers(
            pd,
            self.g.delta_v,
            self.g.delta_omega,
            geometry[:, 0],
            geometry[:, 1],
            self.g.delta_p + self.g.robust.obstacle_margin_m,
            keys,
            geometry[:, 2],
            geometry[:, 3],
            geometry[:, 4],
        )
        room = self.g.qp.max_constraints - 2
        if len(keys) > room:
            keep = np.argsort(bs.h[2:], kind="stable")[:room]
            bs, geometry = bs.subset(np.concatenate([[0, 1], 2 + keep])), geometry[keep]
        return bs, geometry

    def _nearest_normal(
        self, barriers: BarrierSet, geometry: np.ndarray, s: LoadState
    ) -> Nearest | None:
        """The nearest h_d row's index, its circulation weight w = min(1, 1 - h /
        ``circulation_h``), the unit normal n from its obstacle point to its load point
        (world) and the circulation's tangent (:meth:`_tangent`); ``None`` where no h_d row is
        within ``circulation_h`` (or the two points coincide)."""
        if len(barriers) <= 2:
            return None
        i = int(np.argmin(barriers.h[2:]))
        h = float(barriers.h[2 + i])
        weight = 1.0 - h / self.g.circulation_h
        if weight <= 0.0:
            return None
        c, sn = math.cos(s.theta), math.sin(s.theta)
        body = geometry[i, 0]
        p = np.array([s.x + c * body[0] - sn * body[1], s.y + sn * body[0] + c * body[1]])
        n = p - geometry[i, 1]
        norm = float(np.hypot(*n))
        if norm < 1e-9:
            return None
        n = n / norm
        return i, min(weight, 1.0), n, self._tangent(n, (s.vx, s.vy))

    def _tangent(self, n: np.ndarray, velocity: tuple[float, float]) -> np.ndarray:
        """The circulation's direction: -J n, which keeps the obstacle on the load's right,
        times g in [-1, 1]. ``circulation_side: along_motion``: g = 1 - 2 min(1, -x / v_s)
        where the load's own velocity (``velocity``, the estimate every follower has) along
        -J n, x, is negative (v_s = ``circulation_side_speed_mps``), else 1: the load keeps
        sliding past the obstacle the way it already slides, and every follower, whatever
        obstacle it sees, pushes that way (two groups that each see one of two obstacles
        closing on the load from opposite sides, each keeping its own on the right, push
        opposite ways and squeeze it). At rest, or for ``right``, g = 1; g is continuous in the
        estimate, so that noise does not flip it from step to step."""
        tangent = np.array([n[1], -n[0]])  # -J n: the obstacle stays on the right
        if self.g.circulation_side == "along_motion":
            x = velocity[0] * tangent[0] + velocity[1] * tangent[1]
            if x < 0.0:
                tangent *= 1.0 - 2.0 * min(1.0, -x / self.g.circulation_side_speed_mps)
        return tangent

    def _circulation(self, nearest: Nearest | None) -> np.ndarray:
        """A push round the nearest obstacle, part of the nominal input (beyond the paper): a
        leader pulling the load straight at an obstacle that stands on its path, and followers
        holding it off along the obstacle's normal, meet in a deadlock the minimally invasive
        QP (43) never leaves. Every follower pushes along the tangent that keeps the obstacle
        on the load's right, or the way the load already slides past it (:meth:`_tangent`:
        rules all of them follow without talking, as they see the same obstacle point and
        estimate the same load velocity), with m ``circulation_mps2`` w, w = 1 - h /
        ``circulation_h`` (0 beyond it), the nearest h_d's h (``nearest``,
        :meth:`_nearest_normal`). The QP still keeps every barrier."""
        a_c = self.g.circulation_mps2
        if a_c <= 0.0 or nearest is None:
            return np.zeros(2)
        _, weight, _, tangent = nearest
        return self.config.load.mass * a_c * weight * tangent

    def _redirect(
        self,
        nearest: Nearest | None,
        pd: PredictiveDynamics,
        trust: np.ndarray,
    ) -> np.ndarray | None:
        """``circulation_redirect`` (with the circulation on, ``circulation_mps2`` > 0): the
        others' predicted force into the nearest obstacle (``nearest``, :meth:`_nearest_normal`;
        along its normal, where it points in), turned along the circulation's tangent with its
        weight w and divided by that barrier's trust (``trust``, by rows; at least 1), as the
        follower's attachment forces (added to its share of the nominal input, after the
        division by the team); ``None`` where there is nothing to redirect."""
        on = self.g.circulation_redirect and self.g.circulation_mps2 > 0.0
        if not on or nearest is None:
            return None
        i, weight, n, tangent = nearest  # the circulation's tangent
        blocked = -float(pd.others[0] * n[0] + pd.others[1] * n[1])
        if blocked <= 0.0:
            return None
        push = blocked * weight / max(float(trust[2 + i]), 1.0) * tangent
        return allocate(push, 0.0, pd.r1, pd.r2)

    def _rows(self, barriers: BarrierSet, geometry: np.ndarray, pd, u_nom: np.ndarray):
        """Constraint rows A u >= b of (43); ECBF gains for new h_d by (44); each bound raised
        by its margin from the estimator's covariance (``robust``, cotransport_agent.robust)."""
        a, b, k = constraint_rows(barriers, self.gains, self.g, u_nom, self._k_memo)
        est = self.predictor.estimate
        kappa = self.g.robust.kappa
        if kappa > 0.0 and est is not None and est.has_covariance:
            b += row_margins(
                pd,
                u_nom,
                self.g.alpha_v,
                self.g.alpha_omega,
                geometry[:, 0],
                geometry[:, 1],
                k[2:],
                est.cov,
                kappa,
                approaching_velocities(pd.z, geometry[:, 0], geometry[:, 1], geometry[:, 2]),
                geometry[:, 3],
                geometry[:, 4],
            )
        return a, b, k

    def _smoothed_target(self, share: np.ndarray) -> np.ndarray:
        """The target of the QP with its Delta-u penalty (``qp.smoothing_s``, beyond the
        paper): |u - share|^2 + rho |u - u_prev|^2, rho = smoothing_s / dt, is, up to a
        constant, (1 + rho) |u - (share + rho u_prev) / (1 + rho)|^2: the same rows (43)
        around a target that follows the nominal share through a first-order lag."""
        rho = self.g.qp.smoothing_s / self.dt
        if rho <= 0.0 or self._previous_input is None:
            return share
        return (share + rho * self._previous_input) / (1.0 + rho)

    def step(self, obs: Observation) -> Command:
        if obs.cmd_vel is not None:
            raise ValueError(f"{self.name} is a follower: it takes no operator cmd_vel")
        t0 = time.perf_counter()
        s = obs.odom
        if not s.is_finite():
            return _idle(obs, "invalid_observation")
        pd = self.predictor.update(obs.stamp_ns, s, self._as_applied(obs.previous))
        s = self.predictor.estimate.state
        vel = np.array([s.vx, s.vy])
        barriers, geometry = self._barriers(s, obs.scans, pd)
        push = follower_force(vel, self.g.assist_force(self.config.load.mass), self.g.v_smoothing)
        # the nearest h_d row, once for the circulation and the redirect
        nearest = (
            self._nearest_normal(barriers, geometry, s) if self.g.circulation_mps2 > 0.0 else None
        )
        u_nom = allocate(push + self._circulation(nearest), 0.0, pd.r1, pd.r2)
        a, b, k = self._rows(barriers, geometry, pd, u_nom)
        engaged = a @ u_nom < b
        psi, per_barrier = self.trust.aggregate_rows(barriers, engaged)
        increment = self.g.trust.apply_to == "increment"
        share = u_nom
        if increment:
            divisor = {"team": self.trust.expected, "initial": self.trust.initial}
            share = u_nom / divisor.get(self.g.trust.nominal_share, psi)
        redirect = self._redirect(nearest, pd, per_barrier)
        if redirect is not None:
            share = share + redirect
        # the contact rows (delta_p = 0) and the braking target of the priority fallback
        delta = self.g.delta_p + self.g.robust.obstacle_margin_m
        contact = b - k[:, 0] * delta * delta
        # the brake is a team quantity, shared like the assist: each follower brakes with its
        # share of the whole team's brake (the others brake too)
        brake = (
            allocate(
                -self.config.load.mass / self.g.backup_brake_s * vel,
                -self.config.load.inertia / self.g.backup_brake_s * s.omega,
                pd.r1,
                pd.r2,
            )
            / self.trust.expected
        )
        res = self.qp.solve(self._smoothed_target(share), a, b, barriers.kinds, contact, brake)
        u, saturated = scale_into_octagon(
            apply_trust(res.u, share, psi, self.g.trust.apply_to, self._correction),
            self.g.max_point_force_n,
        )
        self._correction = u - share
        self._previous_input = u
        u_pred = res.u if self.g.trust.predict_with == "qp_solution" else u
        self.trust.predict(barriers, u_pred, self.dt)
        fx, fy, mz = wrench_of(u, pd.r1, pd.r2)
        h = barriers.h.tolist()
        diag = {
            "status": "ok",
            "qp_status": res.status,
            "safe": res.safe,
            "qp_solve_time_s": res.solve_time_s,
            "qp_iterations": res.iterations,
            "step_time_s": time.perf_counter() - t0,
            "psi": psi,
            "saturated": saturated,
            "backup": res.status == "backup",
            "h_v": h[0],
            "h_omega": h[1],
            "h_d_min": min(h[2:]) if len(h) > 2 else math.inf,
            "n_constraints": len(barriers),
            "others": [float(v) for v in pd.others],
            "barriers": BarrierReports(barriers.keys, barriers.kinds, h, per_barrier.tolist()),
        }
        return Command(u, Wrench(float(fx), float(fy), float(mz), obs.stamp_ns), diag)


def make_controller(config: AgentConfig) -> Controller:
    """The controller for an agent's role; ``leader.input: cmd_vel`` gives the operator-driven
    leader, ``follower.safety_filter: false`` the assist-only baseline (25)-(26)."""
    if config.takes_cmd_vel:
        return CmdVelLeader(config)
    if config.role == "leader":
        return LeaderController(config)
    if not config.follower.safety_filter:
        from cotransport_agent.baselines import AssistFollower

        return AssistFollower(config)
    return FollowerController(config)


WARM_UP_STEPS = 8
"""Control periods of the made-up approach that :func:`warm_up` steps a controller through."""


def _wall_ranges(laser: Any, distance: float) -> np.ndarray:
    """float32 ranges of a straight wall ``distance`` ahead of ``laser``, seen by the beams
    within 60 degrees of its axis; ``+inf`` beyond them and beyond the range."""
    angles = laser.angle_min + laser.angle_increment * np.arange(laser.beams)
    cos = np.cos(angles)
    ranges = np.full(laser.beams, np.inf)
    seen = cos > 0.5
    ranges[seen] = distance / cos[seen]
    ranges[ranges > laser.range_max] = np.inf
    return ranges.astype(np.float32)


def _wall_distance(laser: Any, k: int) -> float:
    """The made-up wall's distance at warm-up step ``k``: closing in, within the range."""
    low, high = laser.range_min, laser.range_max
    start = min(1.5, low + 0.8 * (high - low))
    return max(start * (1.0 - 0.5 * k / WARM_UP_STEPS), low + 0.5 * (start - low))


def warm_up(controller: Controller, config: AgentConfig) -> None:
    """Step ``controller`` through a made-up approach (the load moving at 0.2 m/s, a wall
    ahead of each laser, :data:`WARM_UP_STEPS` periods), then reset it, so that every compiled
    kernel of a step with obstacles in view (perception, estimation, barriers, trust, the QP)
    is loaded before the agent subscribes. On a machine's first run numba compiles them, for
    seconds: longer than the simulator waits for a lockstep answer."""
    period = period_ns(config.control_hz)
    for k in range(WARM_UP_STEPS):
        t_ns = k * period
        state = LoadState(0.2 * t_ns * 1e-9, 0.0, 0.0, 0.2, 0.0, 0.0)
        scans = tuple(
            Scan(
                frame_id=laser_frame(config.name, i),
                stamp_ns=t_ns,
                ranges=_wall_ranges(las, _wall_distance(las, k)),
                angle_min=las.angle_min,
                angle_increment=las.angle_increment,
                range_min=las.range_min,
                range_max=las.range_max,
                mount=tuple(las.mount),
            )
            for i, las in enumerate(config.lasers)
        )
        controller.step(Observation(config.name, t_ns, state, scans))
    controller.reset()


def agent_kind(config: AgentConfig) -> list[Any]:
    """What decides which kernels an agent's steps meet: its role, whether it has lasers and
    whether an operator drives it (a list, as it is noted in JSON)."""
    return [config.role, bool(config.lasers), config.takes_cmd_vel]


def warm_up_kinds(configs: Iterable[AgentConfig], done: list[list[Any]] | None = None):
    """:func:`warm_up` a new controller of each kind of agent (:func:`agent_kind`) among
    ``configs`` that is not in ``done``; returns ``done`` with those kinds added (a new list
    when ``None``). The launcher's preload and precompile step both load the agents' kernels
    so."""
    done = [] if done is None else done
    for cfg in configs:
        kind = agent_kind(cfg)
        if kind not in done:
            done.append(kind)
            warm_up(make_controller(cfg), cfg)
    return done
