"""The simulated lasers: 4 agents x 360 beams against 32 obstacle segments, beside a Python loop
of pymunk ``segment_query_first`` over the same beams (the anchor), with their agreement."""

from __future__ import annotations

import math

import numpy as np
import pymunk

from benchmarks.common import Row, faster, median_time
from cotransport_agent.config import LaserSpec
from cotransport_sim.lidar import Laser

BEAMS, SEGMENTS, RANGE = 360, 32, 4.0


def scene(seed: int = 3) -> tuple[np.ndarray, list[tuple[float, float, float]], list[Laser]]:
    """32 segments scattered over a 12 m square around the load (some within laser range, as
    in the default course), 4 lasers on a 1 x 0.8 m load at the origin, facing out."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-6.0, 6.0, (SEGMENTS, 2))
    angles = rng.uniform(0.0, math.pi, SEGMENTS)
    half = rng.uniform(0.2, 1.0, SEGMENTS)[:, None]
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1) * half
    segments = np.stack([centres - d, centres + d], axis=1)
    mounts = [(0.5, 0.0, 0.0), (0.0, 0.4, math.pi / 2), (-0.5, 0.0, math.pi), (0.0, -0.4, -1.57)]
    lasers = [
        Laser(
            LaserSpec(mount=m, fov_deg=360, beams=BEAMS, range_max=RANGE),
            f"a{k}/laser_0",
            0.0,
            np.random.default_rng(k),
        )
        for k, m in enumerate(mounts)
    ]
    return segments, [(0.3, -0.2, 0.4)] * 4, lasers


def pymunk_ranges(space: pymunk.Space, laser: Laser, pose) -> np.ndarray:
    """The anchor: one ``segment_query_first`` per beam."""
    lx, ly, lth = laser.world_pose(pose)
    out = np.full(laser.angles.size, np.inf)
    flt = pymunk.ShapeFilter()
    for i, a in enumerate(laser.angles):
        end = (lx + RANGE * math.cos(lth + a), ly + RANGE * math.sin(lth + a))
        hit = space.segment_query_first((lx, ly), end, 0.0, flt)
        if hit is not None:
            out[i] = hit.alpha * RANGE
    return out


def _largest_difference(r1: np.ndarray, r2: np.ndarray) -> float:
    """The largest |r1 - r2| over the beams, a beam that hits nothing in both counting 0 (and
    in one only, inf)."""
    both_miss = np.isinf(r1) & np.isinf(r2)
    return float(np.max(np.abs(r1[~both_miss] - r2[~both_miss]), initial=0.0))


def run(quick: bool) -> list[Row]:
    segments, poses, lasers = scene()
    space = pymunk.Space()
    for a, b in segments:
        space.add(pymunk.Segment(space.static_body, tuple(a), tuple(b), 0.0))
    repeats = 30 if quick else 200

    def ours():
        for las, pose in zip(lasers, poses, strict=True):
            las.scan(pose, segments, 0)

    def anchor():
        for las, pose in zip(lasers, poses, strict=True):
            pymunk_ranges(space, las, pose)

    t_ours = median_time(ours, repeats)
    t_anchor = median_time(anchor, max(5, repeats // 10))
    diff = max(
        _largest_difference(r1, r2)
        for r1, r2 in (
            (las.true_ranges(pose, segments), pymunk_ranges(space, las, pose))
            for las, pose in zip(lasers, poses, strict=True)
        )
    )
    speedup = t_anchor / t_ours
    return [
        Row(
            f"lasers: 4 agents x {BEAMS} beams, {SEGMENTS} segments (median)",
            t_ours * 1e6,
            "µs",
            target="≤ 300 µs, ≥ 10× the anchor",
            met=t_ours * 1e6 <= 300.0 and speedup >= 10.0,
            anchor="Python loop of pymunk segment_query_first",
            anchor_value=t_anchor * 1e6,
            note=f"{faster(speedup)}; largest range difference {diff:.1e} m",
            extra={"speedup": speedup, "max_diff_m": diff},
        )
    ]
