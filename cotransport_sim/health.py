"""The simulator's health, as ``diagnostic_msgs`` statuses (pure, no ROS): what the simulator
node publishes on ``/diagnostics`` about once a second (wall clock), and at once when an agent
is lost.

Statuses (``name``, ``hardware_id`` ``cotransport_sim``, values as plain text, the diagnostics
tools' convention; levels as diagnostic_msgs: OK 0, WARN 1, ERROR 2):

- ``cotransport_sim: simulation``: ``state`` (waiting, playing, paused, stopped), ``mode``,
  ``t_s``, ``steps``, ``real_time_factor`` (simulated seconds per wall-clock second over the
  last window; ``nan`` while no time passed), ``agents``, ``lost_agents``. WARN while waiting
  for the agents, or in realtime when the factor falls below 0.9 (the run cannot keep up).
- ``cotransport_sim: <agent> commands``, one per agent: ``missed_commands``,
  ``late_commands``, ``rejected_commands`` and ``rejected.<cause>`` (the causes of
  :data:`~cotransport_sim.episode.REJECTION_CAUSES` it had), ``inactive_steps`` (steps it
  answered with zero, ``~/deactivate``), ``active``, ``lost`` with ``lost_at_s`` and
  ``lost_reason``. ERROR once it is lost; WARN while inactive or when a command was missed or
  refused in the window; else OK.
- ``cotransport_sim: faults``: what the injected faults did so far
  (:meth:`Episode.fault_report`: ``dropped_scans``, ``failed_steps``). OK without faults, WARN
  once one acted.
- ``cotransport_sim: safety``: the verdict so far on the ground truth
  (:mod:`cotransport_sim.safety` on the barriers of :func:`cotransport_sim.recording.true_barriers`
  of every step taken, kept up to date one window at a time): ``verdict`` (barrier-safe,
  collision-free, unsafe), ``failures``, ``collisions``, ``min_clearance_m``, ``min_h_d``,
  ``h_d_violation_s``, ``h_v_violation_s``, ``h_omega_violation_s``. OK barrier-safe, WARN
  collision-free only, ERROR unsafe.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cotransport_msgs_py.diagnostics_wire import ERROR, OK, WARN
from cotransport_sim.episode import Episode
from cotransport_sim.recording import barrier_stats, true_barriers
from cotransport_sim.safety import safety_failures, verdict

HARDWARE_ID = "cotransport_sim"
SIMULATION, FAULTS, SAFETY = (
    "cotransport_sim: simulation",
    "cotransport_sim: faults",
    "cotransport_sim: safety",
)
SLOW_FACTOR = 0.9
"""Realtime: a real-time factor below this over a window is a WARN (the run falls behind)."""


def agent_status_name(agent: str) -> str:
    return f"cotransport_sim: {agent} commands"


@dataclass(frozen=True)
class Status:
    """One ``diagnostic_msgs/DiagnosticStatus``: values as ``(key, text)``."""

    level: int
    name: str
    message: str
    values: tuple[tuple[str, str], ...]
    hardware_id: str = HARDWARE_ID


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, Mapping):
        return ", ".join(f"{k}: {_text(x)}" for k, x in v.items())
    if isinstance(v, list | tuple):
        return "; ".join(_text(x) for x in v)
    return "" if v is None else str(v)


def _values(pairs: Mapping[str, Any]) -> tuple[tuple[str, str], ...]:
    return tuple((k, _text(v)) for k, v in pairs.items())


@dataclass
class _Barriers:
    """The truth's barrier statistics of every step so far, added one batch at a time."""

    steps: int = 0
    below: dict[str, float] = field(default_factory=lambda: dict.fromkeys(("d", "v", "omega"), 0.0))
    minimum: dict[str, float] = field(
        default_factory=lambda: dict.fromkeys(("d", "v", "omega"), math.inf)
    )
    min_clearance: float = math.inf


