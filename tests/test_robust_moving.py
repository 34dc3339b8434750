"""Margins of the sliding and moving h_d rows (cotransport_agent.robust).

``distance_sensitivity`` with an obstacle velocity and the sliding tangents is checked entry by
entry against central finite differences of the row residual
r = h_ddot(u) + k1 h_dot + k0 h computed with the barrier function itself
(``distance_barriers``), under the conventions of tests/test_robust.py:

- the obstacle point is measured relative to the load, o = c + R(theta) o_b, so it moves with a
  perturbed pose but not with a perturbed velocity or team wrench;
- the obstacle face's tangent is measured in the same scan, so it turns with theta too:
  t_o = R(theta) t_b_obs; the load edge's tangent is fixed in the load frame;
- the obstacle's velocity is its own track's estimate: held fixed;
- the input's moment arms are held at the unperturbed theta (the closed form holds the own
  input's wrench fixed; the omitted term is checked to be the one of tests/test_robust.py).

Velocities are drawn with d . v_o >= 0.05 |d| (approaching), so that the barrier's rule that
drops a receding part does not bind anywhere near the perturbed states.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cotransport_agent.barrier import distance_barriers
from cotransport_agent.robust import (
    distance_sensitivity,
    margins,
    omega_sensitivity,
    row_margins,
    velocity_sensitivity,
)
from tests.test_robust import (
    RTOL,
    arm_work,
    dynamics,
    fd_sensitivity,
    fl,
    rot,
    setups,
)
from tests.test_sliding import perp


def unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


@st.composite
def moving_rows(draw):
    """One row: body point, obstacle offset o_b (load frame), obstacle velocity (world, as
    (along d >= 0.05, across d)), the obstacle face's tangent in the load frame and the load
    edge's tangent (each a unit vector or zero), delta_p and ECBF gains k0, k1."""
    point = np.array([draw(fl(-1.5, 1.5)), draw(fl(-1.5, 1.5))])
    offset = np.array([draw(fl(-6, 6)), draw(fl(-6, 6))])
    assume(np.hypot(*(point - offset)) > 0.1)
    speed = (draw(fl(0.05, 2.0)), draw(fl(-2.0, 2.0)))
    t_obs = draw(st.one_of(st.just(None), fl(-math.pi, math.pi)))
    t_body = draw(st.one_of(st.just(None), fl(-math.pi, math.pi)))
    l1, l2 = draw(fl(-20, -0.1)), draw(fl(-20, -0.1))
    return (
        point,
        offset,
        speed,
        np.zeros(2) if t_obs is None else unit(t_obs),
        np.zeros(2) if t_body is None else unit(t_body),
        draw(fl(0.05, 1.0)),
        l1 * l2,
        -(l1 + l2),
    )


def world_velocity(z, point, offset, speed) -> np.ndarray:
    """The obstacle's velocity: ``speed[0]`` towards the load's point along d (approaching),
    ``speed[1]`` across it, at the unperturbed state (then held fixed)."""
    d = rot(z[4], point - offset)
    e = d / np.hypot(*d)
    return speed[0] * e + speed[1] * perp(e)


def residual_of(row, v_o, u, mass, inertia, a1, a2):
    point, offset, _, t_obs, t_body, delta_p, k0, k1 = row

    def residual(zz, oo, arms):
        pd = dynamics(zz, oo, mass, inertia, a1, a2, arms)
        obstacle = zz[[0, 2]] + rot(zz[4], offset)  # measured relative to the load
        t_o = rot(zz[4], t_obs)  # the face is measured in the same scan: it turns along
        bar = distance_barriers(
            pd, point[None], obstacle[None], delta_p, ["d"], v_o[None], t_o[None], t_body[None]
        )[0]
        return bar.top_derivative(u) + k1 * bar.lf + k0 * bar.h

    return residual


def row_scale(z, others, mass, inertia, u, row, v_o) -> float:
    point, offset, _, _, _, _, k0, k1 = row
    dist = np.hypot(*(point - offset))
    arm = np.hypot(*point)
    speed = np.hypot(z[1], z[3]) + abs(z[5]) * arm + np.hypot(*v_o) + abs(z[5]) * dist
    acc = (np.abs(others[:2]).sum() + 2 * np.abs(u).sum()) / mass
    alpha = (abs(others[2]) + 2 * np.abs(u).sum()) / inertia
    h_ddot = 6 * speed**2 + 2 * dist * (acc + alpha * arm + z[5] ** 2 * arm)
    return h_ddot + k1 * 2 * dist * speed + k0 * dist * dist


def closed_form(pd, z, rows, u):
    points = np.array([r[0] for r in rows])
    obstacles = np.array([z[[0, 2]] + rot(z[4], r[1]) for r in rows])
    velocity = np.array([world_velocity(z, r[0], r[1], r[2]) for r in rows])
    t_o = np.array([rot(z[4], r[3]) for r in rows])
    t_b = np.array([r[4] for r in rows])
    k0, k1 = np.array([r[6] for r in rows]), np.array([r[7] for r in rows])
    sens = distance_sensitivity(pd, points, obstacles, u, k0, k1, velocity, t_o, t_b)
    return sens, points, obstacles, velocity, t_o, t_b, k0, k1


