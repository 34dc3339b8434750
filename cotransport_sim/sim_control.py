"""The simulator's control through ``simulation_interfaces``, ROS 2 Jazzy's common simulator API
(the one Gazebo offers): ``~/get_simulator_features`` (what the standard asks every simulator
for), ``~/get_simulation_state``, ``~/set_simulation_state``, ``~/step_simulation`` (a step
count; it answers once the steps are taken), ``~/reset_simulation`` and the ``SimulateSteps``
action ``~/simulate_steps`` (feedback after each step, cancellable), beside the
``std_srvs/Trigger`` services.

The package is optional (no pip wheel has it; a system install or the Docker image does): when
it does not import, :func:`offer_simulation_interfaces` offers nothing. :class:`SimulationControl`
maps the requests onto the simulator node's operations and fills the responses by field name;
it imports neither rclpy nor the package, so its rules are tested with stand-in messages.
The numbers are those of simulation_interfaces 2.1.0 (``msg/SimulationState.msg``,
``msg/Result.msg``, ``msg/SimulatorFeatures.msg``, ``srv/SetSimulationState.srv``,
``srv/ResetSimulation.srv``, ``action/SimulateSteps.action``).

**The action and the lean executor.** An action server is a waitable of several entities, which
:class:`~cotransport_msgs_py.lean.LeanExecutor` refuses (serving it there would cost the
lockstep loop on every wake-up). So :func:`offer_simulate_steps` serves it on a node of its own
(``<sim>_actions``, no parameter services, no rosout) spun by rclpy's executor in threads of
its own, which waits in rcl, without the GIL, until a goal comes: the lockstep loop never sees
it. A goal's steps are handed to the simulator's thread (:class:`StepRequests`: a queue and a
guard condition of the simulator node) and taken there, as ``~/step_simulation`` takes them;
the action's thread watches their progress for the feedback and hands a cancel back the same
way. It works in both timing modes.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

STATE_STOPPED, STATE_PLAYING, STATE_PAUSED, STATE_QUITTING = 0, 1, 2, 3
STATES = {"stopped": STATE_STOPPED, "playing": STATE_PLAYING, "paused": STATE_PAUSED}
RESULT_FEATURE_UNSUPPORTED, RESULT_OK, RESULT_INCORRECT_STATE, RESULT_OPERATION_FAILED = 0, 1, 3, 4
ALREADY_IN_TARGET_STATE, STATE_TRANSITION_ERROR, INCORRECT_TRANSITION = 101, 102, 103
SCOPE_DEFAULT, SCOPE_TIME, SCOPE_STATE, SCOPE_SPAWNED, SCOPE_ALL = 0, 1, 2, 4, 255
SIMULATION_RESET, SIMULATION_STATE_GETTING, SIMULATION_STATE_SETTING = 20, 24, 25
SIMULATION_STATE_PAUSE = 26
STEP_SIMULATION_SINGLE, STEP_SIMULATION_MULTIPLE, STEP_SIMULATION_ACTION = 31, 32, 33
FEATURES = (
    SIMULATION_RESET,
    SIMULATION_STATE_GETTING,
    SIMULATION_STATE_SETTING,
    SIMULATION_STATE_PAUSE,
    STEP_SIMULATION_SINGLE,
    STEP_SIMULATION_MULTIPLE,
)
"""What ``~/get_simulator_features`` lists (``STEP_SIMULATION_ACTION`` too where the action is
served). Not SIMULATION_RESET_TIME / _STATE: a reset resets time and state together, whatever
the scope. No entity, spawning or world interfaces."""
CUSTOM_INFO = (
    "cotransport: a planar pymunk world of one load carried by agents (docs/ros.md); steps are "
    "control steps; a reset resets time and state together"
)
STEPS_ACTION = "simulate_steps"
"""The ``SimulateSteps`` action under the simulator node (``~/simulate_steps``)."""

TRIGGER_SERVICES = ("pause", "resume", "step", "reset")
"""The simulator's ``std_srvs/Trigger`` services (``~/<name>``)."""

