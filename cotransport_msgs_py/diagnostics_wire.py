"""Controller diagnostics as ``diagnostic_msgs/KeyValue`` pairs (pure, no ROS).

Each top-level key of a command's diagnostics becomes one KeyValue whose value is JSON (floats
keep every bit: ``json`` writes ``repr``; non-finite values are ``NaN`` / ``Infinity``), so a
tool reads exactly what the controller reported. For tools only: no agent reads another's.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

STAMP_KEY = "stamp_ns"
"""The last KeyValue of a status in a batch: that step's sensor time [ns]."""
OK, WARN, ERROR = 0, 1, 2
"""``diagnostic_msgs/DiagnosticStatus`` levels."""


def _plain(v: Any) -> Any:
    """numpy scalars and arrays as Python values (anything else: its ``str``)."""
    if hasattr(v, "tolist"):
        return v.tolist()
    return str(v)


def encode_values(diagnostics: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``(key, json)`` pairs of a plain diagnostics mapping."""
    return [(str(k), json.dumps(v, default=_plain)) for k, v in diagnostics.items()]


def decode_values(pairs: Iterable[tuple[str, str]]) -> dict[str, Any]:
    """Inverse of :func:`encode_values` (a value that is not JSON stays a string)."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def level_of(diagnostics: Mapping[str, Any]) -> tuple[int, str]:
    """Status level and one-line message: ERROR when the step did not run normally or the QP
    failed, WARN when the QP had to relax a barrier, else OK."""
    status = str(diagnostics.get("status", "ok"))
    qp = diagnostics.get("qp_status")
    if status != "ok" or qp == "failed":
        return ERROR, status if status != "ok" else "qp failed"
    if qp == "relaxed":
        return WARN, "qp relaxed"
    return OK, f"qp {qp}" if qp is not None else "ok"
