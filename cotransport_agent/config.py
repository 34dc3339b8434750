"""What one agent may know, validated: its own body, the load's model, its gains, its trajectory.

A controller is built from an :class:`AgentConfig` and nothing else. The scenario loader
(``cotransport_sim.scenario``) and the ROS agent node both produce one; neither can put another
agent's attachments, lasers or sensor data into it because there is no field for them.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Vec2 = tuple[float, float]
Pose2 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class CircleTrajectory(Strict):
    """p_d(t) = centre + radius (cos phi, sin phi), phi = phase + dir 2 pi t / period."""

    type: Literal["circle"]
    center: tuple[FiniteFloat, FiniteFloat] = (0.0, 0.0)
    """Centre of the circle, world frame [m]."""
    radius: PositiveFloat
    """Radius [m]."""
    period_s: PositiveFloat
    """Time of one lap [s]."""
    phase: FiniteFloat = 0.0
    """Angle phi at t = 0 [rad]."""
    direction: Literal["ccw", "cw"] = "ccw"
    """Sense of travel: counter-clockwise (REP-103 positive) or clockwise."""


class WaypointTrajectory(Strict):
    """Timed waypoints ``[t, x, y]``, joined by a C1 cubic Hermite spline (rest at both ends)."""

    type: Literal["waypoints"]
    points: list[tuple[FiniteFloat, FiniteFloat, FiniteFloat]] = Field(min_length=2)
    """``[t, x, y]`` rows: time [s] and world position [m], times strictly increasing."""

    @field_validator("points")
    @classmethod
    def _increasing_times(cls, v: list[tuple[float, float, float]]):
        ts = [p[0] for p in v]
        if any(b <= a for a, b in itertools.pairwise(ts)):
            raise ValueError("waypoint times must be strictly increasing")
        return v


Trajectory = Annotated[CircleTrajectory | WaypointTrajectory, Field(discriminator="type")]


class TimedTwist(Strict):
    """One entry of a scripted operator: from ``t`` on (until the next entry) the operator sends
    this planar Twist, in the frame ``controller.leader.cmd_vel_frame``."""

    t: NonNegFloat
    """Time from which this command holds [s]."""
    vx: FiniteFloat = 0.0
    """Linear velocity along x (Twist linear.x) [m/s]."""
    vy: FiniteFloat = 0.0
    """Linear velocity along y (Twist linear.y) [m/s]."""
    omega: FiniteFloat = 0.0
    """Yaw rate (Twist angular.z) [rad/s]."""


class ReferenceGovernor(Strict):
    """The clock of the leader's desired trajectory (beyond the paper): it runs at rate
    sigma = g(e) min(sigma_max, 1 + catch_up_per_s (t - tau)), tau the reference time, e the
    leader's own tracking error and g(e) = 1 up to ``error_free_m``, falling linearly to
    ``sigma_min`` at ``error_stop_m`` (never to 0: an obstacle standing on the path would
    hold the reference, and the team, in front of it for good). A team held back (by its
    followers at an obstacle) does not fall behind a reference that runs on, and afterwards
    catches up at up to ``sigma_max`` rather than cut a chord. The leader's own data only; it
    stays blind to obstacles."""

    enabled: bool = False
    """``true``: the reference's clock is governed; ``false``: tau = t (the paper's
    time-indexed p_d(t))."""
    error_free_m: NonNegFloat = 0.3
    """Tracking error up to which the reference runs at full rate [m]."""
    error_stop_m: PositiveFloat = 1.0
    """Tracking error at which the reference runs at its slowest [m]."""
    sigma_min: Annotated[float, Field(gt=0.0, le=1.0)] = 0.3
    """Slowest rate of the reference clock."""
    sigma_max: Annotated[float, Field(ge=1.0, le=2.0)] = 1.25
    """Fastest rate of the reference clock while it catches up (1: never catch up)."""
    catch_up_per_s: NonNegFloat = 0.25
    """How much faster the reference runs per second it is behind (until sigma_max) [1/s]."""

    @model_validator(mode="after")
    def _order(self):
        if self.error_stop_m <= self.error_free_m:
            raise ValueError("error_stop_m must exceed error_free_m")
        return self


class LeaderYield(Strict):
    """The leader gives way to the team's resistance (beyond the paper, which has the leader
    pull blindly to its bound): its own disturbance observer (``odometry_filter``) estimates
    the others' force F_o, and the part of it that opposes the leader's tracking force F_l,
    beyond the push (25) that the protocol promises, R = max(0, -(F_o - F_assist) . F_l/|F_l|),
    is the team holding the load back (a follower's barrier, or an obstacle's contact). The
    leader scales its force by s, which tends to 1 - (1 - floor) clip((R/m - onset_mps2) /
    (full_mps2 - onset_mps2), 0, 1) through a first-order lag (``fall_s`` when s falls,
    ``rise_s`` when it rises, per second, so the same at any rate). No message: what the
    leader feels through the load, as a human carrier does. It stays blind to obstacles."""

    enabled: bool = True
    """``true``: the leader's force is scaled by s (with ``law: rates`` and
    ``odometry_filter``, the only leader with an observer to feel the team; without them the
    leader has nothing to feel with and pulls blindly); ``false``: the paper's blind pull."""
    onset_mps2: NonNegFloat = 0.5
    """Resistance (as an acceleration of the load, R/m) at which the leader starts to give
    way [m/s^2]."""
    full_mps2: PositiveFloat = 1.5
    """Resistance at which the leader's force is down to ``floor`` [m/s^2]."""
    floor: Annotated[float, Field(ge=0.0, le=1.0)] = 0.25
    """The least fraction of its tracking force the leader keeps."""
    fall_s: PositiveFloat = 0.2
    """Time constant of s while it falls (the leader gives way) [s]."""
    rise_s: PositiveFloat = 1.0
    """Time constant of s while it rises (the leader takes its pull back) [s]."""

    @model_validator(mode="after")
    def _order(self):
        if self.full_mps2 <= self.onset_mps2:
            raise ValueError("full_mps2 must exceed onset_mps2")
        return self


