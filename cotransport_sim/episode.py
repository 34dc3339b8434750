"""One closed-loop run from the simulator's side: the world, the run limits, the record.

Both shells drive an :class:`Episode`: the in-process runner (:mod:`cotransport_sim.run`) and the
ROS simulator node (:mod:`cotransport_sim.sim_node`). It steps the world with the agents'
wrenches, checks divergence, keeps ground truth per step and files each agent's diagnostics
under the sensor time they answer (over ROS they arrive on their own topic, in any order), so
both shells build the same :class:`~cotransport_sim.recording.RunRecord` and the same outputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from cotransport_agent.allocation import within_limits
from cotransport_agent.perception import scan_points
from cotransport_msgs_py.types import Wrench
from cotransport_sim.recording import RunRecord, command_limits
from cotransport_sim.scenario import Scenario
from cotransport_sim.world import SensorReading, Truth, World


@dataclass(frozen=True, slots=True)
class StepRecord:
    """Ground truth of one control step, answering the sensors of ``stamp_ns``."""

    stamp_ns: int
    truth: Truth
    applied: dict[str, Wrench]
    moving: np.ndarray
    hits: np.ndarray


class Episode:
    """``reset`` once, then ``step(wrenches)`` until :attr:`done`; :meth:`record` at the end."""

    def __init__(self, scenario: Scenario, seed: int | None = None, mode: str = "in_process"):
        if seed is not None:
            scenario = scenario.model_copy(update={"seed": int(seed)})
        self.scenario = scenario
        self.mode = mode
        self.world = World()
        self._limits = command_limits(scenario)
        self.on_rejection: Callable[[str], None] | None = None
        """Called with a message the first time each agent's command is rejected for each
        cause (:meth:`note_rejected`)."""
        self.reset()

    def reset(self) -> dict[str, SensorReading]:
        """Rebuild the world at t = 0 and forget everything recorded."""
        self.readings = self.world.reset(self.scenario)
        self.steps: list[StepRecord] = []
        self.diagnostics: dict[int, dict[str, dict[str, Any]]] = {}
        self.latest_diagnostics: dict[str, tuple[int, dict[str, Any]]] = {}
        """Each agent's newest diagnostics as ``(stamp_ns, diagnostics)`` (over ROS they come
        after their step, several steps at once)."""
        self.missed = dict.fromkeys(self.world.names, 0)
        self.late = dict.fromkeys(self.world.names, 0)
        self.rejected = dict.fromkeys(self.world.names, 0)
        self.lost: dict[str, tuple[float, str]] = {}
        self._frozen: dict[str, Wrench] = {}
        self.failed_steps = dict.fromkeys(self.world.names, 0)
        self.first_rejection: dict[str, tuple[float, str]] = {}
        self.rejected_by_cause: dict[str, dict[str, int]] = {n: {} for n in self.world.names}
        """Per agent, its refused commands by cause (:data:`REJECTION_CAUSES`)."""
        self.status, self.status_time_s, self.status_reason = "completed", None, ""
        self.done = False
        return self.readings

    @property
    def t_ns(self) -> int:
        return self.world.t_ns

    def note_diagnostics(self, agent: str, stamp_ns: int, diagnostics: dict[str, Any]) -> None:
        """File ``agent``'s diagnostics of the command that answered sensor time ``stamp_ns``
        (the per-barrier list is not kept: the record uses the summary values)."""
        if agent in self.missed:
            kept = {k: v for k, v in diagnostics.items() if k != "barriers"}
            self.diagnostics.setdefault(int(stamp_ns), {})[agent] = kept
            newest = self.latest_diagnostics.get(agent)
            if newest is None or stamp_ns >= newest[0]:
                self.latest_diagnostics[agent] = (int(stamp_ns), kept)

    def screen(self, agent: str, wrench: Wrench) -> Wrench:
        """``wrench`` if it is a command ``agent`` can give, else zero for its step, counted in
        ``rejected_commands``: a non-finite value, or a force or moment beyond the agent's
        actuator bound (two attachment points at ``max_point_force_n``). The physics never
        sees a rejected command."""
        limit = self._limits.get(agent)
        if not wrench.is_finite():
            self.note_rejected(agent, "a non-finite wrench", "non_finite", "finite numbers")
        elif not within_limits(wrench, limit, BOUND_RTOL):
            f_max, m_max = limit
            self.note_rejected(
                agent,
                f"|F| = {math.hypot(wrench.fx, wrench.fy):.4g} N, |M| = {abs(wrench.mz):.4g} N m "
                "beyond its bound",
                "bound",
                f"|F| <= {f_max:.4g} N and |M| <= {m_max:.4g} N m",
            )
        else:
            return wrench
        return Wrench(0.0, 0.0, 0.0, wrench.stamp_ns)

    def note_rejected(
        self, agent: str, reason: str, cause: str = "malformed", expected: str = ""
    ) -> bool:
        """Count a command of ``agent`` that was refused for ``cause`` (one of
        :data:`REJECTION_CAUSES`), saying what it was (``reason``) and what was ``expected``;
        True the first time for that agent and cause: :attr:`on_rejection` is called then (the
        shells log once per agent and cause, with the expected value)."""
        if agent not in self.rejected:
            return False
        self.rejected[agent] += 1
        causes = self.rejected_by_cause[agent]
        causes[cause] = causes.get(cause, 0) + 1
        self.first_rejection.setdefault(agent, (self.world.t, reason))
        if causes[cause] > 1:
            return False
        if self.on_rejection is not None:
            want = f"; expected {expected}" if expected else ""
            self.on_rejection(
                f"{agent}: command rejected at t={self.world.t:.3f} s ({reason}{want}); it "
                "applies zero for that step (counted in rejected_commands; logged once per "
                f"agent and cause: {cause})"
            )
        return True

    def note_lost(self, agent: str, reason: str) -> None:
        """``agent`` is lost from now on (its process exited, or it stopped answering): it
        applies zero; with ``sim.on_agent_lost: abort`` the run ends here."""
        if agent in self.lost or agent not in self.rejected:
            return
        self.lost[agent] = (self.world.t, reason)
        if self.scenario.sim.on_agent_lost == "abort":
            self.abort(f"agent {agent} lost at t={self.world.t:.3f} s: {reason}")

    def note_missed(self, agent: str) -> None:
        """``agent``'s command for the current step did not arrive (lockstep timeout)."""
        self.missed[agent] += 1

    def step(
        self,
        wrenches: Mapping[str, Wrench],
        on_reading: Callable[[str, SensorReading], None] | None = None,
    ) -> dict[str, SensorReading]:
        """Hold ``wrenches`` for one control period (missing agents apply zero) and record.

        ``on_reading(agent, reading)`` is called with each agent's new reading as soon as it is
        made (in team order; :attr:`readings` holds the ones made so far, :attr:`done` is
        already decided), so that a node can send it while the rest are made; the step is
        recorded after the last."""
        if self.done:
            raise RuntimeError("the episode is over: reset() it")
        limits = self.scenario.run
        stamp = self.world.t_ns
        wrenches = {name: self.screen(name, w) for name, w in wrenches.items()}
        wrenches = self._agent_failures(wrenches, stamp)
        bad = _divergence(wrenches, limits.divergence_force_n)
        self.world.advance(wrenches)
        for name, w in wrenches.items():
            if w.stamp_ns != stamp:
                self.late[name] += 1
        state = self.world.state()
        speed = math.hypot(state.vx, state.vy)
        if bad is None and not state.is_finite():
            bad = "the load state is not finite"
        if bad is None and speed > limits.divergence_speed_mps:
            bad = f"load speed {speed:.3g} m/s beyond run.divergence_speed_mps"
        if bad is not None:
            self.status, self.status_time_s, self.status_reason = "diverged", self.world.t, bad
            self.done = True
        elif limits.stop_on_collision and self.world.collisions:
            self.done = True
        self.readings = {}
        for name, reading in self.world.sense():
            self.readings[name] = reading
            if on_reading is not None:
                on_reading(name, reading)
        truth = self.world.truth()  # its clearance after the sensors: they go out sooner
        moving = _moving_origins(self.world)
        self.steps.append(
            StepRecord(stamp, truth, self.world.applied(), moving, _hits(self.readings))
        )
        return self.readings

    def _agent_failures(self, wrenches: Mapping[str, Wrench], stamp: int) -> dict[str, Wrench]:
        """``faults.agent_failures``: from its ``at_s`` a silent agent applies zero and a
        frozen one its last command from before (counted in ``failed_steps``)."""
        out = dict(wrenches)
        t = stamp * 1e-9
        for fail in self.scenario.faults.agent_failures:
            name = fail.agent
            if t + 1e-12 < fail.at_s:
                if name in out:
                    self._frozen[name] = out[name]
                continue
            self.failed_steps[name] += 1
            if fail.mode == "silent":
                out[name] = Wrench(0.0, 0.0, 0.0, stamp)
            else:
                held = self._frozen.get(name, Wrench(0.0, 0.0, 0.0, stamp))
                out[name] = Wrench(held.fx, held.fy, held.mz, stamp)
        return out

    def abort(self, reason: str) -> None:
        """End the episode early (interrupted, a crashed agent...)."""
        if self.status == "completed":
            t = self.steps[-1].truth.t_ns * 1e-9 if self.steps else 0.0
            self.status, self.status_time_s, self.status_reason = "aborted", t, reason
        self.done = True

    def fault_report(self) -> dict[str, Any]:
        """What ``faults`` did in this run (empty without faults)."""
        f = self.scenario.faults
        if not f.any:
            return {}
        return {
            "scan_dropout_probability": f.scan_dropout_probability,
            "dropped_scans": dict(self.world.dropped_scans),
            "sensor_delay_steps": f.sensor_delay_steps,
            "laser_failures": [lf.model_dump() for lf in f.laser_failures],
            "odom_bias": [b.model_dump() for b in f.odom_bias],
            "agent_failures": [a.model_dump() for a in f.agent_failures],
            "failed_steps": {n: k for n, k in self.failed_steps.items() if k},
        }

    def record(self, wall_time_s: float = 0.0) -> RunRecord:
        """The :class:`RunRecord` of everything stepped so far."""
        rec = RunRecord(self.scenario, mode=self.mode)
        for s in self.steps:
            rec.add(s.truth, s.applied, self.diagnostics.get(s.stamp_ns, {}), s.moving)
            rec.hits.append(s.hits)
        for name, n in self.missed.items():
            rec.agents[name].missed_commands = n
            rec.agents[name].late_commands = self.late[name]
            rec.agents[name].rejected_commands = self.rejected[name]
        rec.faults = self.fault_report()
        rec.lost_agents = [
            {"agent": name, "t_s": t, "reason": why} for name, (t, why) in self.lost.items()
        ]
        rec.status, rec.status_time_s, rec.status_reason = (
            self.status,
            self.status_time_s,
            self.status_reason,
        )
        if rec.status == "completed" and rec.collisions:
            rec.status = "collision"
        rec.wall_time_s = wall_time_s
        return rec


