"""Load-state and team-wrench estimation (cotransport_agent.estimation).

Every check is against a reference that does not go through the code under test: the planar
load integrated in closed form under a zero-order hold, the textbook noise of a difference of
two white measurements, the Riccati recursion iterated by hand, and a direct simulation of N
followers' observers in closed loop with the true plant.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_agent.config import EstimatorConfig
from cotransport_agent.estimation import (
    FiniteDifferenceEstimator,
    KalmanEstimator,
    UnstableTeamLoop,
    make_estimator,
    measurement_noise,
    process_noise,
    stable_rw_scale,
    steady_gain,
    team_loop_radius,
    transition,
)
from cotransport_msgs_py.types import LoadState, Wrench

MASS = 20.0
INERTIA = MASS * (1.0**2 + 0.8**2) / 12.0  # the default 1 m x 0.8 m rectangle
H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# Tests whose verdict depends on the observer's bandwidth pin it; the others use the defaults.
RW_ONE = EstimatorConfig(others_accel_rw=1.0, others_alpha_rw=1.0)
HUGE_RW = EstimatorConfig(others_accel_rw=1e4, others_alpha_rw=1e4)


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def wrap(a):
    """Into [-pi, pi), like odometry reports a yaw."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


class Load:
    """The planar load: x, y, theta double integrators (mass m, inertia I) advanced in closed
    form under a zero-order hold: q+ = q + v dt + F dt^2 / (2 m), v+ = v + F dt / m."""

    def __init__(self, mass: float, inertia: float, pose, velocity) -> None:
        self.scale = np.array([mass, mass, inertia])
        self.q = np.array(pose, dtype=float)
        self.v = np.array(velocity, dtype=float)

    def step(self, wrench: np.ndarray, dt: float) -> None:
        acc = wrench / self.scale
        self.q = self.q + self.v * dt + 0.5 * acc * dt * dt
        self.v = self.v + acc * dt

    def state(self, noise: np.ndarray | None = None, wrapped: bool = False) -> LoadState:
        z = np.concatenate([self.q, self.v])
        if noise is not None:
            z = z + noise
        if wrapped:
            z[2] = wrap(z[2])
        return LoadState(*(float(c) for c in z))


def state_array(s: LoadState) -> np.ndarray:
    return np.array([s.x, s.y, s.theta, s.vx, s.vy, s.omega])


# -- the model -------------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.2, 0.05, 0.01])
def test_transition_is_the_exact_zero_order_hold(dt):
    scale = np.array([MASS, MASS, INERTIA])
    a, b = transition(dt, scale)
    for axis, s in enumerate(scale):
        expected_a = [[1.0, dt, dt * dt / (2 * s)], [0.0, 1.0, dt / s], [0.0, 0.0, 1.0]]
        np.testing.assert_allclose(a[axis], expected_a, rtol=1e-15, atol=0)
        np.testing.assert_allclose(b[axis], [dt * dt / (2 * s), dt / s, 0.0], rtol=1e-15, atol=0)


def test_noise_models_are_the_config_values():
    cfg = EstimatorConfig(velocity_rw=2e-4, omega_rw=3e-4, others_accel_rw=1.0, others_alpha_rw=4.0)
    dt, scale = 0.01, np.array([MASS, MASS, INERTIA])
    r = measurement_noise(cfg)
    for axis, (sq, sv) in enumerate([(0.01, 0.02), (0.01, 0.02), (0.005, 0.02)]):
        np.testing.assert_allclose(r[axis], np.diag([sq**2, sv**2]), rtol=1e-15)
    q = process_noise(dt, scale, cfg, rw_scale=0.5)
    for axis, (vel, acc) in enumerate([(2e-4, 1.0), (2e-4, 1.0), (3e-4, 4.0)]):
        expected = np.diag([0.0, vel * dt, 0.5 * acc * scale[axis] ** 2 * dt])
        np.testing.assert_allclose(q[axis], expected, rtol=1e-15, atol=0)