class LeaderGains(Strict):
    """Nominal leader, eqs. (20)-(24), or (``input: cmd_vel``) a velocity-tracking leader
    driven by an operator's planar Twist (beyond the paper; docs/method.md).

    ``law: rates`` (the default, beyond the paper) gives the tracking law as rates scaled by
    the load's mass and inertia, with the desired acceleration fed forward and a bounded
    integral term; ``law: paper`` is (20)-(21) with the force gains ``kp``, ``kd``,
    ``k_theta``, ``k_omega``."""

    law: Literal["rates", "paper"] = "rates"
    """``rates``: F = m (a_d + 2 zeta omega_n e_dot + omega_n^2 e + ki int e), M = I
    (heading_omega_n^2 beta + 2 heading_zeta heading_omega_n (omega_d - omega)); ``paper``:
    the PD forces (20)-(21)."""
    omega_n: PositiveFloat = 0.9
    """Natural frequency of the position loop of ``law: rates`` [rad/s]."""
    zeta: PositiveFloat = 0.7
    """Damping ratio of the position loop of ``law: rates``."""
    ki: NonNegFloat = 0.2
    """Integral gain of ``law: rates`` [1/s^3]: removes the steady error the followers' push
    along the motion (25) would leave. Stable below 2 zeta omega_n^3."""
    integral_limit_mps2: NonNegFloat = 1.0
    """Bound on the integral term's acceleration, ki |int e| (anti-windup) [m/s^2]."""
    integral_band_m: PositiveFloat = 0.25
    """The error is integrated only while it is below this (conditional integration): the
    integral cancels the followers' steady push, and does not wind up while they hold the
    load off the path at an obstacle, which would only make the leader push harder [m]."""
    feedforward: bool = True
    """``law: rates`` feeds the desired acceleration a_d forward."""
    expected_assist_mps2: NonNegFloat = 0.5
    """The followers' push along the motion (25) the leader expects, as an acceleration of the
    load (the team's protocol, known to every member as n is; the followers' default
    ``assist_accel_mps2``): ``law: rates`` takes it off its own force, so that the team's
    push neither leaves a steady error nor needs the integral to wind up [m/s^2]."""
    heading_omega_n: PositiveFloat = 2.0
    """Natural frequency of the heading loop of ``law: rates`` [rad/s]."""
    heading_zeta: PositiveFloat = 0.9
    """Damping ratio of the heading loop of ``law: rates``."""
    governor: ReferenceGovernor = ReferenceGovernor()
    yield_to_team: LeaderYield = LeaderYield()
    """How the leader gives way to the team's resistance, felt through the load (``law:
    rates`` with ``odometry_filter`` only; elsewhere inactive)."""
    odometry_filter: bool = True
    """Track on the load state filtered by the agent's own disturbance observer
    (``estimator``, as a follower's; beyond the paper): the raw odometry's noise times the
    loop's gains is otherwise the leader's force chatter, which every follower's prediction
    then takes for the team's. ``false``: the raw odometry (the paper)."""
    estimator: EstimatorConfig = Field(default_factory=lambda: EstimatorConfig())
    """The leader's filter of its odometry (``odometry_filter``)."""

    kp: tuple[NonNegFloat, NonNegFloat] = (40.0, 40.0)
    """Position gains (x, y) of the PD force (20): F = -kp (p - p_d) - kd (v - v_d) [N/m]."""
    kd: tuple[NonNegFloat, NonNegFloat] = (30.0, 30.0)
    """Velocity gains (x, y) of (20) [N s/m]."""
    k_theta: NonNegFloat = 20.0
    """Heading gain of the moment (21) on the angle beta of (23) [N m/rad]."""
    k_omega: NonNegFloat = 15.0
    """Yaw-rate damping of the moment (21) [N m s/rad]."""
    max_point_force_n: PositiveFloat | None = None
    """Actuator bound on each attachment point's force (N): the allocated input (24) is scaled
    into it."""
    saturation: Literal["force_first", "per_point"] = "force_first"
    """How (24) is brought within ``max_point_force_n`` (beyond the paper): ``per_point``
    scales each attachment force into its octagon on its own; ``force_first`` keeps the force
    (scaled whole, its direction kept) and gives the moment what capacity remains
    (:func:`~cotransport_agent.qp.allocate_force_first`)."""
    heading_sign_from: Literal["velocity", "position"] = "velocity"
    """Vector in gamma of eq. (22): ``velocity`` uses p_d_dot (what (23) and the text intend);
    ``position`` is the literal p_d of (22)."""
    trajectory: Trajectory | None = None
    """The desired trajectory of ``input: trajectory`` (ignored with ``cmd_vel``)."""
    input: Literal["trajectory", "cmd_vel"] = "trajectory"
    """What the leader tracks: ``trajectory`` (the paper's (20)-(23)) or ``cmd_vel``, an
    operator's desired planar velocity (Twist on ``/<leader>/cmd_vel``; in-process, the
    ``cmd_vel_script``), tracked by the velocity law of ``cotransport_agent.nominal``."""
    cmd_vel_frame: Literal["load", "world"] = "load"
    """Frame of the commanded Twist: ``load`` (linear.x forward along the load's x axis, the
    teleop_twist_keyboard convention) or ``world``. angular.z is the yaw rate in both."""
    cmd_vel_timeout_s: PositiveFloat = 0.5
    """A command older than this means stop: desired velocity zero [s]."""
    cmd_vel_kv: PositiveFloat = 4.0
    """Proportional gain of the linear velocity law: F = m (kv e_v + ki int e_v) [1/s]."""
    cmd_vel_ki: NonNegFloat = 4.0
    """Integral gain of the linear velocity law (cancels the followers' steady push) [1/s^2]."""
    cmd_vel_k_omega: PositiveFloat = 4.0
    """Proportional gain of the yaw-rate law: M = I (k_omega e_w + ki_omega int e_w) [1/s]."""
    cmd_vel_ki_omega: NonNegFloat = 4.0
    """Integral gain of the yaw-rate law [1/s^2]."""
    cmd_vel_integral_limit_m: NonNegFloat = 0.5
    """Bound on the norm of the integrated linear velocity error (how far the leader keeps
    pushing to catch up with the commanded motion) [m]."""
    cmd_vel_integral_limit_rad: NonNegFloat = 0.5
    """Bound on the integrated yaw-rate error [rad]."""
    cmd_vel_script: list[TimedTwist] = Field(default_factory=list)
    """In-process runs: the operator as a list of timed Twists ``{t, vx, vy, omega}`` (times
    strictly increasing; each holds until the next, the last one to the end; before the first
    there is no command, so the leader holds still). Over ROS,
    ``python -m cotransport_agent.cmd_vel_script`` publishes it."""

    @field_validator("cmd_vel_script")
    @classmethod
    def _script_times(cls, v: list[TimedTwist]):
        if any(b.t <= a.t for a, b in itertools.pairwise(v)):
            raise ValueError("cmd_vel_script times must be strictly increasing")
        return v

    @model_validator(mode="after")
    def _integral_stable(self):
        # s^3 + 2 zeta wn s^2 + wn^2 s + ki is Hurwitz iff ki < 2 zeta wn^3 (Routh)
        if self.law == "rates" and self.ki >= 2.0 * self.zeta * self.omega_n**3:
            raise ValueError(
                f"ki must be below 2 zeta omega_n^3 = {2.0 * self.zeta * self.omega_n**3:.6g} "
                "(else the position loop with its integral is unstable)"
            )
        return self


