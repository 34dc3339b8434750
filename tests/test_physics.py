"""Load dynamics of the simulated world (paper section II-B, eqs. 1-5): exact zero-order-hold
integration of the summed agent wrenches, inertia, damping, determinism, moving obstacles."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_msgs_py.types import Wrench
from cotransport_sim.obstacles import ObstacleField
from cotransport_sim.scenario import scenario_from_dict
from cotransport_sim.world import World

TOL = 1e-6


def scenario_data(**load_extra: Any) -> dict[str, Any]:
    """One follower on a 1.0 x 0.8 rectangle, no obstacles, 100 Hz control / 1000 Hz physics."""
    load = {"shape": {"type": "rectangle", "width": 1.0, "height": 0.8}, "mass": 4.0}
    load.update(load_extra)
    return {
        "timing": {"control_hz": 100, "physics_hz": 1000},
        "load": load,
        "agents": [{"role": "follower", "attachments": [[0.5, 0.1], [0.5, -0.1]]}],
    }


def run_constant(world: World, wrenches: dict[str, Wrench], steps: int) -> None:
    for _ in range(steps):
        world.step(wrenches)


# -- constant wrench: eqs. (1)-(3) integrate to the analytic parabola ------------------------------
@settings(max_examples=12, deadline=None)
@given(
    mass=st.floats(0.5, 50.0),
    width=st.floats(0.2, 3.0),
    height=st.floats(0.2, 3.0),
    force=st.tuples(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0), st.floats(-10.0, 10.0)),
    pose=st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-math.pi, math.pi)),
    vel=st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
)
def test_constant_wrench_matches_analytic_motion(mass, width, height, force, pose, vel):
    x0, y0, th0 = pose
    vx0, vy0, w0 = vel
    fx, fy, mz = force
    data = scenario_data(mass=mass, initial=dict(zip(("x", "y", "theta"), pose, strict=True)))
    data["load"]["shape"] = {"type": "rectangle", "width": width, "height": height}
    data["load"]["initial"].update({"vx": vx0, "vy": vy0, "omega": w0})
    world = World(scenario_from_dict(data))
    inertia = mass * (width**2 + height**2) / 12.0
    run_constant(world, {"follower_1": Wrench(fx, fy, mz)}, 100)
    t = 1.0
    assert world.t == pytest.approx(t, abs=1e-12)
    s = world.state()
    assert s.x == pytest.approx(x0 + vx0 * t + fx * t * t / (2 * mass), abs=TOL)
    assert s.y == pytest.approx(y0 + vy0 * t + fy * t * t / (2 * mass), abs=TOL)
    assert s.theta == pytest.approx(th0 + w0 * t + mz * t * t / (2 * inertia), abs=TOL)
    assert s.vx == pytest.approx(vx0 + fx * t / mass, abs=TOL)
    assert s.vy == pytest.approx(vy0 + fy * t / mass, abs=TOL)
    assert s.omega == pytest.approx(w0 + mz * t / inertia, abs=TOL)


def test_constant_wrench_with_coarser_substeps():
    """The integration is exact per substep, so 2 substeps per control period give the same."""
    data = scenario_data(initial={"vx": 0.3, "omega": -0.4})
    data["timing"] = {"control_hz": 50, "physics_hz": 100}
    world = World(scenario_from_dict(data))
    run_constant(world, {"follower_1": Wrench(3.0, -2.0, 0.5)}, 100)  # 2 s
    s, t, m, inertia = world.state(), 2.0, 4.0, 4.0 * (1.0 + 0.64) / 12
    assert s.x == pytest.approx(0.3 * t + 3.0 * t * t / (2 * m), abs=TOL)
    assert s.y == pytest.approx(-2.0 * t * t / (2 * m), abs=TOL)
    assert s.theta == pytest.approx(-0.4 * t + 0.5 * t * t / (2 * inertia), abs=TOL)


# -- inertia ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("w", "h", "m"), [(1.0, 0.8, 20.0), (2.0, 0.5, 3.0), (0.3, 3.0, 7.5)])
def test_rectangle_inertia_from_shape(w, h, m):
    data = scenario_data(mass=m)
    data["load"]["shape"] = {"type": "rectangle", "width": w, "height": h}
    sc = scenario_from_dict(data)
    expected = m * (w * w + h * h) / 12.0
    assert sc.load_model().inertia == pytest.approx(expected, rel=1e-12)
    # The simulated body responds with that inertia: omega(1 s) = M t / I.
    world = World(sc)
    run_constant(world, {"follower_1": Wrench(0.0, 0.0, 2.0)}, 100)
    assert world.state().omega == pytest.approx(2.0 / expected, rel=1e-9)


def test_explicit_inertia_is_used():
    sc = scenario_from_dict(scenario_data(mass=4.0, inertia=7.0))
    assert sc.load_model().inertia == 7.0
    world = World(sc)
    run_constant(world, {"follower_1": Wrench(0.0, 0.0, 3.5)}, 100)
    assert world.state().omega == pytest.approx(3.5 / 7.0, abs=TOL)
    assert world.state().theta == pytest.approx(3.5 / (2 * 7.0), abs=TOL)
    # Every agent's model carries the same explicit inertia.
    assert {c.load.inertia for c in sc.agent_configs().values()} == {7.0}


# -- wrenches of several agents add (eqs. 1-3) -----------------------------------------------------
def two_agent_data() -> dict[str, Any]:
    data = scenario_data(initial={"vx": 0.2, "vy": -0.1, "omega": 0.3})
    data["agents"].append({"role": "follower", "attachments": [[-0.5, 0.1], [-0.5, -0.1]]})
    return data


@settings(max_examples=8, deadline=None)
@given(
    w1=st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(-5, 5)),
    w2=st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(-5, 5)),
)
def test_wrenches_of_agents_add(w1, w2):
    pair = World(scenario_from_dict(two_agent_data()))
    single = World(scenario_from_dict(two_agent_data()))
    total = Wrench(*(a + b for a, b in zip(w1, w2, strict=True)))
    for _ in range(30):
        pair.step({"follower_1": Wrench(*w1), "follower_2": Wrench(*w2)})
        single.step({"follower_1": total})
    np.testing.assert_allclose(pair.state().as_array(), single.state().as_array(), atol=1e-9)
    # ... and the summed motion is the analytic one.
    t, m = 0.3, 4.0
    assert pair.state().x == pytest.approx(0.2 * t + total.fx * t * t / (2 * m), abs=TOL)
    assert pair.state().vy == pytest.approx(-0.1 + total.fy * t / m, abs=TOL)


def test_missing_agents_apply_zero_and_unknown_agents_raise():
    moved = World(scenario_from_dict(two_agent_data()))
    alone = World(scenario_from_dict(two_agent_data()))
    idle = World(scenario_from_dict(two_agent_data()))
    explicit_zero = World(scenario_from_dict(two_agent_data()))
    for _ in range(20):
        moved.step({"follower_1": Wrench(5.0, 1.0, 0.5)})
        alone.step({"follower_1": Wrench(5.0, 1.0, 0.5), "follower_2": Wrench(0.0, 0.0, 0.0)})
        idle.step({})
        explicit_zero.step({"follower_1": Wrench(0, 0, 0), "follower_2": Wrench(0, 0, 0)})
    assert moved.state() == alone.state()
    assert idle.state() == explicit_zero.state()
    applied = moved.applied()
    assert set(applied) == {"follower_1", "follower_2"}
    assert applied["follower_2"].as_array().tolist() == [0.0, 0.0, 0.0]
    # Zero wrench: free flight at the initial velocity.
    assert idle.state().x == pytest.approx(0.2 * 0.2, abs=TOL)
    assert idle.state().theta == pytest.approx(0.3 * 0.2, abs=TOL)

    before, t_before = moved.state(), moved.t_ns
    with pytest.raises(KeyError):
        moved.step({"follower_1": Wrench(1, 0, 0), "intruder": Wrench(1, 0, 0)})
    with pytest.raises(KeyError):
        moved.step({"leader": Wrench(1, 0, 0)})
    assert moved.state() == before and moved.t_ns == t_before


# -- damping ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("c", "v0", "force"), [(0.5, 1.0, 8.0), (2.0, -0.5, 3.0), (5.0, 2.0, -4.0)]
)
def test_linear_damping_exponential_velocity(c, v0, force):
    m = 4.0
    world = World(scenario_from_dict(scenario_data(linear_damping=c, initial={"vx": v0})))
    a = force / m
    for k in range(1, 101):
        world.step({"follower_1": Wrench(force, 0.0, 0.0)})
        if k % 25 == 0:
            t = k / 100
            e = math.exp(-c * t)
            assert world.state().vx == pytest.approx(v0 * e + (a / c) * (1 - e), abs=TOL)
            x = v0 * (1 - e) / c + (a / c) * (t - (1 - e) / c)
            assert world.state().x == pytest.approx(x, abs=TOL)
            assert world.state().vy == 0.0


def test_angular_damping_exponential_rate():
    c, w0, mz, m = 1.5, 0.8, 0.6, 4.0
    inertia = m * (1.0 + 0.64) / 12
    world = World(scenario_from_dict(scenario_data(angular_damping=c, initial={"omega": w0})))
    run_constant(world, {"follower_1": Wrench(0.0, 0.0, mz)}, 100)
    e, alpha = math.exp(-c), mz / inertia
    assert world.state().omega == pytest.approx(w0 * e + alpha / c * (1 - e), abs=TOL)
    expected = w0 * (1 - e) / c + alpha / c * (1 - (1 - e) / c)
    assert world.state().theta == pytest.approx(expected, abs=TOL)


# -- determinism -----------------------------------------------------------------------------------
def noisy_data() -> dict[str, Any]:
    data = scenario_data()
    data["seed"] = 11
    data["world"] = {"obstacles": [{"type": "segment", "points": [[3.0, -5.0], [3.0, 5.0]]}]}
    data["agents"][0]["lasers"] = [{"mount": [0.5, 0.0, 0.0], "fov_deg": 120, "beams": 31}]
    data["agents"].append(
        {
            "role": "follower",
            "attachments": [[-0.5, 0.1], [-0.5, -0.1]],
            "lasers": [{"mount": [0.0, 0.4, 1.57], "noise_std": 0.02, "range_max": 8.0}],
        }
    )
    data["noise"] = {"laser_range_std": 0.01, "odom": {"position_std": 0.001, "yaw_std": 0.002}}
    return data


def trace(world: World, steps: int) -> list[tuple[Any, ...]]:
    out = []
    for k in range(steps):
        readings = world.step(
            {"follower_1": Wrench(1.0 + 0.1 * k, -0.5, 0.05), "follower_2": Wrench(0.3, 0.2, 0)}
        )
        out.append(
            (
                world.state().as_array(),
                {n: r.odom.as_array() for n, r in readings.items()},
                {n: [s.ranges for s in r.scans] for n, r in readings.items()},
            )
        )
    return out


def assert_traces_equal(a, b) -> None:
    for (sa, oa, ra), (sb, ob, rb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa, sb)
        for n in oa:
            np.testing.assert_array_equal(oa[n], ob[n])
            for x, y in zip(ra[n], rb[n], strict=True):
                assert x.dtype == np.float32
                np.testing.assert_array_equal(x, y)


def test_same_seed_is_deterministic_and_other_seed_changes_noise():
    sc = scenario_from_dict(noisy_data())
    first, second = World(sc), World(sc)
    a, b = trace(first, 40), trace(second, 40)
    assert_traces_equal(a, b)

    # reset() with the same seed replays exactly.
    first.reset()
    assert_traces_equal(a, trace(first, 40))

    # Another seed: the same physics, different noise draws.
    other = World(sc)
    other.reset(seed=12)
    c = trace(other, 40)
    for (sa, oa, ra), (sc_, oc, rc) in zip(a, c, strict=True):
        np.testing.assert_array_equal(sa, sc_)
        for n in ("follower_1", "follower_2"):
            finite = np.isfinite(ra[n][0]) & np.isfinite(rc[n][0])
            assert finite.sum() > 5
            assert not np.array_equal(ra[n][0][finite], rc[n][0][finite])
            assert not np.array_equal(oa[n], oc[n])

    # The seed comes from the scenario too.
    data = noisy_data()
    data["seed"] = 12
    assert_traces_equal(c, trace(World(scenario_from_dict(data)), 40))


def test_agents_have_independent_noise_streams():
    """Two agents with identical lasers on the same spot still draw different noise."""
    data = noisy_data()
    laser = {"mount": [0.5, 0.0, 0.0], "fov_deg": 120, "beams": 31}
    data["agents"][0]["lasers"] = [laser]
    data["agents"][1]["lasers"] = [laser]
    readings = World(scenario_from_dict(data)).readings()
    r1, r2 = readings["follower_1"].scans[0].ranges, readings["follower_2"].scans[0].ranges
    hit = np.isfinite(r1)
    assert hit.sum() > 5
    assert not np.array_equal(r1[hit], r2[hit])
    odom = [readings[n].odom.as_array() for n in ("follower_1", "follower_2")]
    assert not np.array_equal(*odom)


# -- moving obstacles ------------------------------------------------------------------------------
SQUARE = {"type": "polygon", "points": [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]}
SQUARE_PTS = np.array(SQUARE["points"])


def moving_data(*moving: dict[str, Any]) -> dict[str, Any]:
    data = scenario_data()
    data["world"] = {"moving_obstacles": list(moving)}
    return data


def moving_points(world: World) -> np.ndarray:
    """Start points of the world's moving-obstacle edges (the static set is empty here)."""
    return world.obstacle_segments()[:, 0, :]