@pytest.mark.parametrize("hz", [100, 20, 5])
@pytest.mark.parametrize("rw_scale", [1.0, 1e-3])
def test_steady_gain_is_the_limit_of_the_riccati_recursion(hz, rw_scale):
    """The textbook recursion (predict, gain, Joseph update) iterated to convergence."""
    cfg = EstimatorConfig()
    dt, scale = 1.0 / hz, np.array([MASS, MASS, INERTIA])
    a, _ = transition(dt, scale)
    q, r = process_noise(dt, scale, cfg, rw_scale), measurement_noise(cfg)
    for axis in range(3):
        p, k = np.diag([1.0, 1.0, scale[axis] ** 2]), np.zeros((3, 2))
        for _ in range(20000):
            prior = a[axis] @ p @ a[axis].T + q[axis]
            k, k_old = prior @ H.T @ np.linalg.inv(H @ prior @ H.T + r[axis]), k
            ikh = np.eye(3) - k @ H
            p = ikh @ prior @ ikh.T + k @ r[axis] @ k.T
            if np.abs(k - k_old).max() <= 1e-14 * np.abs(k).max():
                break
        np.testing.assert_allclose(steady_gain(a[axis], q[axis], r[axis]), k, rtol=1e-6, atol=0)


# -- 1. exactness on noise-free zero-order-hold data -------------------------------------------
# On data that follow the filter's own model exactly (ZOH, constant others' wrench, no noise) the
# Kalman error obeys e+ = (I - K_k H) A e: linear, no input, no noise, so it decays
# geometrically. With the default tuning the slowest pole of the settled loop is exp(-2 dt) per
# step (the position/velocity consistency mode, sigma_v / sigma_q = 2 /s; the force modes are
# faster): 0.980 at 100 Hz, 0.905 at 20 Hz. Ten seconds shrink the initial error (the whole team
# wrench, since w_hat starts at 0) by e^-20 ~ 2e-9 even at that slowest rate, while rounding sits
# near 1e-12. So 1e-6 of the wrenches involved is tight (a wrong model term, e.g. dt^2 for
# dt^2/2, leaves an error proportional to the own wrench, orders of magnitude above it) with a
# wide margin for the gain's transient.
SETTLE_S = 10.0
KALMAN_RTOL = 1e-6


def settled_pole(cfg: EstimatorConfig, mass: float, inertia: float, hz: float) -> float:
    """Spectral radius of (I - K H) A with the steady-state gain, worst axis."""
    dt, scale = 1.0 / hz, np.array([mass, mass, inertia])
    a, _ = transition(dt, scale)
    q, r = process_noise(dt, scale, cfg), measurement_noise(cfg)
    poles = [
        np.abs(np.linalg.eigvals((np.eye(3) - steady_gain(a[i], q[i], r[i]) @ H) @ a[i])).max()
        for i in range(3)
    ]
    return float(max(poles))


@pytest.mark.parametrize("mass", [5.0, 20.0, 60.0])
@pytest.mark.parametrize("hz", [20, 100])
@settings(max_examples=2, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), inertia_ratio=fl(0.05, 0.3))
def test_exact_on_noise_free_zero_order_hold_data(mass, hz, seed, inertia_ratio):
    rng = np.random.default_rng(seed)
    inertia = mass * inertia_ratio
    dt_ns = 1_000_000_000 // hz
    dt = dt_ns * 1e-9
    load = Load(mass, inertia, rng.uniform(-2, 2, 3), rng.uniform(-1, 1, 3))
    others = rng.uniform(-2, 2, 3) * load.scale  # constant: up to 2 m/s^2 of team push
    kf = KalmanEstimator(EstimatorConfig(), mass, inertia, hz)
    fd = FiniteDifferenceEstimator(mass, inertia)
    previous: Wrench | None = None
    own_max = np.zeros(3)
    steps = int(SETTLE_S * hz)
    # precondition of the tolerance (comment above): the settled loop's slowest pole
    assert settled_pole(EstimatorConfig(), mass, inertia, hz) ** (steps - hz) < 1e-7
    for k in range(steps + 1):
        truth = load.state()
        est = kf.update(k * dt_ns, truth, previous)
        dif = fd.update(k * dt_ns, truth, previous)
        assert dif.state == truth
        if k == 0:
            np.testing.assert_array_equal(dif.others, np.zeros(3))
        else:  # the finite difference is exact from the second step on
            wscale = np.abs(others).max() + own_max.max()
            np.testing.assert_allclose(dif.others, others, rtol=0, atol=1e-9 * wscale)
        if k >= steps - hz:  # the last second: settled
            wscale = np.abs(others).max() + own_max.max()
            np.testing.assert_allclose(est.others, others, rtol=0, atol=KALMAN_RTOL * wscale)
            z_true, z_est = state_array(truth), state_array(est.state)
            np.testing.assert_allclose(
                z_est, z_true, rtol=0, atol=1e-9 * (1.0 + np.abs(z_true).max())
            )
        own = rng.uniform(-3, 3, 3) * load.scale  # the agent's own wrench, new every step
        own_max = np.maximum(own_max, np.abs(own))
        load.step(own + others, dt)
        previous = Wrench(*(float(c) for c in own), k * dt_ns)