ERROR_SCALE_DEFAULT = {"d": 0.01, "v": 0.01, "omega": 0.01}


def _complete_kinds(value: object, default: dict[str, float]) -> object:
    """A per-barrier-kind mapping given in part keeps the defaults of the kinds not given."""
    if isinstance(value, dict):
        return {**default, **value}
    return value


class EstimatorConfig(Strict):
    """Load state and team-wrench estimation from the agent's own odometry and own applied
    wrench (``cotransport_agent.estimation``; beyond the paper's Euler difference of IV-C)."""

    kind: Literal["kalman", "finite_difference"] = "kalman"
    """``kalman``: disturbance-observer Kalman filter (filtered state, others' wrench as a
    random walk); ``finite_difference``: the paper's m (v[k] - v[k-1]) / dt - F_i (eq. 38)."""
    position_std: PositiveFloat = 0.01
    """Assumed odometry noise (m): the agent's sensor model, not the simulator's noise."""
    yaw_std: PositiveFloat = 0.005
    """Assumed odometry yaw noise [rad]."""
    velocity_std: PositiveFloat = 0.02
    """Assumed odometry velocity noise [m/s]."""
    omega_std: PositiveFloat = 0.02
    """Assumed odometry yaw-rate noise [rad/s]."""
    others_accel_rw: PositiveFloat = 0.1
    """Random-walk intensity of the others' force, in load-acceleration units
    ((m/s^2)^2 per s; times m^2 for the force): the observer's bandwidth."""
    others_alpha_rw: PositiveFloat = 0.1
    """Likewise for the others' moment ((rad/s^2)^2 per s, times I^2)."""
    velocity_rw: NonNegFloat = 1e-4
    """Random walk of the load velocity ((m/s)^2 per s): unmodelled effects."""
    omega_rw: NonNegFloat = 1e-4
    """Random walk of the load yaw rate ((rad/s)^2 per s): unmodelled effects."""
    initial_others_accel_std: PositiveFloat = 1.0
    """Prior std of the others' wrench at the first step, in acceleration units [m/s^2]: about
    what the team commands (the leader's rates law gives about 1 m/s^2 for a 0.3 m, 0.6 m/s
    error; the assist 0.5). It sets the robust margins of the first few tenths of a second: at
    5 m/s^2 a team started in motion brakes against its leader until the observer has learnt
    the others' wrench (0.23 m of tracking RMSE in free space, against 0.006 m at 1 m/s^2)."""
    innovation_gate: NonNegFloat = 0.0
    """Fading memory on surprise (beyond the paper): where an axis' normalised innovation
    squared (2 degrees of freedom) exceeds this, that axis' predicted covariance is scaled by
    NIS / gate before the update, so that the filter follows what its model missed (a team
    that changes its wrench within a step) and its covariance says so. 13.8 is the chi-square
    0.999 quantile; 0: the plain filter."""
    covariance_matching_s: NonNegFloat = 0.0
    """Covariance matching (beyond the paper; Mehra 1972): each axis' reported covariance
    (the one the robust margins use) is scaled by the running mean, over this time constant,
    of that axis' normalised innovation squared per degree of freedom, where it exceeds 1: an
    odometry noisier than the assumed sensor model (or a team wrench the random walk does not
    describe) shows in the innovations, and the margins grow with it. The estimate itself is
    unchanged. 0: off [s]."""
    stabilize_team: bool = True
    """Lower the random-walk intensity (by halves) until the worst-case team prediction loop
    (every other follower reacting to one barrier, trust at psi_min) is stable."""
    loop_decay_per_s: PositiveFloat = 1.0
    """Slowest decay rate (1/s) the worst-case team loop must keep (``stabilize_team``): its
    spectral radius per step stays below exp(-loop_decay_per_s dt). The filter's own slowest
    mode decays at velocity_std / position_std (and omega_std / yaw_std), so this must be
    below both."""

    @model_validator(mode="after")
    def _decay_reachable(self):
        own = min(self.velocity_std / self.position_std, self.omega_std / self.yaw_std)
        if self.loop_decay_per_s >= own:
            raise ValueError(
                f"loop_decay_per_s must be below the filter's own slowest decay rate {own:.6g} "
                "/s (min of velocity_std / position_std and omega_std / yaw_std)"
            )
        return self


