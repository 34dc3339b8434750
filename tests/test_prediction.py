"""Zeroth-order prediction of the rest of the team, section IV-C, eqs. (34)-(41).

Under a zero-order hold and noise-free measurements, what an agent infers about the others from
its own measured load state and its own previous wrench is exactly the others' previous wrench.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.allocation import wrench_of
from cotransport_agent.prediction import ZerothOrderPredictor, f_vector, g_matrix, state_vector
from cotransport_msgs_py.types import LoadState, Wrench
from cotransport_sim.scenario import scenario_from_dict
from cotransport_sim.world import World

ATTACH = [
    ((0.5, 0.15), (0.5, -0.15)),
    ((0.15, 0.4), (-0.15, 0.4)),
    ((-0.5, 0.15), (-0.5, -0.15)),
]


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def rot(theta: float, p) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


def assert_recovers(others: np.ndarray, expected: np.ndarray, scale: float) -> None:
    """Equal to 1e-9 relative to the size of the wrenches involved."""
    np.testing.assert_allclose(others, expected, rtol=0, atol=1e-9 * max(scale, 1.0))


# -- with the simulated world (exact ZOH integration) ------------------------------------------
def world_for(mass: float, initial: dict[str, float]) -> World:
    data = {
        "timing": {"control_hz": 100, "physics_hz": 1000},
        "load": {
            "shape": {"type": "rectangle", "width": 1.0, "height": 0.8},
            "mass": mass,
            "initial": initial,
        },
        "agents": [{"role": "follower", "attachments": [list(p) for p in a]} for a in ATTACH],
    }
    return World(scenario_from_dict(data))


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), mass=fl(2.0, 40.0))
def test_each_agent_recovers_the_others_previous_wrench_in_the_world(seed, mass):
    rng = np.random.default_rng(seed)
    initial = {"vx": 0.3, "vy": -0.2, "omega": 0.4, "theta": 0.3}
    world = world_for(mass, initial)
    names = world.names
    load = world.scenario.load_model()
    predictors = {
        n: ZerothOrderPredictor(a1, a2, load.mass, load.inertia)
        for n, (a1, a2) in zip(names, ATTACH, strict=True)
    }
    readings = world.readings()
    previous: dict[str, Wrench | None] = dict.fromkeys(names)
    for k in range(25):
        applied = {}
        for n, (a1, a2) in zip(names, ATTACH, strict=True):
            r = readings[n]
            pd = predictors[n].update(r.stamp_ns, r.odom, previous[n])
            if k == 0:
                np.testing.assert_array_equal(pd.others, np.zeros(3))
            else:
                expected = sum(previous[j].as_array() for j in names if j != n)
                scale = sum(np.abs(previous[j].as_array()).sum() for j in names)
                assert_recovers(pd.others, expected, scale)
            # this agent's input for the period, at its attachments rotated by its own theta
            u = rng.uniform(-15, 15, size=4)
            r1, r2 = rot(r.odom.theta, a1), rot(r.odom.theta, a2)
            np.testing.assert_allclose(pd.r1, r1, atol=1e-12)
            np.testing.assert_allclose(pd.r2, r2, atol=1e-12)
            fx, fy, mz = wrench_of(u, r1, r2)
            applied[n] = Wrench(float(fx), float(fy), float(mz), r.stamp_ns)
        readings = world.step(applied)
        previous = applied


# -- with an independent exact integrator (constant acceleration per period) -------------------
@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    mass=fl(0.5, 50.0),
    inertia=fl(0.1, 20.0),
    hz=st.sampled_from([20, 50, 100, 250]),
)
def test_prediction_exact_under_zero_order_hold(seed, mass, inertia, hz):
    rng = np.random.default_rng(seed)
    dt_ns = 1_000_000_000 // hz
    dt = dt_ns * 1e-9
    p = rng.uniform(-2, 2, size=3)  # x, y, theta
    v = rng.uniform(-1, 1, size=3)  # vx, vy, omega
    preds = [ZerothOrderPredictor(a1, a2, mass, inertia) for a1, a2 in ATTACH]
    prev: list[np.ndarray | None] = [None] * 3
    for k in range(15):
        state = LoadState(p[0], p[1], p[2], v[0], v[1], v[2])
        wrenches = []
        for i, pr in enumerate(preds):
            own = None if prev[i] is None else Wrench(*prev[i])
            pd = pr.update(k * dt_ns, state, own)
            if k == 0:
                np.testing.assert_array_equal(pd.others, np.zeros(3))
            else:
                expected = sum(prev[j] for j in range(3) if j != i)
                assert_recovers(pd.others, expected, sum(np.abs(w).sum() for w in prev))
            wrenches.append(rng.uniform(-30, 30, size=3))
        acc = sum(wrenches) / np.array([mass, mass, inertia])
        p = p + v * dt + 0.5 * acc * dt * dt
        v = v + acc * dt
        prev = wrenches


def test_first_step_predicts_zero_and_reset_forgets():
    pr = ZerothOrderPredictor((0.5, 0.1), (0.5, -0.1), 10.0, 2.0)
    s0 = LoadState(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    pd = pr.update(0, s0, Wrench(5.0, 5.0, 5.0))
    np.testing.assert_array_equal(pd.others, np.zeros(3))
    # 0.1 s later the velocity grew by 0.5 m/s in x: m a = 50 N of which 20 N were our own
    s1 = LoadState(0.1, 0.0, 0.0, 1.5, 0.0, 0.0)
    pd = pr.update(100_000_000, s1, Wrench(20.0, 0.0, 0.0))
    np.testing.assert_allclose(pd.others, [30.0, 0.0, 0.0], atol=1e-9)
    pr.reset()
    pd = pr.update(200_000_000, s1, Wrench(20.0, 0.0, 0.0))
    np.testing.assert_array_equal(pd.others, np.zeros(3))


# -- f_hat and g_hat, eqs. (40)-(41) -----------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    state=st.tuples(*[fl(-3, 3)] * 6),
    others=st.tuples(fl(-50, 50), fl(-50, 50), fl(-20, 20)),
    a1=st.tuples(fl(-1, 1), fl(-1, 1)),
    a2=st.tuples(fl(-1, 1), fl(-1, 1)),
    mass=fl(0.5, 50.0),
    inertia=fl(0.1, 20.0),
)
def test_f_hat_and_g_hat_are_eqs_40_41(state, others, a1, a2, mass, inertia):
    assume(math.dist(a1, a2) > 1e-3)
    s = LoadState(*state)
    z = state_vector(s)
    np.testing.assert_array_equal(z, [s.x, s.vx, s.y, s.vy, s.theta, s.omega])
    others = np.array(others)
    f = f_vector(z, others, mass, inertia)
    expected_f = [s.vx, others[0] / mass, s.vy, others[1] / mass, s.omega, others[2] / inertia]
    np.testing.assert_allclose(f, expected_f, rtol=1e-12, atol=0)
    g, r1, r2 = g_matrix(s.theta, np.array(a1), np.array(a2), mass, inertia)
    r1x, r1y = rot(s.theta, a1)
    r2x, r2y = rot(s.theta, a2)
    np.testing.assert_allclose(r1, [r1x, r1y], atol=1e-12)
    np.testing.assert_allclose(r2, [r2x, r2y], atol=1e-12)
    expected_g = np.array(
        [
            [0, 0, 0, 0],
            [1 / mass, 1 / mass, 0, 0],
            [0, 0, 0, 0],
            [0, 0, 1 / mass, 1 / mass],
            [0, 0, 0, 0],
            [-r1y / inertia, -r2y / inertia, r1x / inertia, r2x / inertia],
        ]
    )
    np.testing.assert_allclose(g, expected_g, rtol=1e-12, atol=1e-15)

    # The predictor hands out the same model: z, f_hat(others), g_hat(theta).
    pr = ZerothOrderPredictor(a1, a2, mass, inertia)
    pd = pr.update(0, s, None)
    np.testing.assert_array_equal(pd.z, z)
    np.testing.assert_allclose(pd.f_hat, f_vector(z, np.zeros(3), mass, inertia), atol=0)
    np.testing.assert_allclose(pd.g_hat, expected_g, rtol=1e-12, atol=1e-15)
    assert (pd.mass, pd.inertia) == (mass, inertia)
    np.testing.assert_array_equal(pd.b_force, [[1, 1, 0, 0], [0, 0, 1, 1]])
    np.testing.assert_allclose(pd.b_moment, [-r1y, -r2y, r1x, r2x], atol=1e-12)


def test_predicted_model_matches_the_next_period():
    """z_dot = f_hat + g_hat u with the predicted others and the agent's own u reproduces the
    load's acceleration when the others repeat their wrench (eq. 34)."""
    mass, inertia = 8.0, 1.5
    a1, a2 = (0.4, 0.2), (0.4, -0.2)
    pr = ZerothOrderPredictor(a1, a2, mass, inertia)
    others = np.array([3.0, -2.0, 0.7])
    s0 = LoadState(0.0, 0.0, 0.2, 0.1, 0.0, 0.0)
    pr.update(0, s0, None)
    own_u = np.array([1.0, 2.0, -1.0, 0.5])
    r1, r2 = rot(0.2, a1), rot(0.2, a2)
    own = wrench_of(own_u, r1, r2)
    acc = (others + own) / np.array([mass, mass, inertia])
    dt = 0.01
    s1 = LoadState(0.0, 0.0, 0.2, 0.1 + acc[0] * dt, acc[1] * dt, acc[2] * dt)
    pd = pr.update(10_000_000, s1, Wrench(*own))
    np.testing.assert_allclose(pd.others, others, atol=1e-9)
    u = np.array([-2.0, 0.0, 1.0, 1.0])
    zdot = pd.f_hat + pd.g_hat @ u
    expected = (others + wrench_of(u, pd.r1, pd.r2)) / np.array([mass, mass, inertia])
    assert zdot[[1, 3, 5]] == pytest.approx(expected, abs=1e-9)
    assert zdot[[0, 2, 4]] == pytest.approx([s1.vx, s1.vy, s1.omega], abs=1e-15)