REJECTION_CAUSES = ("malformed", "frame", "stamp", "stale", "non_finite", "bound")
"""Why a command is refused: bytes that are no WrenchStamped, a frame other than
``load_aligned``, a stamp that is no step's time, (lockstep) an earlier step's time it had not
answered, a non-finite value, a force or moment beyond the agent's actuator bound."""

BOUND_RTOL = 1e-6
"""Rounding allowed above an actuator bound before a command counts as beyond it."""


def _divergence(wrenches: Mapping[str, Wrench], limit: float) -> str | None:
    """An applied force beyond ``limit`` (the wrenches are screened: all finite)."""
    for name, w in wrenches.items():
        if math.hypot(w.fx, w.fy) > limit:
            return f"{name} commanded |F| = {math.hypot(w.fx, w.fy):.3g} N > run.divergence_force_n"
    return None


def _moving_origins(world: World) -> np.ndarray:
    return np.array([p for p, _ in world.obstacles.moving_offsets(world.t)]).reshape(-1, 2)


def _hits(readings: Mapping[str, SensorReading]) -> np.ndarray:
    """World-frame laser hit points of this step (for the report only), placed with the load
    pose each agent senses."""
    pts = []
    for r in readings.values():
        pose = (r.odom.x, r.odom.y, r.odom.theta)
        pts += [scan_points(s, pose) for s in r.scans]
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def warm_up_world(scenario: Scenario, steps: int = 2) -> None:
    """Step a throwaway world of ``scenario`` ``steps`` times, every agent applying nothing,
    so that the physics', lasers' and screening kernels are loaded (or compiled) before a
    run: the launcher's preload and precompile step both do this."""
    episode = Episode(scenario, 0)
    for _ in range(steps):
        episode.step({n: Wrench(0.0, 0.0, 0.0, episode.t_ns) for n in scenario.agent_names()})