class RobustConfig(Strict):
    """Barrier margins from the estimator's uncertainty (measurement-robust CBFs, Cosner et
    al. 2021): each constraint row's bound is raised by kappa times the std of its residual."""

    kappa: NonNegFloat = 1.0
    """Number of standard deviations; 0 switches the margins off. The covariance is the
    estimator's own (from its assumed sensor model), so the margin does not grow with the
    actual noise."""
    obstacle_margin_m: NonNegFloat = 0.02
    """How far the obstacle's true surface may lie from the faces the agent's scans show it
    (its laser's range noise, a beam's quantisation); h_d keeps delta_p plus this [m]. 0: the
    scanned faces are taken as exact (the paper)."""


class TrustConfig(Strict):
    """Dynamic trust, eqs. (45)-(49)."""

    enabled: bool = True
    """``false``: no trust, psi = 1 (u = u_bar; the ``fig4a_no_trust`` ablation)."""
    initial: PositiveFloat | None = None
    """psi_i(h)[0], the trust a barrier starts with when it first appears (clamped to
    [psi_min, psi_max]); ``None``: as ``start`` says."""
    start: Literal["alone", "team"] = "alone"
    """Where trust starts when ``initial`` is not given. ``alone`` (the default, beyond the
    paper): at 1, so the agent first corrects as if alone, the safe side, and its trust rises
    only as the team shows that it shares the correction (Remark 4). ``team``: n - 1 (at least
    1), the paper's optimistic value (config/paper.yaml). From ``team``, in teams of 12 and
    more followers the correction of a barrier every follower sees starts as a lag of n - 1
    steps per follower, and the falling trust drove a growing oscillation of the team's moment
    (docs/method.md)."""
    tau_max: Annotated[float, Field(gt=0, lt=1)] = 0.2
    """Bound of |tau|; < 1 keeps every update factor 1 + tau positive."""
    error_scale: dict[Literal["d", "v", "omega"], PositiveFloat] = Field(
        default_factory=lambda: dict(ERROR_SCALE_DEFAULT)
    )
    """tau(e) = -tau_max tanh(e / scale), per barrier kind (units of that h); kinds not given
    keep their default. Used with ``error_units: barrier``."""
    error_units: Literal["barrier", "acceleration"] = "barrier"
    """Units of the prediction error e in tau (beyond the paper). ``barrier``: e in the units
    of its h, scaled by ``error_scale`` (one number per kind, tied to the control rate: a
    step's error grows with dt^r, r the row's relative degree). ``acceleration``: e divided by
    its expected size, the error an unexpected input of m ``error_accel_mps2`` on the row's
    most sensitive direction would make in one step, |L_g h| m error_accel_mps2 dt^r / r!: one
    scale, in m/s^2, for h_d, h_v and h_omega at any rate, mass and geometry."""
    error_accel_mps2: PositiveFloat = 1.0
    """The unexpected load acceleration [m/s^2] at which tau is at 76 % of tau_max
    (tanh 1), with ``error_units: acceleration``."""
    sign: Literal["decreasing", "paper_nondecreasing"] = "decreasing"
    """``decreasing``: trust falls when the system turns out less safe than predicted (the
    paper's sign rule). ``paper_nondecreasing``: the literal monotonicity of the text."""
    psi_min: PositiveFloat = 1.0
    """Lower bound of psi. A follower applies its correction divided by psi (49): at 1 it
    applies the whole correction itself, as if no teammate helped; below 1 it would apply more
    than the correction."""
    psi_max: PositiveFloat | None = None
    """Upper bound of psi; ``None`` means n - 1 (at least psi_min): no agent trusts more
    teammates than it has."""
    predict_with: Literal["qp_solution", "applied"] = "qp_solution"
    """Input in the predictive barrier value (46)/(47): the QP's safe input u_bar (so a team
    that does less than trust assumed shows up as "less safe than predicted"), or the input
    actually applied, u_bar / psi (then the prediction is self-consistent and trust only sees
    teammates changing their inputs)."""
    apply_to: Literal["increment", "input", "correction"] = "increment"
    """``input``: u = u_bar / psi (eq. 49 literally); ``correction``: u = u_nom + (u_bar -
    u_nom) / psi; ``increment``: the nominal share (``nominal_share``), and 1/psi of the
    change of safety correction the QP (solved around that share) asks for this step, so the
    team converges to the QP solution instead of to u_bar / psi (see docs/method.md)."""
    nominal_share: Literal["team", "initial", "trust"] = "team"
    """What divides the nominal assist under ``apply_to: increment``: ``team``, the teammates
    the agent expects, n - 1 (at least 1; the team's assist k_a is split over them, whatever
    barriers are engaged and whatever the trust); ``initial``, the initial trust psi[0] (the
    same as ``team`` only under ``start: team``; under ``start: alone`` psi[0] is 1 unless
    ``initial`` is set, and each follower then pushes the whole team's assist); or ``trust``,
    u_nom / psi as in (49), so that the assist grows as trust falls (in a large team that
    multiplies the push along the motion by up to n - 1; docs/method.md)."""
    update: Literal["smoothed", "paper"] = "smoothed"
    """``paper``: (48) at every step with the raw prediction error, and the aggregate (45) as
    is. ``smoothed``: the error is low-passed (``error_filter_s``), each step's factor is
    limited to [1 - ``fall_rate_per_s`` dt, 1 + ``rate_per_s`` dt], a barrier stays "actively
    enforced" for ``release_s`` after it last engaged (hysteresis), and the applied aggregate
    changes by at most as much per step."""
    error_filter_s: NonNegFloat = 0.1
    """Time constant of the low-pass on the prediction error (``smoothed``)."""
    rate_per_s: PositiveFloat = 2.0
    """Largest relative rise of psi per second (``smoothed``)."""
    fall_rate_per_s: PositiveFloat = 20.0
    """Largest relative fall of psi per second (``smoothed``): trust may drop fast (the agent
    then acts more itself, the safe direction) and recovers slowly."""
    release_s: NonNegFloat = 0.3
    """How long a barrier counts as actively enforced after it last engaged (``smoothed``)."""

    @field_validator("error_scale", mode="before")
    @classmethod
    def _all_kinds(cls, v):
        return _complete_kinds(v, ERROR_SCALE_DEFAULT)

    @model_validator(mode="after")
    def _range(self):
        if self.psi_max is not None and self.psi_min > self.psi_max:
            raise ValueError("psi_min must not exceed psi_max")
        return self


