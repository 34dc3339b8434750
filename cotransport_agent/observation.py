"""The information boundary of a controller: what goes in (:class:`Observation`) and what comes
out (:class:`Command`).

An :class:`Observation` holds one agent's own sensor data and its own previous command, and has
no field for anything else: there is no way to hand a controller another agent's data. A leader
driven by an operator (``controller.leader.input: cmd_vel``) also gets that operator's latest
command: the leader's own input device, never another agent's data, and never a follower's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cotransport_msgs_py.types import LoadState, Scan, Wrench


@dataclass(frozen=True, slots=True)
class Twist2D:
    """An operator's planar velocity command (``geometry_msgs/Twist`` linear.x, linear.y,
    angular.z) in the frame ``controller.leader.cmd_vel_frame`` names, received at
    ``stamp_ns`` (ROS time, simulation time under ``use_sim_time``)."""

    vx: float
    vy: float
    omega: float
    stamp_ns: int

    def is_finite(self) -> bool:
        return math.isfinite(self.vx) and math.isfinite(self.vy) and math.isfinite(self.omega)


@dataclass(frozen=True, slots=True)
class Observation:
    """Agent ``agent``'s view at sensor time ``stamp_ns``.

    ``odom`` is the load state as this agent senses it (its own localisation and velocity
    estimate, section II-C); ``scans`` are its own lasers' scans; ``previous`` is the wrench it
    applied during the last control period (its own past input, eq. 38), ``None`` at the start.
    ``cmd_vel`` is, for a leader with ``input: cmd_vel`` only, its operator's newest command
    (``None``: none yet); followers are never given one (their controller refuses it).
    """

    agent: str
    stamp_ns: int
    odom: LoadState
    scans: tuple[Scan, ...] = ()
    previous: Wrench | None = None
    cmd_vel: Twist2D | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.odom, LoadState):
            raise TypeError("Observation.odom must be a LoadState")
        if not all(isinstance(s, Scan) for s in self.scans):
            raise TypeError("Observation.scans must be Scan objects")
        if self.cmd_vel is not None and not isinstance(self.cmd_vel, Twist2D):
            raise TypeError("Observation.cmd_vel must be a Twist2D")
        prefix = f"{self.agent}/"
        for s in self.scans:
            if not s.frame_id.startswith(prefix):
                raise ValueError(
                    f"scan from frame {s.frame_id!r} is not one of {self.agent!r}'s lasers"
                )

    @property
    def t(self) -> float:
        return self.stamp_ns * 1e-9


@dataclass(frozen=True, slots=True)
class BarrierReport:
    """One active barrier at this step, for diagnostics and plots."""

    key: str
    """``v``, ``omega`` or ``d/<track>/<point>``."""
    kind: str
    value: float
    trust: float


@dataclass(frozen=True, slots=True)
class BarrierReports(Sequence[BarrierReport]):
    """Every active barrier of a step as parallel lists; :class:`BarrierReport` items are made
    only when read (a controller reports them every step, most consumers never look)."""

    keys: Sequence[str]
    kinds: Sequence[str]
    values: Sequence[float]
    trust: Sequence[float]

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return BarrierReport(self.keys[i], self.kinds[i], self.values[i], self.trust[i])


@dataclass(frozen=True, slots=True)
class Command:
    """A controller's output for one control period.

    ``u = [F1x F2x F1y F2y]`` (eq. 39, world frame) at the agent's two attachment points, and
    the wrench it makes at the COM (eqs. 6-8), stamped with the observation it answers.
    """

    u: np.ndarray
    wrench: Wrench
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def plain_diagnostics(self) -> dict[str, Any]:
        """The diagnostics as plain data (what travels on ``/<agent>/diagnostics``)."""
        d = dict(self.diagnostics)
        if "barriers" in d:
            d["barriers"] = [
                {"key": b.key, "kind": b.kind, "h": b.value, "trust": b.trust}
                for b in d["barriers"]
            ]
        return d

    def summary_diagnostics(self) -> dict[str, Any]:
        """The plain diagnostics without the per-barrier list (what a run's record keeps)."""
        return {k: v for k, v in self.diagnostics.items() if k != "barriers"}