@settings(max_examples=100, deadline=None)
@given(setup=setups(), row=moving_rows())
def test_moving_sliding_sensitivity_is_the_derivative_of_the_row(setup, row):
    z, others, mass, inertia, a1, a2, u = setup
    pd = dynamics(z, others, mass, inertia, a1, a2)
    sens, *_ = closed_form(pd, z, [row], u)
    v_o = world_velocity(z, row[0], row[1], row[2])
    residual = residual_of(row, v_o, u, mass, inertia, a1, a2)
    scale = row_scale(z, others, mass, inertia, u, row, v_o)
    held = fd_sensitivity(residual, z, others, hold_arms=True)
    np.testing.assert_allclose(sens[0], held, rtol=RTOL, atol=RTOL * (1.0 + scale))
    # the pose does not enter through the position (the obstacle is measured from the load)
    assert np.all(sens[0, :2, 0] == 0.0)
    # with the input's arms rotating too, the only difference is the omitted theta term
    d = rot(z[4], row[0] - row[1])
    jr = perp(rot(z[4], row[0]))
    omitted = np.zeros((3, 3))
    omitted[2, 0] = -2.0 * float(d @ jr) / inertia * arm_work(pd, u)
    full = fd_sensitivity(residual, z, others, hold_arms=False)
    np.testing.assert_allclose(sens[0] + omitted, full, rtol=RTOL, atol=RTOL * (1.0 + scale))


def test_the_sliding_and_moving_terms_matter_hand_picked():
    """One row where the motion and both tangents are far from inert: the closed forms with and
    without them differ by much more than the tolerance, and each equals the finite
    differences of its own residual (so a closed form that ignored them fails above)."""
    z = np.array([0.3, 0.8, -0.2, -0.5, 0.6, 1.2])
    others = np.array([10.0, -4.0, 1.5])
    mass, inertia = 20.0, 2.7
    a1, a2 = np.array([0.5, 0.15]), np.array([0.5, -0.15])
    u = np.array([3.0, -2.0, 1.0, 4.0])
    row = (
        np.array([0.5, 0.4]),
        np.array([1.4, 1.1]),
        (0.4, 0.7),
        unit(0.3),
        unit(-1.2),
        0.3,
        32.0,
        12.0,
    )
    static_row = (*row[:3], np.zeros(2), np.zeros(2), *row[5:])
    pd = dynamics(z, others, mass, inertia, a1, a2)
    moving, *_ = closed_form(pd, z, [row], u)
    v_o = world_velocity(z, row[0], row[1], row[2])
    points = row[0][None]
    obstacles = (z[[0, 2]] + rot(z[4], row[1]))[None]
    plain = distance_sensitivity(pd, points, obstacles, u, np.array([32.0]), np.array([12.0]))
    scale = row_scale(z, others, mass, inertia, u, row, v_o)
    for sens, r, v in ((moving, row, v_o), (plain, static_row, np.zeros(2))):
        held = fd_sensitivity(residual_of(r, v, u, mass, inertia, a1, a2), z, others, True)
        np.testing.assert_allclose(sens[0], held, rtol=RTOL, atol=RTOL * (1.0 + scale))
    assert np.abs(moving - plain).max() > 1e4 * RTOL * (1.0 + scale)


@settings(max_examples=40, deadline=None)
@given(setup=setups(), rows=st.lists(moving_rows(), min_size=0, max_size=5), seed=st.integers(0))
def test_row_margins_with_motion_equal_the_margins_of_the_sensitivities(setup, rows, seed):
    """The compiled pass gives the margins of the closed forms, row for row: h_v, h_omega,
    then each moving, sliding h_d row."""
    z, others, mass, inertia, a1, a2, u = setup
    pd = dynamics(z, others, mass, inertia, a1, a2)
    rng = np.random.default_rng(seed)
    cov = np.zeros((3, 3, 3))
    for a in range(3):
        m = rng.normal(size=(3, 3))
        cov[a] = m @ m.T
    alpha_v, alpha_w, kappa = 2.0, 3.0, 1.5
    parts = [velocity_sensitivity(pd, u, alpha_v)[None], omega_sensitivity(pd, u, alpha_w)[None]]
    if rows:
        sens, points, obstacles, velocity, t_o, t_b, k0, k1 = closed_form(pd, z, rows, u)
        parts.append(sens)
    else:
        points = obstacles = velocity = t_o = t_b = np.zeros((0, 2))
        k0 = k1 = np.zeros(0)
    expected = margins(np.concatenate(parts), cov, kappa)
    got = row_margins(
        pd,
        u,
        alpha_v,
        alpha_w,
        points,
        obstacles,
        np.stack([k0, k1], axis=1),
        cov,
        kappa,
        velocity,
        t_o,
        t_b,
    )
    assert got.shape == (2 + len(rows),)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)