class QPConfig(Strict):
    """The safety QP (43): its solver and that solver's settings."""

    solver: Literal["daqp", "osqp"] = "daqp"
    """``daqp``: an exact dual active-set method (solves the small dense QP to machine
    precision, about 15 times faster here); ``osqp``: the persistent ADMM problem with
    polishing (``eps_abs``, ``eps_rel``, ``max_iter``, ``polish`` apply to it only)."""
    max_constraints: Annotated[int, Field(ge=2, le=512)] = 64
    """Most rows of the QP: h_v, h_omega and the nearest max_constraints - 2 distance
    barriers."""
    eps_abs: PositiveFloat = 1e-9
    """OSQP absolute tolerance [N]."""
    eps_rel: PositiveFloat = 1e-9
    """OSQP relative tolerance."""
    max_iter: Annotated[int, Field(ge=10)] = 20000
    """OSQP iteration limit."""
    polish: bool = True
    """OSQP solution polishing (an active-set refinement of the ADMM result)."""
    smoothing_s: NonNegFloat = 0.0
    """A Delta-u penalty in the cost of (43) (beyond the paper; issue: smooth forces by
    design): minimise |u - u_nom|^2 + (smoothing_s / dt) |u - u_prev|^2, u_prev the agent's
    own last input, so that without an active row the input follows the nominal through a
    first-order lag of about this time constant [s], at any control rate. The rows are kept
    exactly as before (only the cost changes). 0: the paper's cost."""


