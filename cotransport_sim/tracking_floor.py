"""The least tracking error any team can reach while it keeps h_d >= 0 (27) on a scene.

Where an obstacle stands on the desired path, the load cannot be on p_d(t) and keep the
margin delta_p: the barrier-safe verdict (cotransport_sim/safety.py) and the tracking metrics
(cotransport_sim/recording.py) pull against each other, and a tracking target below the floor
computed here cannot be met by any controller, however it is tuned. Two floors, both from the
scene's geometry alone (the load's outline, delta_p, the obstacles, the leader's trajectory):

* ``rmse_m``: the time-indexed tracking RMSE of a load whose centre is, at every time, at the
  feasible position nearest p_d(t) (feasible: some heading keeps the outline delta_p from every
  obstacle at that time, moving ones where they are then). Every run that keeps h_d >= 0
  throughout has a ``tracking_rmse_m`` at least this (its position is feasible at each time,
  so its error is at least the distance to the nearest feasible position).
* ``path_deviation_m``: along the path, the least offset along the path's normal at which the
  load can stand (static obstacles only: leaving the moving ones out can only lower it, so it
  stays a floor). A load that goes past that stretch of the path crosses the normal there (the
  path's normal lines cut the band of points within that offset of a straight or circular path
  in two), so its ``path_deviation_max_m`` is at least the largest of them.

Resolution: positions are searched on rings ``spacing_m`` apart (a floor: the ring before the
first feasible one), headings every pi / ``headings`` over half a turn and over a whole turn
for an outline without point symmetry; a heading counts as feasible within the clearance the
outline's corners can gain between two sampled headings (a superset of the feasible set, so
the floors stay floors). Beyond the paper; docs/robustness.md uses it (issue 26's targets).

    python -m cotransport_sim.tracking_floor config/default.yaml
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import minimum_filter

from cotransport_sim.geometry import _polygon_segments_distance
from cotransport_sim.obstacles import ObstacleField
from cotransport_sim.recording import leader_trajectory
from cotransport_sim.run import parse_overrides
from cotransport_sim.scenario import ConfigError, Scenario, exit_config_error, load_scenario_or_exit


@dataclass(frozen=True)
class TrackingFloor:
    """The floors of one scene (see the module docstring); ``offset_m`` is the least normal
    offset at each time of ``t_s`` (the path's point p_d(t))."""

    rmse_m: float
    path_deviation_m: float
    t_s: np.ndarray
    offset_m: np.ndarray
    delta_p: float
    delta_v: float

    def as_dict(self) -> dict[str, float]:
        return {
            "tracking_rmse_floor_m": self.rmse_m,
            "path_deviation_floor_m": self.path_deviation_m,
            "delta_p_m": self.delta_p,
            "delta_v_mps": self.delta_v,
        }


@numba.njit(cache=True)
def _best_clearance(centres, outline, headings, segments):
    """For each centre (K, 2): the largest clearance between the outline (V, 2, load frame)
    turned to any of ``headings`` and placed there, and the segments (S, 2, 2)."""
    out = np.empty(centres.shape[0])
    placed = np.empty_like(outline)
    for k in range(centres.shape[0]):
        best = 0.0
        for h in range(headings.shape[0]):
            c, s = np.cos(headings[h]), np.sin(headings[h])
            for v in range(outline.shape[0]):
                placed[v, 0] = centres[k, 0] + c * outline[v, 0] - s * outline[v, 1]
                placed[v, 1] = centres[k, 1] + s * outline[v, 0] + c * outline[v, 1]
            d = _polygon_segments_distance(placed, segments)
            if d > best:
                best = d
        out[k] = best
    return out


def _headings(outline: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """Sampled headings and the clearance a corner can gain between two of them."""
    symmetric = np.allclose(np.sort(outline, axis=0), np.sort(-outline, axis=0))
    span = math.pi if symmetric else 2.0 * math.pi
    step = span / n
    radius = float(np.max(np.hypot(outline[:, 0], outline[:, 1])))
    return np.arange(n) * step, radius * step / 2.0


class FeasibleSet:
    """Positions of the load's centre at which some heading keeps ``delta_p`` of clearance."""

    def __init__(self, scenario: Scenario, headings: int = 36, moving: bool = True) -> None:
        self.outline = np.ascontiguousarray(scenario.load.vertices(), dtype=float)
        self.field = ObstacleField(scenario.world)
        self.moving = moving
        self.delta_p = _delta_p(scenario)
        self.headings, self.slack = _headings(self.outline, headings)

    def segments(self, t: float) -> np.ndarray:
        segs = self.field.segments(t) if self.moving else self.field.static_segments
        return np.ascontiguousarray(segs, dtype=float).reshape(-1, 2, 2)

    def feasible(self, centres: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Whether each centre (K, 2) is feasible at time ``t`` (within the heading slack)."""
        centres = np.ascontiguousarray(np.asarray(centres, dtype=float).reshape(-1, 2))
        best = _best_clearance(centres, self.outline, self.headings, self.segments(t))
        return best >= self.delta_p - self.slack


def _follower(scenario: Scenario):
    for cfg in scenario.agent_configs().values():
        if cfg.role == "follower":
            return cfg.follower
    raise ValueError("the scene has no follower: no barriers to keep")


def _delta_p(scenario: Scenario) -> float:
    return float(_follower(scenario).delta_p)


def _delta_v(scenario: Scenario) -> float:
    return float(_follower(scenario).delta_v)


def normal_offset(
    fs: FeasibleSet, point: np.ndarray, normal: np.ndarray, spacing: float, limit: float
) -> float:
    """A floor on the least |lambda| for which point + lambda normal is feasible (static)."""
    lam = np.arange(0.0, limit + spacing / 2.0, spacing)
    for k, ok in enumerate(
        fs.feasible(np.concatenate([point + lam[:, None] * normal, point - lam[:, None] * normal]))
        .reshape(2, -1)
        .any(axis=0)
    ):
        if ok:
            return max(0.0, lam[k] - spacing)
    return limit


def _min_filter(v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    return minimum_filter(v, footprint=footprint, mode="constant", cval=np.inf)


def tracking_floor(
    scenario: Scenario,
    *,
    sample_s: float = 0.1,
    spacing_m: float = 0.05,
    headings: int = 36,
    band_m: float = 2.0,
) -> TrackingFloor:
    """The floors of ``scenario`` (module docstring), p_d(t) sampled every ``sample_s`` over
    the run's duration (at most the trajectory's end), positions on a grid ``spacing_m``
    apart within ``band_m`` of the path."""
    traj = leader_trajectory(scenario)
    if traj is None:
        raise ValueError("the scene's leader tracks no trajectory: no tracking floor")
    end = min(float(scenario.timing.duration_s), traj.end_s)
    t = np.arange(0.0, end + 1e-9, sample_s)
    desired = np.array([traj(float(tk))[0] for tk in t])
    start = np.array([scenario.load.initial.x, scenario.load.initial.y])
    lo = np.minimum(desired.min(axis=0), start) - band_m
    hi = np.maximum(desired.max(axis=0), start) + band_m
    xs = np.arange(lo[0], hi[0] + spacing_m / 2, spacing_m)
    ys = np.arange(lo[1], hi[1] + spacing_m / 2, spacing_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
    static = FeasibleSet(scenario, headings, moving=False)
    live = FeasibleSet(scenario, headings, moving=True)
    free_static = static.feasible(cells).reshape(gx.shape)
    # the cells a moving obstacle can reach: the load's circumradius + delta_p + its own size
    reach = float(np.max(np.hypot(*static.outline.T))) + static.delta_p
    sizes = [float(np.max(np.hypot(*seg.reshape(-1, 2).T))) for seg in live.field.moving_local]
    snap = spacing_m / math.sqrt(2.0)  # a position is within this of its cell's centre
    delta_v = _delta_v(scenario)
    steps = delta_v * sample_s / spacing_m + 1.0  # one cell more: a floor despite the snap
    r = math.floor(steps)
    ox, oy = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    footprint = ox * ox + oy * oy <= steps * steps
    value = np.full(gx.shape, np.inf)
    i0 = np.unravel_index(np.argmin(np.hypot(gx - start[0], gy - start[1])), gx.shape)
    value[i0] = 0.0
    for k in range(1, len(t)):
        free = free_static.copy()
        for (origin, _), size in zip(live.field.moving_offsets(float(t[k])), sizes, strict=True):
            near = np.hypot(gx - origin[0], gy - origin[1]) <= reach + size + spacing_m
            if np.any(near):
                free[near] &= live.feasible(np.stack([gx[near], gy[near]], axis=1), float(t[k]))
        err = np.maximum(np.hypot(gx - desired[k, 0], gy - desired[k, 1]) - snap, 0.0)
        value = np.where(free, _min_filter(value, footprint) + sample_s * err * err, np.inf)
    total = float(np.min(value))
    offsets = np.zeros(len(t))
    for k, tk in enumerate(t):
        p, v = traj(float(tk))
        speed = float(np.hypot(*v))
        if speed < 1e-9:
            continue
        normal = np.array([-v[1], v[0]]) / speed
        offsets[k] = normal_offset(static, p, normal, spacing_m / 2.5, band_m)
    return TrackingFloor(
        rmse_m=math.sqrt(total / (sample_s * (len(t) - 1))) if len(t) > 1 else 0.0,
        path_deviation_m=float(offsets.max()),
        t_s=t,
        offset_m=offsets,
        delta_p=static.delta_p,
        delta_v=delta_v,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("config", help="scenario YAML")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key (YAML value), as the runner's --set")  # fmt: skip
    p.add_argument("--spacing", type=float, default=0.05, help="grid spacing (m)")
    p.add_argument("--sample", type=float, default=0.1, help="time between samples (s)")
    args = p.parse_args(argv)
    try:
        overrides = parse_overrides(args.set)
    except ConfigError as e:
        exit_config_error(e)
    floor = tracking_floor(
        load_scenario_or_exit(args.config, overrides), sample_s=args.sample, spacing_m=args.spacing
    )
    json.dump(floor.as_dict(), sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