class SimHealth:
    """The statuses of :mod:`this module <cotransport_sim.health>` for one episode. Call
    :meth:`statuses` once per window (the node: about 1 Hz of wall clock); it reads what the
    episode holds (counts, lost agents, the steps since the last call) and keeps the rest."""

    def __init__(self, episode: Episode, mode: str) -> None:
        self.episode = episode
        self.mode = mode
        self._window: tuple[float, int] | None = None
        self._seen: dict[str, tuple[int, int]] = {}
        self._barriers = _Barriers()

    def _verdict(self) -> dict[str, Any]:
        """The metrics :func:`cotransport_sim.safety.safety_failures` reads, for the steps so
        far (a run still going counts as completed so far)."""
        ep, b = self.episode, self._barriers
        if len(ep.steps) < b.steps:  # a reset: the record started over
            b = self._barriers = _Barriers()
        new = ep.steps[b.steps :]
        if new:
            f = ep.scenario.controller.follower
            states = np.array([s.truth.state.as_array() for s in new], dtype=float)
            clear = np.array([s.truth.min_clearance for s in new], dtype=float)
            dt = 1.0 / ep.scenario.timing.control_hz
            h = true_barriers(states, clear, f.delta_p, f.delta_v, f.delta_omega)
            for kind, values in h.items():
                stats = barrier_stats(values, dt)
                b.below[kind] += stats["below_zero_s"]
                if stats["min"] is not None:
                    b.minimum[kind] = min(b.minimum[kind], stats["min"])
            finite = clear[np.isfinite(clear)]
            if finite.size:
                b.min_clearance = min(b.min_clearance, float(finite.min()))
            b.steps = len(ep.steps)
        collisions = ep.steps[-1].truth.collisions if ep.steps else 0
        status = ep.status if ep.status != "aborted" else "completed"
        return {
            "status": status,
            "collisions": collisions,
            "min_clearance_m": b.min_clearance,
            "min_h_d": b.minimum["d"],
            "h_d_violation_s": b.below["d"],
            "h_v_violation_s": b.below["v"],
            "h_omega_violation_s": b.below["omega"],
        }

    def statuses(
        self,
        wall_s: float,
        state: str,
        inactive_steps: Mapping[str, int] | None = None,
        active: Mapping[str, bool] | None = None,
    ) -> list[Status]:
        """Every status now: ``wall_s`` is the wall clock (s, monotonic), ``state`` the
        simulator's (``waiting``, ``playing``, ``paused``, ``stopped``), ``inactive_steps``
        and ``active`` per agent what its diagnostics said."""
        ep = self.episode
        inactive_steps = inactive_steps or {}
        active = active or {}
        t_ns = ep.t_ns
        factor = math.nan
        if self._window is not None:
            w0, t0 = self._window
            if wall_s > w0 and t_ns >= t0:
                factor = (t_ns - t0) * 1e-9 / (wall_s - w0)
        self._window = (wall_s, t_ns)
        level, message = OK, state
        if state == "waiting":
            level, message = WARN, "waiting for the agents"
        elif state == "playing" and self.mode == "realtime" and factor < SLOW_FACTOR:
            level, message = WARN, f"behind the wall clock (real-time factor {factor:.2f})"
        elif state == "playing":
            message = f"playing at {factor:.2f}x real time" if math.isfinite(factor) else state
        out = [
            Status(
                level,
                SIMULATION,
                message,
                _values(
                    {
                        "state": state,
                        "mode": self.mode,
                        "t_s": t_ns * 1e-9,
                        "steps": len(ep.steps),
                        "real_time_factor": factor,
                        "agents": len(ep.world.names),
                        "lost_agents": sorted(ep.lost),
                    }
                ),
            )
        ]
        for a in ep.world.names:
            out.append(self._agent(a, inactive_steps.get(a, 0), active.get(a, True)))
        out.append(self._faults())
        m = self._verdict()
        failures = safety_failures(m)
        v = verdict(m)
        level = OK if v == "barrier-safe" else WARN if v == "collision-free" else ERROR
        out.append(
            Status(
                level,
                SAFETY,
                f"{v} so far" + (f": {'; '.join(failures)}" if failures else ""),
                _values({"verdict": v, "failures": failures, **m}),
            )
        )
        return out

    def _agent(self, a: str, inactive: int, active: bool) -> Status:
        ep = self.episode
        missed, rejected = ep.missed[a], ep.rejected[a]
        before = self._seen.get(a, (0, 0))
        self._seen[a] = (missed, rejected)
        lost = ep.lost.get(a)
        values: dict[str, Any] = {
            "missed_commands": missed,
            "late_commands": ep.late[a],
            "rejected_commands": rejected,
            **{f"rejected.{c}": n for c, n in ep.rejected_by_cause[a].items()},
            "inactive_steps": inactive,
            "active": active,
            "lost": lost is not None,
        }
        if lost is not None:
            values |= {"lost_at_s": lost[0], "lost_reason": lost[1]}
            level, message = ERROR, f"lost at t={lost[0]:.3f} s: {lost[1]}"
        elif not active:
            level, message = WARN, "inactive: answering with zero"
        elif missed > before[0] or rejected > before[1]:
            level = WARN
            message = (
                f"{missed - before[0]} missed, {rejected - before[1]} refused in the last window"
            )
        else:
            level, message = OK, "answering"
        return Status(level, agent_status_name(a), message, _values(values), a)

    def _faults(self) -> Status:
        report = self.episode.fault_report()
        if not report:
            return Status(OK, FAULTS, "no faults injected", ())
        acted = {
            "dropped_scans": sum(report.get("dropped_scans", {}).values()),
            "failed_steps": sum(report.get("failed_steps", {}).values()),
        }
        level = WARN if any(acted.values()) else OK
        message = (
            "faults acting: " + ", ".join(f"{k} {n}" for k, n in acted.items() if n)
            if level
            else "faults configured, none acted yet"
        )
        values = {
            **acted,
            **{f"dropped_scans.{a}": n for a, n in report.get("dropped_scans", {}).items() if n},
            **{f"failed_steps.{a}": n for a, n in report.get("failed_steps", {}).items()},
            "laser_failures": len(report.get("laser_failures", [])),
            "agent_failures": len(report.get("agent_failures", [])),
            "odom_bias": len(report.get("odom_bias", [])),
            "sensor_delay_steps": report.get("sensor_delay_steps", 0),
            "scan_dropout_probability": report.get("scan_dropout_probability", 0.0),
        }
        return Status(level, FAULTS, message, _values(values))