def test_constant_velocity_obstacle():
    mo = {
        "shape": SQUARE,
        "start": [6.0, -1.0],
        "motion": {"type": "constant_velocity", "velocity": [-0.5, 0.25]},
    }
    field = ObstacleField(scenario_from_dict(moving_data(mo)).world)
    for t in (0.0, 0.3, 1.7, 10.0):
        pos, vel = field.moving_offsets(t)[0]
        np.testing.assert_allclose(pos, [6.0 - 0.5 * t, -1.0 + 0.25 * t], atol=1e-12)
        np.testing.assert_allclose(vel, [-0.5, 0.25], atol=1e-12)

    world = World(scenario_from_dict(moving_data(mo)))
    for _ in range(37):
        world.step({})
    t = 0.37
    np.testing.assert_allclose(
        moving_points(world), SQUARE_PTS + np.array([6.0 - 0.5 * t, -1.0 + 0.25 * t]), atol=1e-9
    )


def test_delayed_obstacle_waits_at_start():
    mo = {
        "shape": SQUARE,
        "start": [1.0, 2.0],
        "delay_s": 0.5,
        "motion": {"type": "constant_velocity", "velocity": [1.0, 0.0]},
    }
    field = ObstacleField(scenario_from_dict(moving_data(mo)).world)
    pos, vel = field.moving_offsets(0.25)[0]
    np.testing.assert_allclose(pos, [1.0, 2.0])
    np.testing.assert_allclose(vel, [0.0, 0.0])
    pos, vel = field.moving_offsets(1.5)[0]
    np.testing.assert_allclose(pos, [2.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(vel, [1.0, 0.0])


def test_back_and_forth_path_reverses_at_the_end():
    # From (0, 0) to (2, 0) then up to (2, 1): length 3 at 1 m/s, back at t = 3 .. 6.
    mo = {
        "shape": SQUARE,
        "start": [0.0, 0.0],
        "motion": {"type": "path", "points": [[2.0, 0.0], [2.0, 1.0]], "speed": 1.0},
    }
    field = ObstacleField(scenario_from_dict(moving_data(mo)).world)
    expected = {
        0.5: ([0.5, 0.0], [1.0, 0.0]),
        2.5: ([2.0, 0.5], [0.0, 1.0]),
        3.5: ([2.0, 0.5], [0.0, -1.0]),  # reversed on the last leg
        5.0: ([1.0, 0.0], [-1.0, 0.0]),  # reversed on the first leg
        6.5: ([0.5, 0.0], [1.0, 0.0]),  # forward again
    }
    for t, (pos, vel) in expected.items():
        p, v = field.moving_offsets(t)[0]
        np.testing.assert_allclose(p, pos, atol=1e-12, err_msg=f"t={t}")
        np.testing.assert_allclose(v, vel, atol=1e-12, err_msg=f"t={t}")


def test_loop_path_returns_to_start():
    mo = {
        "shape": SQUARE,
        "motion": {
            "type": "path",
            "points": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
            "speed": 2.0,
            "mode": "loop",
        },
    }
    field = ObstacleField(scenario_from_dict(moving_data(mo)).world)
    loop = 2.0 + math.sqrt(2.0)  # closing leg back to (0, 0)
    p, v = field.moving_offsets(1.5 / 2.0)[0]
    np.testing.assert_allclose(p, [1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(v, [0.0, 2.0], atol=1e-12)
    t_close = (2.0 + 0.5 * math.sqrt(2.0)) / 2.0
    p, v = field.moving_offsets(t_close)[0]
    np.testing.assert_allclose(p, [0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(v, [-math.sqrt(2.0), -math.sqrt(2.0)], atol=1e-12)
    p, _ = field.moving_offsets(loop / 2.0 + 0.25)[0]
    np.testing.assert_allclose(p, [0.5, 0.0], atol=1e-12)


def test_world_moves_path_obstacle_to_analytic_position():
    mo = {
        "shape": SQUARE,
        "start": [3.0, 3.0],
        "motion": {"type": "path", "points": [[3.5, 3.0]], "speed": 1.0},
    }
    world = World(scenario_from_dict(moving_data(mo)))
    for _ in range(30):  # t = 0.3: going right
        world.step({})
    np.testing.assert_allclose(moving_points(world), SQUARE_PTS + np.array([3.3, 3.0]), atol=1e-9)
    for _ in range(40):  # t = 0.7: reversed at 0.5 s, now back at 3.3
        world.step({})
    np.testing.assert_allclose(moving_points(world), SQUARE_PTS + np.array([3.3, 3.0]), atol=1e-9)
    for _ in range(25):  # t = 0.95
        world.step({})
    np.testing.assert_allclose(moving_points(world), SQUARE_PTS + np.array([3.05, 3.0]), atol=1e-9)


def test_static_and_boundary_segments_are_included():
    data = scenario_data()
    data["world"] = {
        "bounds": {"x_min": -4, "x_max": 4, "y_min": -3, "y_max": 3, "walls": True},
        "obstacles": [{"type": "segment", "points": [[1, 1], [2, 1]]}],
    }
    segs = World(scenario_from_dict(data)).obstacle_segments()
    assert segs.shape == (5, 2, 2)
    as_set = {tuple(map(tuple, s)) for s in segs}
    assert ((1.0, 1.0), (2.0, 1.0)) in as_set
    corners = {tuple(p) for s in segs[1:] for p in s}
    assert corners == {(-4.0, -3.0), (4.0, -3.0), (4.0, 3.0), (-4.0, 3.0)}


# -- whole-period closed form far from obstacles -------------------------------------------------
def _wall_scene(fast: bool) -> dict[str, Any]:
    data = scenario_data(initial={"vx": 1.5, "omega": 0.7})
    data["world"] = {
        "obstacles": [{"type": "segment", "points": [[2.0, -3.0], [2.0, 3.0]]}],
        "moving_obstacles": [
            {
                "shape": {"type": "segment", "points": [[0.0, 0.0], [0.2, 0.0]]},
                "start": [-2.0, 3.0],
                "motion": {"type": "constant_velocity", "velocity": [0.0, -0.5]},
            }
        ],
    }
    data["sim"] = {"fast_free_flight": fast}
    return data


def test_closed_form_period_equals_substeps_far_from_obstacles():
    """Far from every obstacle a period is integrated at once; it matches the substeps of the
    same exact integration to rounding, moving obstacles included."""
    fast, slow = (
        World(scenario_from_dict(_wall_scene(True))),
        World(scenario_from_dict(_wall_scene(False))),
    )
    w = {"follower_1": Wrench(-3.0, 2.0, -0.4)}
    for _ in range(30):
        fast.step(w)
        slow.step(w)
        np.testing.assert_allclose(fast.state().as_array(), slow.state().as_array(), atol=1e-11)
        for kf, ks in zip(fast.kinematic, slow.kinematic, strict=True):
            assert kf.position.x == pytest.approx(ks.position.x, abs=1e-12)
            assert kf.position.y == pytest.approx(ks.position.y, abs=1e-12)
    assert fast.free_flight_steps == 30
    assert slow.free_flight_steps == 0


def test_closed_form_hands_over_to_substeps_before_contact():
    """Driven into the wall, the fast world switches to substeps in time: the contact is
    detected exactly as without the closed form, and the wall holds the load."""
    worlds = [World(scenario_from_dict(_wall_scene(f))) for f in (True, False)]
    for world in worlds:
        for _ in range(300):
            world.step({"follower_1": Wrench(20.0, 0.0, 0.0)})
    fast, slow = worlds
    assert fast.collisions == slow.collisions >= 1
    assert 0 < fast.free_flight_steps < 300
    assert fast.state().x < 2.0
    np.testing.assert_allclose(fast.state().as_array(), slow.state().as_array(), atol=1e-9)