# -- 2. variance reduction under odometry noise -------------------------------------------------
SIGMA = np.array([0.01, 0.01, 0.005, 0.02, 0.02, 0.02])  # x, y, theta, vx, vy, omega


@pytest.mark.parametrize(("hz", "ratio_bound"), [(100, 1 / 5), (20, 1 / 2)])
def test_kalman_cuts_the_noise_of_the_finite_difference(hz, ratio_bound):
    """White odometry noise (the estimator's own sensor model), a constant team wrench and a
    random own wrench. The finite difference's error is m (n_v[k] - n_v[k-1]) / dt: std
    sqrt(2) m sigma_v / dt. The Kalman filter's is measured and must be far smaller. At 20 Hz
    the gap is smaller (the difference spans a longer period): 0.11 with the default random walk
    of 0.1 (m/s^2)^2/s, 0.26 with 1 (m/s^2)^2/s, hence the looser bound there."""
    rng = np.random.default_rng(20240601)
    dt_ns = 1_000_000_000 // hz
    dt = dt_ns * 1e-9
    load = Load(MASS, INERTIA, [0.0, 0.0, 0.0], [0.2, -0.1, 0.1])
    others = np.array([10.0, -5.0, 1.0])
    kf = KalmanEstimator(EstimatorConfig(), MASS, INERTIA, hz)
    fd = FiniteDifferenceEstimator(MASS, INERTIA)
    err_kf, err_fd = [], []
    previous = None
    for k in range(60 * hz):
        meas = load.state(noise=rng.normal(size=6) * SIGMA, wrapped=True)
        est, dif = kf.update(k * dt_ns, meas, previous), fd.update(k * dt_ns, meas, previous)
        if k >= 2 * hz:  # past the Kalman filter's initial transient
            err_kf.append(est.others - others)
            err_fd.append(dif.others - others)
        own = rng.normal(size=3) * 0.5 * load.scale
        load.step(own + others, dt)
        previous = Wrench(*(float(c) for c in own), k * dt_ns)
    err_kf, err_fd = np.array(err_kf), np.array(err_fd)
    std_kf, std_fd = err_kf.std(axis=0), err_fd.std(axis=0)
    theory = math.sqrt(2.0) * load.scale * SIGMA[3:] / dt
    ratio = std_kf / std_fd
    print(f"{hz} Hz: std KF {std_kf}, FD {std_fd} (theory {theory}), ratio {ratio}")
    np.testing.assert_allclose(std_fd, theory, rtol=0.10)
    assert np.all(ratio <= ratio_bound), ratio
    # ... and the filter is unbiased on a constant team wrench (its error is correlated over
    # ~1 / bandwidth = 0.5 s, so its mean over 58 s has a std of about std_kf / 10).
    assert np.all(np.abs(err_kf.mean(axis=0)) < 0.3 * std_kf)


# -- 3. yaw wrap --------------------------------------------------------------------------------
def test_yaw_wrap_leaves_no_jump():
    """A load spinning at ~3 rad/s through theta = pi several times; odometry reports the yaw
    wrapped into [-pi, pi). The wrap must be invisible: the estimates equal those from the
    unwrapped yaw, track the truth, and theta stays continuous modulo 2 pi."""
    hz, mass, inertia = 100, MASS, INERTIA
    dt_ns = 1_000_000_000 // hz
    dt = dt_ns * 1e-9
    rng = np.random.default_rng(3)
    load = Load(mass, inertia, [0.5, -0.5, math.pi - 0.3], [0.1, 0.2, 3.0])
    others = np.array([4.0, -3.0, 0.8])
    wrapped_kf = KalmanEstimator(EstimatorConfig(), mass, inertia, hz)
    plain_kf = KalmanEstimator(EstimatorConfig(), mass, inertia, hz)
    fd = FiniteDifferenceEstimator(mass, inertia)
    previous = None
    thetas, crossings, prev_meas = [], 0, None
    for k in range(8 * hz):
        truth = load.state()
        meas = load.state(wrapped=True)
        assert -math.pi <= meas.theta < math.pi
        if prev_meas is not None and abs(meas.theta - prev_meas) > math.pi:
            crossings += 1
        prev_meas = meas.theta
        w = wrapped_kf.update(k * dt_ns, meas, previous)
        p = plain_kf.update(k * dt_ns, truth, previous)
        d = fd.update(k * dt_ns, meas, previous)
        # identical (to rounding of the 2 pi shifts) to the unwrapped run at every step
        np.testing.assert_allclose(w.others, p.others, rtol=0, atol=1e-9)
        assert abs(w.state.omega - p.state.omega) < 1e-11
        assert abs(wrap(w.state.theta - p.state.theta)) < 1e-11
        assert abs(wrap(w.state.theta - truth.theta)) < 1e-5
        if k >= 1:
            np.testing.assert_allclose(d.others, others, rtol=0, atol=1e-9)
        if k >= 3 * hz:  # settled: the truth, through every later crossing
            np.testing.assert_allclose(w.others, others, rtol=0, atol=1e-6)
            assert abs(w.state.omega - truth.omega) < 1e-9
        thetas.append((w.state.theta, truth.theta))
        own = np.array([1.0, 1.0, 0.2]) * rng.normal(size=3)
        load.step(own + others, dt)
        previous = Wrench(*(float(c) for c in own), k * dt_ns)
    assert crossings >= 3
    # continuous modulo 2 pi: each step turns by the true increment (~omega dt), no 2 pi jumps
    steps = wrap(np.diff(np.array(thetas), axis=0))
    np.testing.assert_allclose(steps[:, 0], steps[:, 1], rtol=0, atol=1e-5)


