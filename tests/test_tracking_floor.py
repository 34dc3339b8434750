"""The tracking floor (cotransport_sim.tracking_floor): hand-worked offsets past a post, zero in
free space, below a feasible trajectory built by hand, and below a real barrier-safe run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cotransport_sim.recording import compute_metrics
from cotransport_sim.run import run_scenario
from cotransport_sim.safety import is_safe
from cotransport_sim.scenario import load_scenario
from cotransport_sim.tracking_floor import FeasibleSet, main, tracking_floor

CROSSING = "docs/sweeps/moving/crossing.yaml"
POST = [[2.9, -0.1], [3.1, -0.1], [3.1, 0.1], [2.9, 0.1]]  # a 0.2 m post on the course at x = 3


def post_scene(**extra):
    """crossing.yaml's straight course (0.4 m/s along +x from the origin) with one static post
    standing on it and no moving box: the default 1.0 x 0.8 m load, delta_p 0.3 m."""
    return load_scenario(
        CROSSING,
        {
            "world.moving_obstacles": [],
            "world.obstacles": [{"type": "polygon", "points": POST}],
            "timing.duration_s": 12.0,
            **extra,
        },
    )


@pytest.fixture(scope="module")
def post_floor():
    return tracking_floor(post_scene())


def test_the_path_deviation_floor_past_a_post_is_hand_worked(post_floor):
    # the load's narrowest half-extent (0.4 m, the long side along the course) + the post's
    # half-width (0.1 m) + delta_p (0.3 m): 0.8 m, less the normal search's resolution (0.02 m)
    # and the clearance the corners can gain between two sampled headings (the floor's slack)
    slack = FeasibleSet(post_scene()).slack
    assert 0.01 < slack < 0.03
    assert 0.8 - slack - 0.021 <= post_floor.path_deviation_m <= 0.8
    # and nothing is needed where the post is out of reach (x < 3 - 0.1 - 0.64 - 0.3)
    x = 0.4 * post_floor.t_s
    assert np.all(post_floor.offset_m[x < 1.9] == 0.0)


def test_the_floor_is_zero_in_free_space():
    floor = tracking_floor(post_scene(**{"world.obstacles": []}))
    assert floor.rmse_m == 0.0
    assert floor.path_deviation_m == 0.0


def test_the_feasible_set_is_the_outline_kept_delta_p_from_the_post():
    fs = FeasibleSet(post_scene())
    # directly above the post's centre: feasible from y = 0.8 (heading 0), not below it
    # (0.75: the 0.4 m half-height leaves 0.25 m < delta_p, at any heading)
    assert fs.feasible(np.array([3.0, 0.81]))[0]
    assert not fs.feasible(np.array([3.0, 0.75]))[0]
    # beside it along the course: the 0.5 m half-length + 0.1 + 0.3
    assert fs.feasible(np.array([3.95, 0.0]))[0]
    assert not fs.feasible(np.array([3.7, 0.0]))[0]


def test_the_rmse_floor_is_below_a_feasible_trajectory_built_by_hand(post_floor):
    # p_d(t) = (0.4 t, 0); the hand-built load stays on it, holds 0.85 m off it while it
    # passes the post (|x - 3| <= 0.95: half-length 0.5 + post 0.1 + delta_p 0.3, and some) and
    # swings out and back over 1.2 m with a raised cosine (peak lateral speed
    # 0.85 pi / 2.4 x 0.4 = 0.45 m/s < delta_v), at heading 0 throughout
    sc = post_scene()
    fs = FeasibleSet(sc)
    t = post_floor.t_s
    x = 0.4 * t
    u = np.clip((np.abs(x - 3.0) - 0.95) / 1.2, 0.0, 1.0)
    y = 0.85 * 0.5 * (1.0 + np.cos(math.pi * u))
    path = np.stack([x, y], axis=1)
    assert np.all(fs.feasible(path))
    speed = np.hypot(*np.diff(path, axis=0).T) / np.diff(t)
    assert speed.max() <= fs_delta_v(sc)
    rmse = math.sqrt(np.mean(y[1:] ** 2))
    assert 0.05 < post_floor.rmse_m < rmse


def fs_delta_v(sc) -> float:
    return next(c.follower.delta_v for c in sc.agent_configs().values() if c.role == "follower")


def test_a_barrier_safe_run_tracks_no_better_than_the_floor(post_floor):
    m = compute_metrics(run_scenario(post_scene()))
    assert is_safe(m)
    assert m["tracking_rmse_m"] >= post_floor.rmse_m
    assert m["path_deviation_max_m"] >= post_floor.path_deviation_m


def test_the_command_line_prints_the_floors(capsys):
    assert (
        main([CROSSING, "--set", "timing.duration_s=2", "--set", "world.moving_obstacles=[]"]) == 0
    )
    out = capsys.readouterr().out
    assert '"tracking_rmse_floor_m": 0.0' in out


def test_a_bad_override_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        main([CROSSING, "--set", "timing.duration_s=-1"])
    assert e.value.code == 2
