"""The in-process closed loop (``cotransport_sim.run``'s core) on config/default.yaml, and how
its cost per step scales with the team size and the number of obstacle segments."""

from __future__ import annotations

import statistics
import time

import numpy as np

from benchmarks.common import Row
from cotransport_sim.run import run_scenario
from cotransport_sim.scenario import load_scenario


def wall_of(config: str, duration_s: float, overrides: dict | None = None) -> float:
    """Wall seconds of one in-process run (the loop only: the scenario is loaded first)."""
    sc = load_scenario(config, overrides or {})
    t0 = time.perf_counter()
    run_scenario(sc, duration_s=duration_s)
    return time.perf_counter() - t0


def run(quick: bool) -> list[Row]:
    duration, repeats = (5.0, 1) if quick else (30.0, 3)
    wall_of("config/default.yaml", 0.05)  # load the compiled kernels once
    walls = [wall_of("config/default.yaml", duration) for _ in range(repeats)]
    wall = statistics.median(walls)
    rtf = duration / wall
    return [
        Row(
            f"in-process default.yaml, {duration:g} s simulated (median of {repeats})",
            wall,
            "s wall",
            target="30 s in ≤ 3 s (≥ 10× real time; stretch 30×)",
            met=rtf >= 10.0,
            note=f"{rtf:.1f}× real time",
            extra={"real_time_factor": rtf},
        )
    ]


def _segments_world(count: int) -> dict:
    """``count`` short wall segments scattered beside the default course (within laser range
    of it, clear of the path), replacing default.yaml's obstacles."""
    rng = np.random.default_rng(11)
    obstacles = []
    while len(obstacles) < count:
        angle = rng.uniform(0, 2 * np.pi)
        radius = rng.choice([rng.uniform(4.6, 6.5), rng.uniform(0.3, 1.4)])
        cx, cy = radius * np.cos(angle), 3.0 + radius * np.sin(angle)
        half = rng.uniform(0.1, 0.4)
        a = rng.uniform(0, np.pi)
        d = half * np.array([np.cos(a), np.sin(a)])
        obstacles.append(
            {"type": "segment", "points": [[cx - d[0], cy - d[1]], [cx + d[0], cy + d[1]]]}
        )
    return {"world.obstacles": obstacles, "world.moving_obstacles": []}


def run_scaling(quick: bool) -> list[Row]:
    """Cost per control step against the team size (generated teams, n = 2..16 agents) and
    the number of obstacle segments (0..64), in-process."""
    duration = 1.0 if quick else 5.0
    steps = duration * 100
    rows = []
    teams = (1, 3) if quick else (1, 3, 7, 15)
    for followers in teams:
        wall = wall_of("config/default.yaml", duration, {"team.followers": followers})
        n = followers + 1
        rows.append(
            Row(
                f"scaling in-process: generated team of n = {n}",
                wall / steps * 1e3,
                "ms/step",
                note=f"{wall / steps / n * 1e6:.0f} µs per agent per step",
                extra={"agents": n, "per_agent_us": wall / steps / n * 1e6},
            )
        )
    for count in (0, 16) if quick else (0, 8, 16, 32, 64):
        wall = wall_of("config/default.yaml", duration, _segments_world(count))
        rows.append(
            Row(
                f"scaling in-process: {count} obstacle segments (+4 boundary walls)",
                wall / steps * 1e3,
                "ms/step",
                extra={"segments": count},
            )
        )
    return rows
