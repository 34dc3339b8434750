"""Controller diagnostics as ``diagnostic_msgs/KeyValue`` pairs (pure, no ROS).

Each top-level key of a command's diagnostics becomes one KeyValue whose value is JSON (floats
keep every bit: ``json`` writes ``repr``; non-finite values are ``NaN`` / ``Infinity``), so a
tool reads exactly what the controller reported. For tools only: no agent reads another's.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Iterable, Mapping
from typing import Any

STAMP_KEY = "stamp_ns"
"""The last KeyValue of a status in a batch: that step's sensor time [ns]."""
OK, WARN, ERROR, STALE = 0, 1, 2, 3
"""``diagnostic_msgs/DiagnosticStatus`` levels."""
INACTIVE = "inactive"
"""The ``status`` of a step an inactive agent answered with zero (``~/deactivate``)."""


def _plain(v: Any) -> Any:
    """numpy scalars and arrays as Python values (anything else: its ``str``)."""
    if hasattr(v, "tolist"):
        return v.tolist()
    return str(v)


_INF = float("inf")
_FLOAT_REPR = float.__repr__
_INT_REPR = int.__repr__
_CONSTANTS: dict[str, Any] = {
    "true": True,
    "false": False,
    "null": None,
    "NaN": float("nan"),
    "Infinity": _INF,
    "-Infinity": -_INF,
}
_NUMBER = re.compile(r"-?(?:0|[1-9][0-9]*)(\.[0-9]+)?([eE][-+]?[0-9]+)?")
"""A JSON number (ASCII digits only, as JSON has)."""


@functools.lru_cache(maxsize=512)
def _json_text(v: str) -> str:
    return json.dumps(v)


def encode_value(v: Any) -> str:
    """``json.dumps(v)`` (numpy values as Python ones), the same text, faster for the plain
    scalars that make up most diagnostics."""
    t = type(v)
    if t is float:
        if v != v:
            return "NaN"
        if v == _INF:
            return "Infinity"
        if v == -_INF:
            return "-Infinity"
        return _FLOAT_REPR(v)
    if t is bool:
        return "true" if v else "false"
    if t is int:
        return _INT_REPR(v)
    if v is None:
        return "null"
    if t is str and len(v) <= 64:
        return _json_text(v)
    return json.dumps(v, default=_plain)


def decode_value(v: str) -> Any:
    """``json.loads(v)``, or ``v`` itself when it is not JSON; the same value, faster for the
    plain scalars."""
    c = _CONSTANTS.get(v, _CONSTANTS)
    if c is not _CONSTANTS:
        return c
    m = _NUMBER.fullmatch(v)
    try:
        if m is not None:
            return float(v) if m.group(1) or m.group(2) else int(v)
        return json.loads(v)
    except ValueError:
        return v


def encode_values(diagnostics: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``(key, json)`` pairs of a plain diagnostics mapping."""
    return [(str(k), encode_value(v)) for k, v in diagnostics.items()]


def decode_values(pairs: Iterable[tuple[str, str]]) -> dict[str, Any]:
    """Inverse of :func:`encode_values` (a value that is not JSON stays a string)."""
    return {k: decode_value(v) for k, v in pairs}


def level_of(diagnostics: Mapping[str, Any]) -> tuple[int, str]:
    """Status level and one-line message: ERROR when the step did not run normally or the QP
    failed, WARN when the QP had to relax a barrier or the agent is inactive (it answered with
    zero: ``~/deactivate``), else OK."""
    status = str(diagnostics.get("status", "ok"))
    qp = diagnostics.get("qp_status")
    if status == INACTIVE:
        return WARN, "inactive: answering with zero"
    if status != "ok" or qp == "failed":
        return ERROR, status if status != "ok" else "qp failed"
    if qp == "relaxed":
        return WARN, "qp relaxed"
    return OK, f"qp {qp}" if qp is not None else "ok"


def status_fields(
    agent: str, diagnostics: Mapping[str, Any], stamp_ns: int | None = None
) -> tuple[int, str, str, str, list[tuple[str, str]]]:
    """``(level, name, message, hardware_id, values)`` of one step's DiagnosticStatus named
    after ``agent``: every key a value holding JSON; with ``stamp_ns``, one value more, last,
    ``stamp_ns`` (the step's sensor time, in ns), as in a batch. A key of the diagnostics that
    happens to be named ``stamp_ns`` stays an ordinary value: only the last one is the stamp."""
    level, message = level_of(diagnostics)
    values = encode_values(diagnostics)
    if stamp_ns is not None:
        values.append((STAMP_KEY, str(int(stamp_ns))))
    return level, agent, message, agent, values