class PerceptionConfig(Strict):
    """Scan -> obstacle points -> clusters -> tracks (section IV-D)."""

    cluster_tolerance_m: PositiveFloat = 0.3
    """Returns closer than this join one cluster (one obstacle) [m]."""
    track_gate_m: PositiveFloat = 0.5
    """A cluster keeps a track's id if it comes this close to the track's last points [m]."""
    max_obstacles: Annotated[int, Field(ge=1, le=128)] = 12
    """Most tracks kept (the nearest), each with its rows (``geometry``: a row per outline
    vertex and per outline edge, or one per protected point)."""
    nearest: Literal["faces", "surface", "points"] = "faces"
    """Obstacle point of a barrier: the nearest point of the obstacle's faces as the scan
    shows them (straight faces fitted to the returns, meeting at corners, each end extended
    by half a beam spacing: the laser's noise averaged, corners kept sharp), of the scanned
    surface (the polyline through consecutive returns, continuous as the load moves, but
    cutting corners), or the nearest return (the paper's reading; it jumps from beam to
    beam)."""
    geometry: Literal["outline", "points"] = "outline"
    """Rows of a track's h_d (27): ``outline``, one per vertex of the load's outline (the
    nearest point of the obstacle's scanned surface to it) and one per edge (the obstacle's
    return nearest to it, and the edge's point nearest to that return), whose minimum is the
    exact distance between the outline and the scanned surface; ``points``, one per protected
    point (the paper's V_i of IV-D), which lets an obstacle's corner come closer than delta_p
    to an edge between two of them."""
    fusion_s: NonNegFloat = 0.1
    """``nearest: faces`` refits each face with the returns of the scans of this long ago,
    moved with the obstacle's estimated velocity: the laser's noise and the jumps of the beams
    sliding over an obstacle averaged over time [s]. 0: the current scan alone."""
    point_filter_s: NonNegFloat = 0.1
    """Time constant of each row's low-pass of its obstacle point in the world frame [s], so
    that the scans' jitter does not become force chatter; a point nearer to the load than
    predicted by more than three ``range_std`` is taken at once (danger is never delayed).
    Its prediction moves the point with the obstacle's velocity and along the face it slides
    on. 0: none, the raw nearest point."""
    obstacle_motion: Literal["tracked", "static"] = "tracked"
    """``tracked``: each obstacle's velocity is estimated from the agent's own scans
    (registration against a keyframe, a Kalman filter per track) and h_d is time-varying;
    ``static``: obstacle points are static within a step, as in the paper."""
    motion_keyframe_s: PositiveFloat = 0.5
    """Age at which a track's registration keyframe is renewed [s]."""
    motion_speed_std: PositiveFloat = 0.5
    """Prior std of a new obstacle's speed in each direction [m/s]."""
    motion_accel_std: PositiveFloat = 0.15
    """Spectral density (square root) of the white acceleration that drives an obstacle's
    velocity in its filter [m/s^2 per sqrt(Hz)]: how quickly it follows a change of speed."""
    motion_detect_accel_std: NonNegFloat = 0.05
    """The same for a second, slower filter of each track that only decides whether it moves
    (beyond the paper): its velocity estimate settles at a smaller standard deviation (about
    0.055 m/s at 0.15, 0.024 m/s at 0.05), so a slow obstacle clears the three-sigma test of
    ``speed_deadband_mps`` sooner, while the barriers keep the responsive filter's velocity.
    0: one filter decides both (the earlier default)."""
    motion_speed_time_s: PositiveFloat = 2.0
    """Time constant with which an obstacle's estimated velocity reverts to rest where nothing
    observes it [s]."""
    motion_end_gap_m: PositiveFloat = 0.08
    """An obstacle outline's end (where the next beam sees nothing) shows its motion along its
    face only where the returns there are at most this far apart [m]."""
    range_std: PositiveFloat = 0.02
    """The agent's assumed laser range noise (its sensor model) in the registration [m]."""
    speed_deadband_mps: NonNegFloat = 0.05
    """Slowest speed at which an obstacle counts as moving (and only then if its estimated
    speed is also three times its estimate's std); a static obstacle's estimation noise is
    not read as motion [m/s]."""
    motion_confirm_s: PositiveFloat = 0.2
    """How long an obstacle's estimated motion must hold before the barriers take its whole
    velocity (and how long a stop takes to be believed) [s]."""
    activation_range_m: PositiveFloat | None = None
    """Only obstacle points within this distance of the load's protected points raise a
    barrier; ``None`` uses every detection."""
    memory_s: NonNegFloat = 0.0
    """How long a static obstacle's returns are remembered (world frame) once the agent's own
    lasers no longer see them (out of the field of view or beyond range); a remembered point a
    beam now points at is forgotten at once (the scan shows what is there). Beyond the paper,
    whose barriers hold only what is in view: an obstacle that slides out of a follower's view
    past the load keeps its barrier, which covers a silent teammate's blind side, but in teams
    of 15-16 every follower then enforces it and the team's correction chatters
    (docs/method.md) [s]. 0 (default): the current scan alone, the paper's reading."""
    memory_spacing_m: PositiveFloat = 0.05
    """Remembered points are kept at least this far apart [m]."""
    memory_range_m: PositiveFloat = 1.0
    """A remembered point farther than this from the load's outline (its circumscribed
    circle) is forgotten: it raises no barrier that could act before the lasers see it
    again [m]."""
    dropout_hold_steps: Annotated[int, Field(ge=0)] = 10
    """A scan that arrives empty (a dropout: no data, not "nothing there") is replaced by that
    laser's last non-empty scan, in the world frame, for up to this many steps in a row; 0
    takes an empty scan as no obstacles."""


