"""The ``fresh`` family of docs/sweeps/verdicts.py: random scenes drawn by seed, never tuned to.
Each must be a valid scenario, the same on every machine, and fair: its obstacles near the
course but clear of the load's start, a crossing box that does not start on the load."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from cotransport_sim.scenario import load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "docs" / "sweeps"))
import verdicts

SCENES = range(1, 49)


def _course_distance(x: float, y: float) -> float:
    """Distance from default.yaml's circle (centre (0, 3), radius 3)."""
    return abs(math.hypot(x, y - 3.0) - 3.0)


def _course_angle(x: float, y: float) -> float:
    """How far round the circle from the load's start (the bottom, (0, 0)), counter-clockwise,
    in [0, 2 pi)."""
    return (math.atan2(y - 3.0, x) + 0.5 * math.pi) % (2.0 * math.pi)


def test_fresh_jobs_are_the_scenes_drawn_by_their_seed():
    jobs = verdicts.jobs(["fresh", "fresh30", "fresh49-52"])
    assert len(jobs) == 12 + 30 + 4
    assert [seed for *_, seed in jobs[-4:]] == [49, 50, 51, 52]  # a draw of its own
    for label, config, overrides, seed in jobs:
        level, drawn = verdicts.fresh_scene(seed)
        assert label == f"fresh {seed} {level}" and config == "config/team.yaml"
        assert overrides == {**verdicts.NOISE[level], **drawn}


@pytest.mark.parametrize("k", SCENES)
def test_a_fresh_scene_is_valid_reproducible_and_fair(k):
    level, ov = verdicts.fresh_scene(k)
    assert verdicts.fresh_scene(k) == (level, ov)  # drawn from its own seed alone
    assert level in ("L0", "L1", "L2", "L3")
    sc = load_scenario("config/team.yaml", {**verdicts.NOISE[level], **ov, "seed": k})
    assert 5.0 <= sc.load.mass <= 60.0
    assert 2 <= len([a for a in sc.agents if a.role == "follower"]) <= 10
    assert 2 <= len(ov["world.obstacles"]) <= 3
    phis = []
    for ob in ov["world.obstacles"]:
        pts = np.asarray(ob["points"], dtype=float)
        c = pts.mean(axis=0)
        assert _course_distance(*c) <= 0.5 + 1e-3
        phi = _course_angle(*c)
        assert 0.9 - 1e-3 <= phi <= 2.0 * math.pi - 0.9 + 1e-3  # clear of the start either way
        phis.append(phi)
        size = np.ptp(pts, axis=0)
        if ob["type"] == "segment":
            assert 0.4 - 1e-3 <= math.hypot(*size) <= 0.8 + 1e-3
        else:
            sides = np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T)
            assert np.allclose(sides, sides[0], atol=1e-3) and 0.3 - 1e-3 <= sides[0] <= 0.5 + 1e-3
    assert all(abs(a - b) >= 1.2 - 1e-3 for i, a in enumerate(phis) for b in phis[i + 1 :])
    for mo in ov["world.moving_obstacles"]:
        m = mo["motion"]
        assert m["type"] == "crossing" and 0.15 <= m["speed"] <= 0.5
        assert _course_distance(*m["through"]) < 1e-3
        # when the reference (30 s a lap from the bottom of the circle) passes ``through``
        assert m["at_s"] == pytest.approx(
            _course_angle(*m["through"]) / (2 * math.pi) * 30, abs=2e-3
        )
        assert all(abs(_course_angle(*m["through"]) - a) >= 0.8 - 1e-3 for a in phis)
        a = math.radians(m["heading_deg"])
        for t in (0.0, 1.0, 2.0, 3.0):
            x = m["through"][0] + m["speed"] * math.cos(a) * (t - m["at_s"])
            y = m["through"][1] + m["speed"] * math.sin(a) * (t - m["at_s"])
            assert math.hypot(x, y) >= 2.0 - 1e-3


def test_the_fresh_scenes_vary_what_the_held_out_scenes_vary():
    """What docs/robustness.md says of the 48 scenes: every noise level and both kinds of load,
    teams of many sizes, 22 with a crossing box, 28 with two static obstacles and 20 with
    three."""
    drawn = [verdicts.fresh_scene(k) for k in SCENES]
    levels = {level for level, _ in drawn}
    shapes = {ov["load.shape"]["type"] for _, ov in drawn}
    teams = {ov["team.followers"] for _, ov in drawn}
    moving = sum(1 for _, ov in drawn if ov["world.moving_obstacles"])
    static = [len(ov["world.obstacles"]) for _, ov in drawn]
    assert levels == {"L0", "L1", "L2", "L3"}
    assert shapes == {"rectangle", "polygon"}
    assert len(teams) >= 6
    assert moving == 22
    assert (static.count(2), static.count(3)) == (28, 20)