# -- 4. the team loop: team_loop_radius against a direct simulation ---------------------------
def observers_step(x_hat, plant, u, dt, s, k):
    """One period of the true plant (double integrator, total force = sum of every follower's
    u) and of each follower's observer (predict with its own u, correct with the steady-state
    gain k on the measured [q, q_dot]); written out by hand."""
    total = u.sum()
    plant = np.array(
        [plant[0] + dt * plant[1] + dt * dt / (2 * s) * total, plant[1] + dt / s * total]
    )
    q = x_hat[:, 0] + dt * x_hat[:, 1] + dt * dt / (2 * s) * (x_hat[:, 2] + u)
    v = x_hat[:, 1] + dt / s * (x_hat[:, 2] + u)
    pred = np.column_stack([q, v, x_hat[:, 2]])
    return pred + (plant - pred[:, :2]) @ k.T, plant


def loop_map(dt: float, s: float, k: np.ndarray, n: int, psi: float) -> np.ndarray:
    """The one-step map of the loop in (e = q - q_hat, q_dot - q_hat_dot, w_hat), built column
    by column from the direct simulation of n identical followers (plant at rest at 0: the loop
    is invariant under shifting position and velocity of the plant and every observer)."""
    m = np.zeros((3, 3))
    for j in range(3):
        basis = np.eye(3)[j]
        x_hat = np.tile([-basis[0], -basis[1], basis[2]], (n, 1))
        x_hat, plant = observers_step(x_hat, np.zeros(2), -x_hat[:, 2] / psi, dt, s, k)
        m[:, j] = [plant[0] - x_hat[0, 0], plant[1] - x_hat[0, 1], x_hat[0, 2]]
    return m


def reference_radius(dt: float, s: float, k: np.ndarray, n: int, psi: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(loop_map(dt, s, k, n, psi)))))


def simulate_loop(dt, s, k, n, psi, steps, rng):
    """n followers in closed loop with the plant from a random perturbation; returns the log of
    |(e, w_hat / s)| per step. Every 20 steps the state is re-centred on the plant (the loop's
    exact shift invariance) and rescaled (linearity), so that neither a decaying nor a growing
    perturbation runs into rounding or overflow; the scale goes into the log."""
    plant = rng.normal(size=2)
    x_hat = np.tile(plant, (n, 1)) - rng.normal(size=2) * np.array([0.05, 0.1])
    x_hat = np.column_stack([x_hat, np.full(n, rng.normal() * s)])
    log_scale, out = 0.0, []
    for step in range(steps):
        x_hat, plant = observers_step(x_hat, plant, -x_hat[:, 2] / psi, dt, s, k)
        assert np.allclose(x_hat, x_hat[0]), "identical followers stay identical"
        err = np.array([plant[0] - x_hat[0, 0], plant[1] - x_hat[0, 1], x_hat[0, 2] / s])
        norm = np.linalg.norm(err)
        out.append(log_scale + math.log(norm))
        if step % 20 == 19:
            x_hat[:, :2] -= plant
            plant = np.zeros(2)
            x_hat /= norm
            log_scale += math.log(norm)
    return np.array(out)