class FollowerGains(Strict):
    """Nominal follower (25)-(26) and the safety layer (27)-(49)."""

    safety_filter: bool = True
    """``false``: the assist law (25)-(26) alone, no QP and no trust (the ``no_safety``
    baseline: the communication-free follower of Force-ANTS, Wang and Schwager 2016)."""
    k_a: NonNegFloat = 20.0
    """Magnitude of the assistive push along the load's motion, eq. (25) [N] (with
    ``assist_accel_mps2`` unset)."""
    assist_accel_mps2: PositiveFloat | None = 0.5
    """The push (25) as the acceleration it gives the load, k_a = m assist_accel_mps2 (beyond
    the paper: the same help, and the same steady load on the leader's loop, at any mass)
    [m/s^2]; ``None``: ``k_a`` in newtons."""

    def assist_force(self, mass: float) -> float:
        """k_a of eq. (25) for a load of ``mass`` [N]."""
        return self.k_a if self.assist_accel_mps2 is None else mass * self.assist_accel_mps2

    v_smoothing: PositiveFloat = 0.05
    """F_d = k_a v / sqrt(|v|^2 + v_smoothing^2): eq. (25), smooth at v = 0."""
    delta_p: PositiveFloat = 0.5
    """Safe distance of a protected point from an obstacle: h_d = |d|^2 - delta_p^2 (27) [m]."""
    delta_v: PositiveFloat = 1.0
    """Speed limit of the load: h_v = delta_v^2 - |v|^2 (28) [m/s]."""
    delta_omega: PositiveFloat = 0.6
    """Spin limit of the load: h_omega = delta_omega^2 - omega^2 (29) [rad/s]."""
    c1: PositiveFloat = 4.0
    """Smallest |lambda_1| of the ECBF poles placed by (44): lambda_1 <= -c1 [1/s]."""
    c2: PositiveFloat = 8.0
    """Smallest |lambda_2| of the ECBF poles placed by (44): lambda_2 <= -c2 [1/s]."""
    pole_limit: PositiveFloat = 50.0
    """Bound on |lambda| from eq. (44); keeps gains finite when a ratio blows up."""
    pole_rule: Literal["recursive", "paper"] = "recursive"
    """``recursive``: lambda_2 from y_1 = h_dot - lambda_1 h of (17)-(19) (what guarantees
    forward invariance); ``paper``: the literal h_ddot / h_dot of (44)."""
    alpha_v: PositiveFloat = 2.0
    """Class-K gain of the speed barrier (relative degree 1): h_v_dot >= -alpha_v h_v [1/s]."""
    alpha_omega: PositiveFloat = 2.0
    """Class-K gain of the spin barrier: h_omega_dot >= -alpha_omega h_omega [1/s]."""
    max_point_force_n: PositiveFloat | None = None
    """Actuator bound (beyond the paper) on each attachment point's force (N)."""
    circulation_mps2: NonNegFloat = 1.5
    """A push round the nearest obstacle that keeps it on the load's right, as an acceleration
    of the load, shared by the team as the assist is (beyond the paper: it breaks the
    deadlock of a leader pulling straight at an obstacle on its path; 0: none) [m/s^2]."""
    circulation_h: PositiveFloat = 1.0
    """The circulation starts where the nearest h_d falls below this and is full at h_d = 0
    [m^2]."""
    circulation_side: Literal["right", "along_motion"] = "right"
    """Which way the circulation pushes along the nearest obstacle (beyond the paper):
    ``right`` (the default) keeps it on the load's right; ``along_motion`` does so from rest
    and otherwise pushes the way the load already slides past it (its velocity estimate,
    which every follower has): two groups of followers that each see one of two obstacles
    closing on the load from opposite sides push the same way along the gap, where "on the
    right" has them push opposite ways and squeeze the load. An option: on 229 runs it passes
    both such pinches and follower_3 frozen at 5 s, but loses four of follower_1's six faults
    and the team of 15 (219 barrier-safe against 221; docs/method.md)."""
    circulation_side_speed_mps: PositiveFloat = 0.1
    """``along_motion``: the load's speed against the "on the right" tangent at which the push
    is wholly turned round; it turns continuously (through zero at half this), so that a noisy
    estimate does not flip it from step to step [m/s]."""
    circulation_redirect: bool = False
    """Beyond the paper, with the circulation on: the others' push into the nearest obstacle
    (the prediction's estimate of their force, along the obstacle's normal, where it points
    in) is turned along the circulation's tangent, with the same weight w, divided by that
    barrier's trust (at least 1: the teammates believed to share its correction), and added to
    the follower's share of the nominal input: a blind leader's pull that the barrier would
    only cancel takes the load round the obstacle instead. Off by default: on 48 random scenes
    the median tracking RMSE falls from 1.11 to 0.93 m, but the teams of 11, 12, 15 and 16
    followers lose the spin limit (7 of their 8 runs) and two fast boxes at L2 lose h_d: 167 of
    181 runs barrier-safe against 175 (docs/robustness.md)."""
    backup_brake_s: PositiveFloat = 0.5
    """Where the QP cannot keep h_d (bounded inputs, a teammate that failed), the input is the
    one nearest a brake that would stop the load's motion in this time, kept clear of contact
    (the backup; docs/method.md) [s]."""
    estimator: EstimatorConfig = EstimatorConfig()
    robust: RobustConfig = RobustConfig()
    trust: TrustConfig = TrustConfig()
    qp: QPConfig = QPConfig()
    perception: PerceptionConfig = PerceptionConfig()


