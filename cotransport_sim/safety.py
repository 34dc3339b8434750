"""The verdicts on one run: is it *barrier-safe*, is it *collision-free*, and which rules broke.

Both verdicts are judged on the ground truth, never on what the agents believe:
h_d = clearance^2 - delta_p^2 with the clearance between the load's outline and every obstacle
(27), h_v = delta_v^2 - |v|^2 (28) and h_omega = delta_omega^2 - omega^2 (29) of the true load
state (``cotransport_sim.recording``).

**Barrier-safe** (the verdict that counts; :func:`is_safe`) means all of:

- the run completed and the load never touched an obstacle (collision-free, below);
- h_d < 0 for at most :data:`H_D_LIMIT_S` in total, and min h_d >= :data:`H_D_FLOOR`;
- h_v and h_omega each below zero for at most :data:`RATE_LIMIT_S` in total.

**Collision-free** (:func:`is_collision_free`): the run completed, 0 collisions and a min
clearance > 0. The actuator bound is not a rule: commands are scaled into it, so a run's
``saturation_s`` says how long an agent was at its bound instead. Tools (the summary line, sweep
tables and plots, docs/robustness.md, tests) all ask these functions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

H_D_LIMIT_S = 0.2
"""Longest total time (s) any h_d may be below zero."""
H_D_FLOOR = -0.02
"""Lowest h_d allowed (m^2): with delta_p = 0.3 m, a clearance of 0.265 m."""
RATE_LIMIT_S = 0.2
"""Longest total time (s) h_v, and separately h_omega, may be below zero."""


def _num(m: Mapping[str, Any], key: str, default: float) -> float:
    v = m.get(key)
    if v is None or v == "":
        return default
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def collision_failures(m: Mapping[str, Any]) -> list[str]:
    """The rules of *collision-free* a run's metrics break (empty: collision-free)."""
    out = []
    if m.get("status") != "completed":
        out.append(f"status {m.get('status')}")
    if _num(m, "collisions", 0.0) != 0:
        out.append(f"{m.get('collisions')} collisions")
    if not _num(m, "min_clearance_m", math.inf) > 0.0:
        out.append("clearance not > 0")
    return out


def safety_failures(m: Mapping[str, Any]) -> list[str]:
    """The rules of *barrier-safe* a run's metrics break (empty: barrier-safe)."""
    out = collision_failures(m)
    t = _num(m, "h_d_violation_s", 0.0)
    if not t <= H_D_LIMIT_S:
        out.append(f"h_d < 0 for {t:.2f} s")
    low = _num(m, "min_h_d", math.inf)
    if not low >= H_D_FLOOR:
        out.append(f"min h_d {low:.4f} m^2")
    for key, what in (("h_v_violation_s", "h_v"), ("h_omega_violation_s", "h_omega")):
        t = _num(m, key, 0.0)
        if not t <= RATE_LIMIT_S:
            out.append(f"{what} < 0 for {t:.2f} s")
    return out


def is_safe(m: Mapping[str, Any]) -> bool:
    """Barrier-safe: every rule of the module docstring holds."""
    return not safety_failures(m)


def is_collision_free(m: Mapping[str, Any]) -> bool:
    """Completed without touching anything."""
    return not collision_failures(m)


def verdict(m: Mapping[str, Any]) -> str:
    """``barrier-safe``, ``collision-free`` (but not barrier-safe) or ``unsafe``."""
    if is_safe(m):
        return "barrier-safe"
    return "collision-free" if is_collision_free(m) else "unsafe"