def gains_for(cfg: EstimatorConfig, hz: float, axis: int, rw_scale: float = 1.0):
    dt, scale = 1.0 / hz, np.array([MASS, MASS, INERTIA])
    a, _ = transition(dt, scale)
    q, r = process_noise(dt, scale, cfg, rw_scale), measurement_noise(cfg)
    return dt, scale[axis], a[axis], steady_gain(a[axis], q[axis], r[axis])


@pytest.mark.parametrize(
    ("cfg", "hz", "axis", "rw_scale", "n", "psi", "grows"),
    [
        (RW_ONE, 100, 0, 1.0, 2, 1.0, False),
        (RW_ONE, 100, 2, 1.0, 16, 1.0, False),
        (RW_ONE, 20, 0, 1.0, 8, 2.0, False),
        (RW_ONE, 20, 1, 0.125, 16, 1.0, False),
        (RW_ONE, 20, 1, 0.25, 16, 1.0, True),  # twice the intensity: unstable
        (RW_ONE, 20, 0, 1.0, 16, 1.0, True),
        (RW_ONE, 5, 0, 1.0, 2, 1.0, False),
        (RW_ONE, 5, 2, 1.0, 3, 1.0, True),
        (HUGE_RW, 100, 0, 1.0, 16, 1.0, True),
        (HUGE_RW, 100, 2, 1.0, 16, 1.0, True),
    ],
)
def test_team_loop_radius_is_the_simulated_rate(cfg, hz, axis, rw_scale, n, psi, grows):
    dt, s, a, k = gains_for(cfg, hz, axis, rw_scale)
    rho = team_loop_radius(a, k, (n - 1) / psi)
    assert (rho > 1.0) == grows, rho
    logs = simulate_loop(dt, s, k, n, psi, 1200, np.random.default_rng(n))
    assert (logs[-1] > logs[0] + 5.0) if grows else (logs[-1] < logs[0] - 5.0)
    late = logs[len(logs) // 2 :]
    slope = np.polyfit(np.arange(len(late)), late, 1)[0]  # log of the per-step factor
    print(f"{hz} Hz n={n} psi={psi}: radius {rho:.6f}, simulated {math.exp(slope):.6f}")
    assert math.exp(slope) == pytest.approx(rho, rel=0.01)
    assert slope == pytest.approx(math.log(rho), rel=0.03)


@settings(max_examples=60, deadline=None)
@given(
    hz=st.sampled_from([5, 10, 20, 50, 100, 250]),
    axis=st.integers(0, 2),
    log_rw=fl(-4.0, 4.0),
    n=st.integers(1, 20),
    psi=fl(0.3, 5.0),
)
def test_team_loop_radius_is_the_spectral_radius_of_the_simulated_loop(hz, axis, log_rw, n, psi):
    cfg = EstimatorConfig(others_accel_rw=10.0**log_rw, others_alpha_rw=10.0**log_rw)
    dt, s, a, k = gains_for(cfg, hz, axis)
    rho = team_loop_radius(a, k, (n - 1) / psi)
    assert rho == pytest.approx(reference_radius(dt, s, k, n, psi), rel=1e-9)


# -- 5. stable_rw_scale and make_estimator -----------------------------------------------------
def worst_radius(cfg, hz, n, psi, factor):
    """The worst axis' loop radius (reference_radius) with the random walk scaled by factor."""
    out = 0.0
    for axis in range(3):
        dt, s, _, k = gains_for(cfg, hz, axis, factor)
        out = max(out, reference_radius(dt, s, k, n, psi))
    return out


@pytest.mark.parametrize("hz", [100, 20, 5])
@pytest.mark.parametrize("n", range(2, 17))
def test_stable_rw_scale_is_the_largest_stable_power_of_two(request, hz, n):
    """n followers react to the same barrier (loop gain n - 1 at psi_min = 1), default tuning.

    Where no factor 1, 1/2, ..., 2^-39 meets the bound (the reference radius is not monotone in
    the factor: too much intensity destabilises the loop, too little makes the w mode as slow as
    a frozen observer, radius -> 1), stable_rw_scale raises UnstableTeamLoop (it used to return
    the factor of smallest radius: a nearly frozen observer whose sigma, and so the robust
    margins, vanish)."""
    cfg = EstimatorConfig()
    limit = math.exp(-cfg.loop_decay_per_s / hz)
    scale = np.array([MASS, MASS, INERTIA])
    scan = [worst_radius(cfg, hz, n, 1.0, 2.0**-j) for j in range(40)]
    if not any(r < limit for r in scan):
        with pytest.raises(UnstableTeamLoop, match="best spectral radius"):
            stable_rw_scale(cfg, scale, 1.0 / hz, float(n - 1))
        return
    factor = stable_rw_scale(cfg, scale, 1.0 / hz, float(n - 1))
    radius = worst_radius(cfg, hz, n, 1.0, factor)
    assert 0.0 < factor <= 1.0
    assert math.log2(factor) == round(math.log2(factor))
    assert radius < limit
    if factor < 1.0:
        assert worst_radius(cfg, hz, n, 1.0, 2.0 * factor) >= limit


def test_make_estimator_picks_the_kind_and_the_team_scale():
    cfg = RW_ONE
    assert isinstance(
        make_estimator(cfg.model_copy(update={"kind": "finite_difference"}), MASS, INERTIA, 100),
        FiniteDifferenceEstimator,
    )
    alone = make_estimator(cfg, MASS, INERTIA, 20)
    assert isinstance(alone, KalmanEstimator)
    assert alone.rw_scale == 1.0
    # 15 reacting others at 20 Hz with trust down to 0.5: loop gain 30
    team = make_estimator(cfg, MASS, INERTIA, 20, reacting_others=15, psi_min=0.5)
    assert isinstance(team, KalmanEstimator)
    expected = stable_rw_scale(cfg, np.array([MASS, MASS, INERTIA]), 0.05, 30.0)
    assert team.rw_scale == expected < 1.0
    assert worst_radius(cfg, 20, 31, 1.0, team.rw_scale) < math.exp(-cfg.loop_decay_per_s / 20)
    off = cfg.model_copy(update={"stabilize_team": False})
    assert make_estimator(off, MASS, INERTIA, 20, reacting_others=15, psi_min=0.5).rw_scale == 1.0


# -- 6. reset --------------------------------------------------------------------------------
def feed(est, load: Load, rng, start: int, count: int):
    """count noisy steps at 100 Hz with a random own wrench; the measurements and estimates."""
    out = []
    for k in range(start, start + count):
        meas = load.state(rng.normal(size=6) * SIGMA)
        own = Wrench(*(float(c) for c in rng.normal(size=3) * 5.0), k * 10_000_000)
        out.append((meas, est.update(k * 10_000_000, meas, own)))
        load.step(own.as_array() + np.array([3.0, 1.0, 0.5]), 0.01)
    return out


@pytest.mark.parametrize("kind", ["kalman", "finite_difference"])
def test_reset_forgets_history(kind):
    """After reset() an estimator behaves exactly like a new one, even though the next stamp
    continues the old sequence."""
    cfg = EstimatorConfig(kind=kind)
    used = make_estimator(cfg, MASS, INERTIA, 100)
    feed(
        used,
        Load(MASS, INERTIA, [1.0, 2.0, 0.3], [0.5, -0.2, 0.4]),
        np.random.default_rng(1),
        0,
        50,
    )
    used.reset()
    pose, vel = [-1.0, 0.5, -2.0], [0.0, 0.3, -0.6]
    after = feed(used, Load(MASS, INERTIA, pose, vel), np.random.default_rng(2), 50, 20)
    fresh = make_estimator(cfg, MASS, INERTIA, 100)
    new = feed(fresh, Load(MASS, INERTIA, pose, vel), np.random.default_rng(2), 50, 20)
    for (_, a), (_, b) in zip(after, new, strict=True):
        assert a.state == b.state
        np.testing.assert_array_equal(a.others, b.others)
        np.testing.assert_array_equal(a.cov, b.cov)
    # the first estimate after a reset: the measurement as is, nobody else pushing, the prior
    meas, first = after[0]
    assert first.state == meas
    np.testing.assert_array_equal(first.others, np.zeros(3))
    if kind == "kalman":
        prior = np.array([[0.01**2, 0.02**2], [0.01**2, 0.02**2], [0.005**2, 0.02**2]])
        for axis, s in enumerate([MASS, MASS, INERTIA]):
            expected = np.diag([*prior[axis], (cfg.initial_others_accel_std * s) ** 2])
            np.testing.assert_allclose(first.cov[axis], expected, rtol=1e-15, atol=0)
    else:
        assert not first.has_covariance


# -- fading memory on surprise (innovation_gate) -----------------------------------------------
def test_innovation_nis_is_the_textbook_quadratic_form():
    """_innovation_nis against nu' S^-1 nu written out with numpy (predict, innovate, solve)."""
    from cotransport_agent.estimation import _innovation_nis

    rng = np.random.default_rng(3)
    dt = 0.01
    scale = np.array([MASS, MASS, INERTIA])
    a, b = transition(dt, scale)
    cfg = EstimatorConfig()
    q, r = process_noise(dt, scale, cfg), measurement_noise(cfg)
    x = rng.normal(0.0, 1.0, (3, 3))
    m = rng.normal(0.0, 0.1, (3, 3, 3))
    p = np.einsum("aij,akj->aik", m, m) + 1e-6 * np.eye(3)
    y = rng.normal(0.0, 1.0, (3, 2))
    own = rng.normal(0.0, 5.0, 3)
    got = _innovation_nis(x, p, y, a, b, own, q, r)
    for ax in range(3):
        pp = a[ax] @ p[ax] @ a[ax].T + q[ax]
        nu = y[ax] - H @ (a[ax] @ x[ax] + b[ax] * own[ax])
        if ax == 2:
            nu[0] = wrap(nu[0])
        s = H @ pp @ H.T + r[ax]
        assert got[ax] == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-9)