class LaserSpec(Strict):
    """A laser rangefinder mounted at ``mount = (x, y, yaw)`` in the load frame."""

    mount: tuple[FiniteFloat, FiniteFloat, FiniteFloat]
    """Pose (x [m], y [m], yaw [rad]) of the laser in the load frame."""
    fov_deg: Annotated[float, Field(gt=0, le=360)] = 180.0
    """Field of view, centred on the laser's x axis [deg]."""
    beams: Annotated[int, Field(ge=1, le=4096)] = 90
    """Beams per scan, evenly spread over the field of view."""
    range_min: NonNegFloat = 0.05
    """Shortest range it reports; closer returns read -inf (REP-117) [m]."""
    range_max: PositiveFloat = 5.0
    """Longest range; a beam with no return reads +inf [m]."""
    noise_std: NonNegFloat | None = None
    """Gaussian range noise (m); ``None`` takes ``noise.laser_range_std``."""

    @model_validator(mode="after")
    def _ranges(self):
        if self.range_min >= self.range_max:
            raise ValueError("range_min must be below range_max")
        return self

    @property
    def angle_min(self) -> float:
        """First beam's angle in the laser frame; the beams are centred on its x axis."""
        if self.beams == 1:
            return 0.0
        fov = math.radians(self.fov_deg)
        return -0.5 * fov if self.fov_deg < 360 else -math.pi

    @property
    def angle_increment(self) -> float:
        fov = math.radians(self.fov_deg)
        if self.fov_deg >= 360:
            return fov / self.beams
        return fov / (self.beams - 1) if self.beams > 1 else 0.0


LeaderGains.model_rebuild()


class LoadModel(Strict):
    """The load's rigid-body model as every agent assumes it (section II-C)."""

    mass: PositiveFloat
    inertia: PositiveFloat
    protected_points: list[tuple[FiniteFloat, FiniteFloat]] = Field(min_length=1)
    outline: list[tuple[FiniteFloat, FiniteFloat]] | None = Field(default=None, min_length=3)
    """The load's outline (polygon vertices in order, load frame) for ``perception.geometry:
    outline``; ``None``: the protected points in order."""


class AgentConfig(Strict):
    """Everything one agent's controller is built from: its own knowledge, nothing else."""

    name: str
    role: Literal["leader", "follower"]
    team_size: Annotated[int, Field(ge=1)]
    control_hz: PositiveFloat
    attachments: tuple[tuple[FiniteFloat, FiniteFloat], tuple[FiniteFloat, FiniteFloat]]
    lasers: list[LaserSpec] = Field(default_factory=list)
    load: LoadModel
    leader: LeaderGains = LeaderGains()
    follower: FollowerGains = FollowerGains()

    @field_validator("attachments")
    @classmethod
    def _distinct(cls, v):
        (ax, ay), (bx, by) = v
        if math.hypot(ax - bx, ay - by) < 1e-6:
            raise ValueError("the two attachment points coincide (eq. 24 needs two points)")
        return v

    @field_validator("follower")
    @classmethod
    def _trust_range(cls, v: FollowerGains, info):
        n = info.data.get("team_size")
        t = v.trust
        if n is not None and t.psi_max is None and t.psi_min > max(1.0, n - 1.0):
            raise ValueError(
                f"trust.psi_min must not exceed psi_max (n - 1 = {max(1, n - 1)} when "
                "psi_max is not set)"
            )
        return v

    @property
    def takes_cmd_vel(self) -> bool:
        """Whether this agent is a leader driven by an operator's ``cmd_vel``."""
        return self.role == "leader" and self.leader.input == "cmd_vel"

    @model_validator(mode="after")
    def _leader_has_trajectory(self):
        leader = self.leader
        if self.role == "leader" and leader.input == "trajectory" and leader.trajectory is None:
            raise ValueError("a leader needs controller.leader.trajectory")
        return self
