"""Simulated 2-D laser rangefinders: vectorised ray casting, REP-117 ranges, seeded noise."""

from __future__ import annotations

import math

import numba
import numpy as np

from cotransport_agent.config import LaserSpec
from cotransport_msgs_py.types import Scan
from cotransport_sim.geometry import cast_fan


class Laser:
    """One laser rangefinder on the load, with its own random stream."""

    def __init__(
        self, spec: LaserSpec, frame_id: str, noise_std: float, rng: np.random.Generator
    ) -> None:
        self.spec = spec
        self.frame_id = frame_id
        self.noise_std = float(noise_std)
        self.rng = rng
        self.angles = spec.angle_min + spec.angle_increment * np.arange(spec.beams)
        self._angle_min = float(spec.angle_min)
        self._angle_increment = float(spec.angle_increment)
        self._mount = tuple(float(v) for v in spec.mount)

    def world_pose(self, load_pose: tuple[float, float, float]) -> tuple[float, float, float]:
        x, y, th = load_pose
        mx, my, myaw = self.spec.mount
        c, s = math.cos(th), math.sin(th)
        return (x + c * mx - s * my, y + s * mx + c * my, th + myaw)

    def true_ranges(
        self, load_pose: tuple[float, float, float], segments: np.ndarray
    ) -> np.ndarray:
        """Noise-free distance of each beam to the nearest segment (``inf`` for no hit)."""
        lx, ly, lth = self.world_pose(load_pose)
        return cast_fan((lx, ly), lth, self.angles, segments, self.spec.range_max)

    def scan(
        self, load_pose: tuple[float, float, float], segments: np.ndarray, stamp_ns: int
    ) -> Scan:
        """A scan: ``-inf`` closer than range_min, ``+inf`` no hit within range_max, otherwise
        the range plus N(0, noise_std^2), clipped to [range_min, range_max]; float32."""
        r = self.true_ranges(load_pose, segments)
        noise = self.rng.standard_normal(r.size) * self.noise_std
        return Scan(
            frame_id=self.frame_id,
            stamp_ns=int(stamp_ns),
            ranges=_reported(r, noise, self.spec.range_min, self.spec.range_max),
            angle_min=self._angle_min,
            angle_increment=self._angle_increment,
            range_min=float(self.spec.range_min),
            range_max=float(self.spec.range_max),
            mount=self._mount,
        )


@numba.njit(cache=True)
def _reported(r, noise, lo, hi):
    """REP-117 ranges of true ranges ``r`` with ``noise`` added: float32."""
    out = np.empty(r.size, dtype=np.float32)
    for i in range(r.size):
        if r[i] < lo:
            out[i] = -np.inf
        elif np.isfinite(r[i]):
            out[i] = min(max(r[i] + noise[i], lo), hi)
        else:
            out[i] = np.inf
    return out
