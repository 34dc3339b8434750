"""The simulator's control through ``simulation_interfaces``, ROS 2 Jazzy's common simulator API
(the one Gazebo offers): ``~/get_simulation_state``, ``~/set_simulation_state``,
``~/step_simulation`` (a step count; it answers once the steps are taken) and
``~/reset_simulation``, beside the ``std_srvs/Trigger`` services.

The package is optional (no pip wheel has it; a system install or the Docker image does): when
it does not import, :func:`offer_simulation_interfaces` offers nothing. :class:`SimulationControl`
maps the requests onto the simulator node's operations and fills the responses by field name;
it imports neither rclpy nor the package, so its rules are tested with stand-in messages.
The numbers are those of simulation_interfaces 2.1.0 (``msg/SimulationState.msg``,
``msg/Result.msg``, ``srv/SetSimulationState.srv``, ``srv/ResetSimulation.srv``).
"""

from __future__ import annotations

from typing import Any, Protocol

STATE_STOPPED, STATE_PLAYING, STATE_PAUSED, STATE_QUITTING = 0, 1, 2, 3
STATES = {"stopped": STATE_STOPPED, "playing": STATE_PLAYING, "paused": STATE_PAUSED}
RESULT_FEATURE_UNSUPPORTED, RESULT_OK, RESULT_INCORRECT_STATE, RESULT_OPERATION_FAILED = 0, 1, 3, 4
ALREADY_IN_TARGET_STATE, STATE_TRANSITION_ERROR, INCORRECT_TRANSITION = 101, 102, 103
SCOPE_DEFAULT, SCOPE_TIME, SCOPE_STATE, SCOPE_SPAWNED, SCOPE_ALL = 0, 1, 2, 4, 255

TRIGGER_SERVICES = ("pause", "resume", "step", "reset")
"""The simulator's ``std_srvs/Trigger`` services (``~/<name>``)."""

SERVICES = {
    "get_simulation_state": "GetSimulationState",
    "set_simulation_state": "SetSimulationState",
    "step_simulation": "StepSimulation",
    "reset_simulation": "ResetSimulation",
}
"""Service name under the node (``~/...``) -> its type in ``simulation_interfaces.srv``."""


class Simulator(Protocol):
    """What the simulator node offers (``cotransport_sim.sim_node.SimNode``)."""

    def control_state(self) -> str: ...
    def pause(self) -> tuple[bool, str]: ...
    def resume(self) -> tuple[bool, str]: ...
    async def step(self, count: int = 1) -> tuple[bool, str]: ...
    def reset(self) -> tuple[bool, str]: ...
    def quit(self) -> tuple[bool, str]: ...


def _result(res: Any, code: int, message: str = "") -> Any:
    res.result.result = code
    res.result.error_message = message
    return res


class SimulationControl:
    """The four services' callbacks over a :class:`Simulator`.

    States: ``STATE_PLAYING`` while the run advances, ``STATE_PAUSED`` while paused,
    ``STATE_STOPPED`` before the agents connected and once the run is over. Set: playing
    resumes, paused pauses, stopped pauses and resets to t = 0 (the standard's "pausing and
    resetting"), quitting ends and saves the run (the node exits); others are unsupported.
    Reset resets everything whatever the scope (time and state cannot be reset apart here, and
    nothing is ever spawned)."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim

    def get_state(self, req: Any, res: Any) -> Any:
        res.state.state = STATES[self.sim.control_state()]
        return _result(res, RESULT_OK)

    def set_state(self, req: Any, res: Any) -> Any:
        target, now = int(req.state.state), self.sim.control_state()
        if target == STATES.get(now):
            return _result(res, ALREADY_IN_TARGET_STATE, f"already {now}")
        if target == STATE_PLAYING:
            ok, message = self.sim.resume()
        elif target == STATE_PAUSED:
            if now == "stopped":
                return _result(res, INCORRECT_TRANSITION, "stopped: nothing to pause")
            ok, message = self.sim.pause()
        elif target == STATE_STOPPED:
            self.sim.pause()
            ok, message = self.sim.reset()
        elif target == STATE_QUITTING:
            ok, message = self.sim.quit()
        else:
            return _result(res, RESULT_FEATURE_UNSUPPORTED, f"state {target} is not supported")
        return _result(res, RESULT_OK if ok else STATE_TRANSITION_ERROR, "" if ok else message)

    async def step(self, req: Any, res: Any) -> Any:
        count = int(req.steps)
        if count < 1:
            return _result(res, RESULT_OPERATION_FAILED, "steps must be at least 1")
        if self.sim.control_state() != "paused":
            return _result(res, RESULT_OPERATION_FAILED, "the simulation is not paused")
        ok, message = await self.sim.step(count)
        return _result(res, RESULT_OK if ok else RESULT_OPERATION_FAILED, "" if ok else message)

    def reset(self, req: Any, res: Any) -> Any:
        ok, message = self.sim.reset()
        return _result(res, RESULT_OK if ok else RESULT_INCORRECT_STATE, "" if ok else message)

    def callbacks(self) -> dict[str, Any]:
        """Service name -> callback, in :data:`SERVICES` order."""
        return {
            "get_simulation_state": self.get_state,
            "set_simulation_state": self.set_state,
            "step_simulation": self.step,
            "reset_simulation": self.reset,
        }


def offer_simulation_interfaces(node: Any, waiting_group: Any = None) -> SimulationControl | None:
    """Create the four services on ``node`` (``~/<name>``) if ``simulation_interfaces``
    imports; else offer nothing and return ``None``. ``step_simulation`` waits for its steps,
    so it goes into ``waiting_group`` (a reentrant callback group: a waiting callback must not
    hold the group the wrench subscriptions and timers run in)."""
    try:
        import simulation_interfaces.srv as srv
    except ImportError:
        return None
    control = SimulationControl(node)
    for name, callback in control.callbacks().items():
        group = waiting_group if name == "step_simulation" else None
        node.create_service(
            getattr(srv, SERVICES[name]), f"~/{name}", callback, callback_group=group
        )
    return control