def _jump_run(config: EstimatorConfig, steps: int = 60):
    """Noise-free ZOH data at 100 Hz: the others' wrench constant for 3 s, then it jumps (the
    moment by 100 N m, the force by 50 N); the estimate's moment error at each step after."""
    dt_ns = 10_000_000
    load = Load(MASS, INERTIA, [0.0, 0.0, 0.0], [0.2, 0.0, 0.0])
    kf = KalmanEstimator(config, MASS, INERTIA, 100)
    others = np.array([5.0, -3.0, 1.0])
    errors, previous = [], None
    for k in range(300 + steps):
        if k == 300:
            others = others + np.array([50.0, 0.0, 100.0])
        est = kf.update(k * dt_ns, load.state(), previous)
        if k > 300:
            errors.append(abs(est.others[2] - others[2]))
        load.step(others, 0.01)
        previous = Wrench(0.0, 0.0, 0.0, k * dt_ns)
    return np.array(errors), kf


def test_a_gated_filter_equals_the_plain_one_while_its_model_holds():
    """Before the jump (a constant wrench, noise-free) no innovation exceeds the gate: the
    gated filter's estimate is the plain filter's, bit for bit."""
    plain = KalmanEstimator(EstimatorConfig(), MASS, INERTIA, 100)
    gated = KalmanEstimator(EstimatorConfig(innovation_gate=13.8), MASS, INERTIA, 100)
    load = Load(MASS, INERTIA, [0.0, 0.0, 0.0], [0.2, 0.0, 0.0])
    previous = None
    for k in range(300):
        a = plain.update(k * 10_000_000, load.state(), previous)
        b = gated.update(k * 10_000_000, load.state(), previous)
        assert a.state == b.state
        np.testing.assert_array_equal(a.others, b.others)
        np.testing.assert_array_equal(a.cov, b.cov)
        load.step(np.array([5.0, -3.0, 1.0]), 0.01)
        previous = Wrench(0.0, 0.0, 0.0, k * 10_000_000)


