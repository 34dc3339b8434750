"""Simulated 2-D laser rangefinders: vectorised ray casting, REP-117 ranges, seeded noise."""

from __future__ import annotations

import math

import numpy as np

from cotransport_agent.config import LaserSpec
from cotransport_msgs_py.types import Scan
from cotransport_sim.geometry import cast_rays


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
        a = lth + self.angles
        dirs = np.stack([np.cos(a), np.sin(a)], axis=1)
        return cast_rays(np.array([lx, ly]), dirs, segments, self.spec.range_max)

    def scan(
        self, load_pose: tuple[float, float, float], segments: np.ndarray, stamp_ns: int
    ) -> Scan:
        """A scan: ``-inf`` closer than range_min, ``+inf`` no hit within range_max, otherwise
        the range plus N(0, noise_std^2), clipped to [range_min, range_max]; float32."""
        r = self.true_ranges(load_pose, segments)
        noise = self.rng.standard_normal(r.size) * self.noise_std
        lo, hi = self.spec.range_min, self.spec.range_max
        out = np.where(np.isfinite(r), np.clip(r + noise, lo, hi), np.inf)
        out = np.where(r < lo, -np.inf, out)
        return Scan(
            frame_id=self.frame_id,
            stamp_ns=int(stamp_ns),
            ranges=out.astype(np.float32),
            angle_min=float(self.spec.angle_min),
            angle_increment=float(self.spec.angle_increment),
            range_min=float(lo),
            range_max=float(hi),
            mount=tuple(float(v) for v in self.spec.mount),
        )
