"""Two obstacles closing on the load from opposite sides (``circulation_side``, beyond the
paper; docs/method.md), on a shortened run of a random scene (a file of its own: its two runs
of 8 agents are the longest closed-loop test)."""

from __future__ import annotations

import sys

import pytest

from cotransport_sim.safety import is_safe, safety_failures
from cotransport_sim.scenario import CONFIG_DIR, NOISE_LEVELS
from tests.test_robustness import metrics

sys.path.insert(0, str(CONFIG_DIR.parent / "docs" / "sweeps"))
import verdicts

pytestmark = pytest.mark.slow


def test_a_box_closing_on_the_load_against_a_wall_is_passed_sliding_along_the_gap():
    """Random scene 45 of docs/sweeps/verdicts.py (a 5.2 kg load, 7 followers, L2): at about
    12 s a box at 0.45 m/s closes on the load's right while a wall holds its left. The
    followers that see the wall and those that see the box each see one obstacle: keeping
    each on the right (``circulation_side: right``, the default) has the two groups push
    opposite ways along the gap, the load is squeezed between them (each side up to 180 N)
    and collides; pushing the way the load already slides (``along_motion``, an option) they
    push the same way and the load slides out. Measured (13 s): barrier-safe with the option;
    without it h_d < 0 for 0.54 s from 12.5 s, min -0.045 m^2, and a collision at 13.4 s
    (the 30 s runs, and the option's cost elsewhere: docs/method.md)."""
    level, drawn = verdicts.fresh_scene(45)
    scene = {**NOISE_LEVELS[level], **drawn}
    team = CONFIG_DIR / "team.yaml"
    along = {**scene, "controller.follower.circulation_side": "along_motion"}
    m = metrics(along, duration=13.0, seed=45, config=team)
    assert is_safe(m), safety_failures(m)
    right = metrics(scene, duration=13.0, seed=45, config=team)
    assert not is_safe(right)  # squeezed: h_d < 0 for 0.54 s by 13 s (collides at 13.4 s)
    assert right["min_h_d"] < -0.02 < m["min_h_d"]
