"""A scripted operator for a leader with ``controller.leader.input: cmd_vel`` (pure, no ROS).

The script is a list of ``{t, vx, vy, omega}`` entries (``controller.leader.cmd_vel_script``,
:class:`~cotransport_agent.config.TimedTwist`). Each holds from its ``t`` until the next entry
(zero-order hold), the last one to the end; before the first there is no command. The operator
sends the command it holds continuously, as a teleop node does, so a command it gives is always
fresh (the leader's timeout only fires when nothing arrives). In-process,
:class:`ScriptedOperator` gives the runner the command of each step; over ROS,
``python -m cotransport_agent.cmd_vel_script`` publishes the same script.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from cotransport_agent.config import LeaderGains, TimedTwist
from cotransport_agent.observation import Twist2D


class ScriptedOperator:
    """The command a script holds at each time (zero-order hold), stamped with that time."""

    def __init__(self, script: Sequence[TimedTwist]) -> None:
        self.script = list(script)
        self._starts = [round(e.t * 1e9) for e in self.script]

    def entry(self, t_ns: int) -> TimedTwist | None:
        """The entry that holds at ``t_ns`` (``None`` before the first)."""
        k = bisect.bisect_right(self._starts, t_ns) - 1
        return self.script[k] if k >= 0 else None

    def command(self, t_ns: int) -> Twist2D | None:
        """What the operator sends at ``t_ns``: the entry that holds, stamped ``t_ns``."""
        e = self.entry(t_ns)
        return None if e is None else Twist2D(e.vx, e.vy, e.omega, t_ns)


class ScriptError(ValueError):
    """A script that cannot be used; ``str()`` is ``<where>: <rule>``."""


def parse_script(data: Any, where: str = "cmd_vel_script") -> list[TimedTwist]:
    """The validated script of plain data (a list of mappings)."""
    try:
        return LeaderGains(cmd_vel_script=data).cmd_vel_script
    except ValidationError as e:
        err = e.errors()[0]
        loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err["loc"][1:])
        msg = err["msg"].removeprefix("Value error, ")
        raise ScriptError(f"{where}{loc}: {msg}") from None


def _find_script(path: Path, depth: int = 0) -> Any:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ScriptError(f"{path}: cannot read file ({e.strerror})") from None
    except yaml.YAMLError:
        raise ScriptError(f"{path}: invalid YAML") from None
    if isinstance(data, list):
        return data
    if not isinstance(data, dict):
        raise ScriptError(f"{path}: neither a list of timed Twists nor a scenario")
    leader = (data.get("controller") or {}).get("leader") or {}
    if isinstance(leader, dict) and "cmd_vel_script" in leader:
        return leader["cmd_vel_script"]
    if isinstance(data.get("extends"), str) and depth < 8:
        return _find_script(path.parent / data["extends"], depth + 1)
    raise ScriptError(f"{path}: no controller.leader.cmd_vel_script")


def load_script(path: str | Path) -> list[TimedTwist]:
    """The script in a YAML file: the list itself or a scenario's
    ``controller.leader.cmd_vel_script`` (raises :class:`ScriptError`)."""
    p = Path(path)
    script = parse_script(_find_script(p), f"{p}: cmd_vel_script")
    if not script:
        raise ScriptError(f"{p}: cmd_vel_script: the script is empty")
    return script
