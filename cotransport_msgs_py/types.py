"""Plain data types that cross the sim/agent boundary (SI units, REP-103, frame ``world``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class LoadState:
    """Planar state of the load's centre of mass: pose in ``world`` and its velocity.

    ``vx, vy`` are world-frame linear velocities, ``omega`` is the yaw rate (the state z of
    eq. (4), reordered).
    """

    x: float
    y: float
    theta: float
    vx: float
    vy: float
    omega: float

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta, self.vx, self.vy, self.omega])

    @classmethod
    def from_array(cls, a: np.ndarray) -> LoadState:
        return cls(*np.asarray(a[:6], dtype=float).tolist())

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v) for v in (self.x, self.y, self.theta, self.vx, self.vy, self.omega)
        )


@dataclass(frozen=True, slots=True, eq=False)
class Scan:
    """One laser scan (REP-117: a beam that hits nothing is ``+inf``, one too close ``-inf``).

    ``ranges`` is float32, exactly as it travels in ``sensor_msgs/LaserScan``. Beam ``k`` points
    along ``angle_min + k * angle_increment`` in the laser frame ``frame_id``. ``mount`` is the
    laser pose ``(x, y, yaw)`` in the load frame, known to the agent that owns the laser.
    ``stamp_ns`` is the sensor time in integer nanoseconds.
    """

    frame_id: str
    stamp_ns: int
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    mount: tuple[float, float, float]

    def __post_init__(self) -> None:
        if self.ranges.dtype != np.float32 or self.ranges.ndim != 1:
            raise TypeError("Scan.ranges must be a 1-D float32 array")

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.ranges.size)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scan):
            return NotImplemented
        return (
            self.frame_id == other.frame_id
            and self.stamp_ns == other.stamp_ns
            and np.array_equal(self.ranges, other.ranges)
            and self.angle_min == other.angle_min
            and self.angle_increment == other.angle_increment
            and self.range_min == other.range_min
            and self.range_max == other.range_max
            and tuple(self.mount) == tuple(other.mount)
        )


@dataclass(frozen=True, slots=True)
class Wrench:
    """A planar wrench applied at the load's COM: world-frame force and moment about the COM.

    ``stamp_ns`` is the sensor time (integer nanoseconds) of the observation it answers.
    """

    fx: float
    fy: float
    mz: float
    stamp_ns: int = 0

    def as_array(self) -> np.ndarray:
        return np.array([self.fx, self.fy, self.mz])

    def is_finite(self) -> bool:
        return math.isfinite(self.fx) and math.isfinite(self.fy) and math.isfinite(self.mz)