def test_a_gated_filter_follows_a_jump_of_the_team_wrench_faster():
    """After the jump the gate opens: the moment error a quarter second on is less than half
    the plain filter's, and smaller summed over that quarter second."""
    plain_err, _ = _jump_run(EstimatorConfig())
    gated_err, _ = _jump_run(EstimatorConfig(innovation_gate=13.8))
    assert gated_err[25] < 0.5 * plain_err[25], (gated_err[25], plain_err[25])
    assert gated_err[:25].sum() < plain_err[:25].sum()


# -- covariance matching (covariance_matching_s) ------------------------------------------------
def _noisy_run(config: EstimatorConfig, factor: float, steps: int = 600, seed: int = 5):
    """100 Hz odometry of a load under a constant wrench, with white noise ``factor`` times the
    estimator's assumed sensor model; the estimator and each step's estimate."""
    dt_ns = 10_000_000
    rng = np.random.default_rng(seed)
    load = Load(MASS, INERTIA, [0.0, 0.0, 0.0], [0.2, 0.0, 0.0])
    kf = KalmanEstimator(config, MASS, INERTIA, 100)
    std = factor * np.array(
        [config.position_std, config.position_std, config.yaw_std,
         config.velocity_std, config.velocity_std, config.omega_std]
    )  # fmt: skip
    out, previous = [], None
    for k in range(steps):
        out.append(kf.update(k * dt_ns, load.state(rng.normal(0.0, 1.0, 6) * std), previous))
        load.step(np.array([5.0, -3.0, 1.0]), 0.01)
        previous = Wrench(0.0, 0.0, 0.0, k * dt_ns)
    return kf, out