SERVICES = {
    "get_simulator_features": "GetSimulatorFeatures",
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
    def request_steps(self, count: int) -> tuple[bool, str, Any]: ...
    def cancel_steps(self, taken: Any) -> None: ...
    def reset(self) -> tuple[bool, str]: ...
    def quit(self) -> tuple[bool, str]: ...

    @property
    def steps(self) -> int: ...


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
        self.action = False
        """Whether the ``SimulateSteps`` action is served (:func:`offer_simulate_steps`)."""

    def get_features(self, req: Any, res: Any) -> Any:
        res.features.features = [*FEATURES, *([STEP_SIMULATION_ACTION] if self.action else [])]
        res.features.spawn_formats = []
        res.features.custom_info = CUSTOM_INFO
        return res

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
            "get_simulator_features": self.get_features,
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


@dataclass
class StepTicket:
    """One ``SimulateSteps`` goal's steps, as the simulator's thread took them on."""

    count: int
    start: int = 0
    """The simulator's step count when it took them on."""
    accepted: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    ok: bool = False
    message: str = ""
    taken: Any = None
    """What the simulator hands back (a future of ``(ok, message)``)."""


class StepRequests:
    """Hands step requests from another thread (the action server's) to the simulator's: a
    queue, and ``wake`` (a guard condition's ``trigger``: thread-safe) so that the simulator's
    executor runs :meth:`serve` on its own thread, where every operation on the run happens."""

    def __init__(self, sim: Simulator, wake: Callable[[], None]) -> None:
        self.sim = sim
        self._wake = wake
        self._queue: queue.SimpleQueue[tuple[str, StepTicket]] = queue.SimpleQueue()

    def submit(self, count: int) -> StepTicket:
        """Any thread: ask for ``count`` steps; :attr:`StepTicket.accepted` is set once the
        simulator has taken them on (or refused: ``ok`` False, ``message`` why)."""
        ticket = StepTicket(count)
        self._queue.put(("steps", ticket))
        self._wake()
        return ticket

    def cancel(self, ticket: StepTicket) -> None:
        """Any thread: give up the steps of ``ticket`` not taken yet."""
        self._queue.put(("cancel", ticket))
        self._wake()

    def progress(self, ticket: StepTicket) -> int:
        """Any thread: the steps of ``ticket`` taken so far (an int read: safe under the GIL)."""
        return min(max(self.sim.steps - ticket.start, 0), ticket.count)

    def serve(self) -> None:
        """The simulator's thread: take on what was asked."""
        while True:
            try:
                op, ticket = self._queue.get_nowait()
            except queue.Empty:
                return
            if op == "cancel":
                if ticket.taken is not None and not ticket.done.is_set():
                    self.sim.cancel_steps(ticket.taken)
                continue
            ticket.start = self.sim.steps
            ok, message, taken = self.sim.request_steps(ticket.count)
            ticket.ok, ticket.message, ticket.taken = ok, message, taken
            if taken is None:
                ticket.done.set()
            else:
                taken.add_done_callback(lambda f, t=ticket: _finished(t, f))
            ticket.accepted.set()


def _finished(ticket: StepTicket, taken: Any) -> None:
    ticket.ok, ticket.message = taken.result()
    ticket.done.set()


FEEDBACK_S = 0.01
"""How often the action's thread looks at a goal's progress for its feedback."""


def execute_steps(goal: Any, requests: StepRequests, result: Any, feedback: Any) -> Any:
    """A ``SimulateSteps`` goal, on the action server's thread (``goal``: its
    ``ServerGoalHandle``; ``result``, ``feedback``: the action's ``Result`` and ``Feedback``
    types): the steps are taken by the simulator's thread, as ``~/step_simulation`` takes them
    (only while paused: else ``RESULT_OPERATION_FAILED``, as the standard says); feedback after
    each step (``completed_steps``, ``remaining_steps``); a cancel gives up the steps not taken
    yet."""
    count = int(goal.request.steps)
    res = result()
    if count < 1:
        goal.abort()
        return _result(res, RESULT_OPERATION_FAILED, "steps must be at least 1")
    ticket = requests.submit(count)
    ticket.accepted.wait()
    sent = -1
    while not ticket.done.wait(FEEDBACK_S):
        if goal.is_cancel_requested:
            requests.cancel(ticket)
            ticket.done.wait()
            goal.canceled()
            return _result(res, RESULT_OPERATION_FAILED, ticket.message or "canceled")
        done = requests.progress(ticket)
        if done != sent:
            sent = done
            goal.publish_feedback(feedback(completed_steps=done, remaining_steps=count - done))
    done = count if ticket.ok else requests.progress(ticket)
    goal.publish_feedback(feedback(completed_steps=done, remaining_steps=count - done))
    if ticket.ok:
        goal.succeed()
        return _result(res, RESULT_OK)
    goal.abort()
    return _result(res, RESULT_OPERATION_FAILED, ticket.message)


class ActionThread:
    """The ``SimulateSteps`` action server, its node and the thread that spins them."""

    def __init__(self, node: Any, executor: Any, thread: threading.Thread) -> None:
        self.node, self.executor, self.thread = node, executor, thread

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=2.0)
        self.node.destroy_node()


def offer_simulate_steps(sim_node: Any, control: SimulationControl | None) -> ActionThread | None:
    """Serve ``~/simulate_steps`` (``SimulateSteps``) where simulation_interfaces imports, on a
    node and thread of its own (see the module docstring); ``None`` where it does not."""
    try:
        from simulation_interfaces.action import SimulateSteps
    except ImportError:
        return None
    from rclpy.action import ActionServer
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node

    requests = StepRequests(sim_node, lambda: None)
    guard = sim_node.create_guard_condition(requests.serve)
    requests._wake = guard.trigger
    node = Node(
        f"{sim_node.get_name()}_actions",
        namespace=sim_node.get_namespace(),
        context=sim_node.context,
        start_parameter_services=False,
        enable_rosout=False,
    )
    name = sim_node.get_fully_qualified_name() + "/" + STEPS_ACTION
    ActionServer(
        node,
        SimulateSteps,
        name,
        lambda goal: execute_steps(goal, requests, SimulateSteps.Result, SimulateSteps.Feedback),
        callback_group=ReentrantCallbackGroup(),  # a goal that waits lets a cancel in
    )
    executor = MultiThreadedExecutor(num_threads=2, context=sim_node.context)
    executor.add_node(node)
    thread = threading.Thread(target=_spin, args=(executor,), name=STEPS_ACTION, daemon=True)
    thread.start()
    if control is not None:
        control.action = True
    return ActionThread(node, executor, thread)


def _spin(executor: Any) -> None:
    from rclpy.executors import ExternalShutdownException

    try:
        executor.spin()
    except ExternalShutdownException:
        pass
