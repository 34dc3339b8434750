"""The verdict on one run: is it *safe*, and if not, which rule did it break.

Safe means all of: the run completed, 0 collisions, min clearance > 0, speed and spin
violations each under ``VIOLATION_LIMIT_S``, and every agent's peak force within its actuator
bound. Tools (sweep tables and plots, docs/robustness.md, tests) all ask this one function.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

VIOLATION_LIMIT_S = 1.0
"""Longest total time (s) the load may spend above delta_v or delta_omega."""


def _num(m: Mapping[str, Any], key: str, default: float) -> float:
    v = m.get(key)
    if v is None:
        return default
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def safety_failures(m: Mapping[str, Any]) -> list[str]:
    """The safety rules a run's metrics break (empty: safe)."""
    out = []
    if m.get("status") != "completed":
        out.append(f"status {m.get('status')}")
    if _num(m, "collisions", 0.0) != 0:
        out.append(f"{m.get('collisions')} collisions")
    if not _num(m, "min_clearance_m", math.inf) > 0.0:
        out.append("clearance not > 0")
    for key, what in (("speed_violation_s", "speed"), ("omega_violation_s", "spin")):
        if not _num(m, key, 0.0) < VIOLATION_LIMIT_S:
            out.append(f"{what} violation {m.get(key)} s")
    if m.get("force_within_bound") is False:
        out.append("force beyond the actuator bound")
    return out


def is_safe(m: Mapping[str, Any]) -> bool:
    """All the safety rules hold (see the module docstring)."""
    return not safety_failures(m)