def test_covariance_matching_off_and_on_give_the_same_estimate():
    """The matching scales only the reported covariance: the estimate is the plain filter's,
    bit for bit, and with it off the covariance too."""
    _, plain = _noisy_run(EstimatorConfig(), 2.0)
    _, matched = _noisy_run(EstimatorConfig(covariance_matching_s=0.5), 2.0)
    _, off = _noisy_run(EstimatorConfig(covariance_matching_s=0.0), 2.0)
    for a, b, c in zip(plain, matched, off, strict=True):
        assert a.state == b.state == c.state
        np.testing.assert_array_equal(a.others, b.others)
        np.testing.assert_array_equal(a.cov, c.cov)


def test_covariance_matching_is_the_running_mean_of_the_nis():
    """nis_mean is the exponential mean (time constant covariance_matching_s) of the
    innovations' NIS per degree of freedom, written out here with the textbook kernel; the
    reported covariance is the plain one times max(nis_mean, 1) per axis."""
    from cotransport_agent.estimation import _innovation_nis

    cfg = EstimatorConfig(covariance_matching_s=0.5)
    plain = KalmanEstimator(EstimatorConfig(), MASS, INERTIA, 100)
    kf = KalmanEstimator(cfg, MASS, INERTIA, 100)
    gain = 1.0 - math.exp(-0.01 / 0.5)
    rng = np.random.default_rng(2)
    load = Load(MASS, INERTIA, [0.0, 0.0, 0.0], [0.2, 0.0, 0.0])
    mean, previous = np.ones(3), None
    for k in range(300):
        y = load.state(rng.normal(0.0, 0.02, 6))
        if k > 0:
            a, b = transition(0.01, kf.scale)
            q = process_noise(0.01, kf.scale, cfg, kf.rw_scale)
            own = np.zeros(3)
            obs = np.array([[y.x, y.vx], [y.y, y.vy], [y.theta, y.omega]])
            nis = _innovation_nis(kf.x, kf.p, obs, a, b, own, q, kf.r)
            mean = mean + gain * (0.5 * nis - mean)
        est = kf.update(k * 10_000_000, y, previous)
        ref = plain.update(k * 10_000_000, y, previous)
        np.testing.assert_allclose(kf.nis_mean, mean, rtol=1e-12)
        np.testing.assert_allclose(
            est.cov, ref.cov * np.maximum(mean, 1.0)[:, None, None], rtol=1e-12
        )
        load.step(np.array([5.0, -3.0, 1.0]), 0.01)
        previous = Wrench(0.0, 0.0, 0.0, k * 10_000_000)


def test_covariance_matching_reads_the_odometry_noise_it_was_not_told():
    """Odometry as noisy as the sensor model: the mean NIS per degree of freedom stays near 1
    and the covariance as it is. Twice as noisy: near 4 on every axis (the innovations are
    dominated by the measurement noise, 4 times the assumed variance); the plain filter's error
    of the others' wrench grows by half against a covariance that does not move, while the
    matched covariance grows with the innovations: the normalised error is then within the
    plain filter's under its own sensor model, on the careful side."""
    truth = np.array([5.0, -3.0, 1.0])

    def rms(out):
        r = np.array([(e.others - truth) / np.sqrt(e.cov[:, 2, 2]) for e in out[500:]])
        return np.sqrt(np.mean(r**2, axis=0))

    cfg = EstimatorConfig(covariance_matching_s=0.5)
    kf1, matched1 = _noisy_run(cfg, 1.0, steps=2000)
    kf2, matched2 = _noisy_run(cfg, 2.0, steps=2000)
    _, plain1 = _noisy_run(EstimatorConfig(), 1.0, steps=2000)
    _, plain2 = _noisy_run(EstimatorConfig(), 2.0, steps=2000)
    assert np.all(np.abs(kf1.nis_mean - 1.0) < 0.35), kf1.nis_mean
    assert np.all((kf2.nis_mean > 2.5) & (kf2.nis_mean < 6.0)), kf2.nis_mean
    base = rms(plain1)
    assert np.all(rms(plain2) / base > 1.4), rms(plain2) / base  # measured 1.5
    # the whole P scaled by the NIS (x4) over-covers an error that grew by 1.5: measured 0.76,
    # on the careful side, where the plain filter is optimistic by 1.5
    assert np.all((rms(matched2) / base > 0.6) & (rms(matched2) / base < 1.1)), rms(matched2)
    assert np.all(np.abs(rms(matched1) / base - 1.0) < 0.2), rms(matched1) / base
