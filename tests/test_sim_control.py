"""simulation_interfaces over the simulator's operations (stand-in messages: the package has
no pip wheel), and the constants against the real package where it is installed."""

from __future__ import annotations

import asyncio
import sys
import threading
import time
import types
from types import SimpleNamespace

import pytest

from cotransport_sim import sim_control as sc


class FakeSimulator:
    """The simulator node's operations, as a state machine, with a log of the calls."""

    def __init__(self, state: str = "playing") -> None:
        self.state, self.calls, self.t = state, [], 0

    def control_state(self) -> str:
        return self.state

    def pause(self):
        self.calls.append("pause")
        self.state = "paused" if self.state != "stopped" else "stopped"
        return True, "paused"

    def resume(self):
        self.calls.append("resume")
        if self.state == "stopped" and self.t < 0:
            return False, "the run is over"
        self.state = "playing"
        return True, "resumed"

    async def step(self, count: int = 1):
        self.calls.append(f"step {count}")
        self.t += count
        return True, f"stepped to {self.t}"

    def reset(self):
        self.calls.append("reset")
        self.t = 0
        return True, "reset"

    def quit(self):
        self.calls.append("quit")
        return True, "quitting"

    # the simulator thread's side of SimulateSteps (SimNode.request_steps, cancel_steps)
    steps = 0
    waiting = None

    def request_steps(self, count):
        self.calls.append(f"request {count}")
        if self.state != "paused":
            return False, "not paused: pause first", None
        self.waiting = [self.steps + count, FakeFuture()]
        return True, "", self.waiting[1]

    def cancel_steps(self, taken):
        self.calls.append("cancel")
        if self.waiting and self.waiting[1] is taken:
            taken.set_result((False, f"canceled with {self.waiting[0] - self.steps} not taken"))
            self.waiting = None

    def take_a_step(self):
        """What the simulator's loop does once a step is allowed."""
        if self.waiting:
            self.steps += 1
            if self.steps >= self.waiting[0]:
                self.waiting[1].set_result((True, f"stepped to {self.steps}"))
                self.waiting = None


class FakeFuture:
    def __init__(self):
        self.callbacks, self.value = [], None

    def add_done_callback(self, cb):
        self.callbacks.append(cb)

    def set_result(self, value):
        self.value = value
        for cb in self.callbacks:
            cb(self)

    def result(self):
        return self.value


def response(**fields):
    return SimpleNamespace(result=SimpleNamespace(result=-1, error_message=""), **fields)


def test_get_and_set_the_state():
    sim = FakeSimulator("playing")
    ctl = sc.SimulationControl(sim)
    res = ctl.get_state(None, response(state=SimpleNamespace(state=-1)))
    assert (res.state.state, res.result.result) == (sc.STATE_PLAYING, sc.RESULT_OK)

    def set_to(state):
        return ctl.set_state(SimpleNamespace(state=SimpleNamespace(state=state)), response())

    assert set_to(sc.STATE_PLAYING).result.result == sc.ALREADY_IN_TARGET_STATE
    assert set_to(sc.STATE_PAUSED).result.result == sc.RESULT_OK and sim.state == "paused"
    assert set_to(sc.STATE_PLAYING).result.result == sc.RESULT_OK and sim.state == "playing"
    # stopped = paused and reset to t = 0
    sim.t = 5
    assert set_to(sc.STATE_STOPPED).result.result == sc.RESULT_OK
    assert sim.calls[-2:] == ["pause", "reset"] and sim.t == 0
    assert set_to(sc.STATE_QUITTING).result.result == sc.RESULT_OK and sim.calls[-1] == "quit"
    unsupported = set_to(5)  # STATE_LOADING_WORLD
    assert unsupported.result.result == sc.RESULT_FEATURE_UNSUPPORTED
    assert "not supported" in unsupported.result.error_message
    sim.state = "stopped"
    assert set_to(sc.STATE_PAUSED).result.result == sc.INCORRECT_TRANSITION
    sim.t = -1  # the run is over: it cannot play again
    failed = set_to(sc.STATE_PLAYING)
    assert failed.result.result == sc.STATE_TRANSITION_ERROR
    assert failed.result.error_message == "the run is over"


def test_step_takes_the_count_only_while_paused_and_reset_resets():
    sim = FakeSimulator("playing")
    ctl = sc.SimulationControl(sim)

    def step(n):
        return asyncio.run(ctl.step(SimpleNamespace(steps=n), response()))

    assert step(3).result.result == sc.RESULT_OPERATION_FAILED  # not paused
    assert sim.calls == []
    sim.state = "paused"
    assert step(0).result.result == sc.RESULT_OPERATION_FAILED
    res = step(3)
    assert res.result.result == sc.RESULT_OK and sim.calls == ["step 3"] and sim.t == 3
    res = ctl.reset(SimpleNamespace(scope=sc.SCOPE_TIME), response())
    assert res.result.result == sc.RESULT_OK and sim.t == 0


def test_the_services_are_offered_only_where_the_package_imports(monkeypatch):
    made = []

    def create_service(kind, name, cb, callback_group=None):
        made.append((kind, name, cb, callback_group))

    node = SimpleNamespace(create_service=create_service)
    monkeypatch.setitem(sys.modules, "simulation_interfaces", None)  # not installed
    monkeypatch.delitem(sys.modules, "simulation_interfaces.srv", raising=False)
    assert sc.offer_simulation_interfaces(node) is None and made == []
    monkeypatch.delitem(sys.modules, "simulation_interfaces.action", raising=False)
    assert sc.offer_simulate_steps(node, None) is None
    pkg, srv = types.ModuleType("simulation_interfaces"), types.ModuleType("srv")
    for kind in sc.SERVICES.values():
        setattr(srv, kind, type(kind, (), {}))
    pkg.srv = srv
    monkeypatch.setitem(sys.modules, "simulation_interfaces", pkg)
    monkeypatch.setitem(sys.modules, "simulation_interfaces.srv", srv)
    waiting = object()
    control = sc.offer_simulation_interfaces(node, waiting)
    assert control is not None
    # only the service that waits for its steps goes into the reentrant group
    assert [g is waiting for *_, g in made] == [False, False, False, True, False]
    assert [(k.__name__, n) for k, n, *_ in made] == [
        ("GetSimulatorFeatures", "~/get_simulator_features"),
        ("GetSimulationState", "~/get_simulation_state"),
        ("SetSimulationState", "~/set_simulation_state"),
        ("StepSimulation", "~/step_simulation"),
        ("ResetSimulation", "~/reset_simulation"),
    ]


def test_the_features_say_what_is_served():
    ctl = sc.SimulationControl(FakeSimulator())
    features = SimpleNamespace(features=None, spawn_formats=None, custom_info=None)
    res = ctl.get_features(None, SimpleNamespace(features=features))
    assert res.features.features == list(sc.FEATURES)  # no action offered
    assert sc.STEP_SIMULATION_SINGLE in res.features.features
    assert sc.SIMULATION_STATE_PAUSE in res.features.features
    assert res.features.spawn_formats == [] and "cotransport" in res.features.custom_info
    ctl.action = True
    res = ctl.get_features(None, SimpleNamespace(features=features))
    assert res.features.features[-1] == sc.STEP_SIMULATION_ACTION


class FakeGoal:
    """A ServerGoalHandle as SimulateSteps' execute callback sees it."""

    def __init__(self, steps):
        self.request = SimpleNamespace(steps=steps)
        self.is_cancel_requested = False
        self.feedback, self.end = [], None

    def publish_feedback(self, fb):
        self.feedback.append((fb.completed_steps, fb.remaining_steps))

    def succeed(self):
        self.end = "succeeded"

    def abort(self):
        self.end = "aborted"

    def canceled(self):
        self.end = "canceled"


def run_goal(sim, goal, step_when=lambda: True, until=lambda: False):
    """The action's thread runs the goal; this thread is the simulator's: it serves the
    requests (its guard condition) and takes a step whenever one is allowed."""
    woken = threading.Event()
    requests = sc.StepRequests(sim, woken.set)
    out = {}

    def action_thread():
        out["result"] = sc.execute_steps(
            goal, requests, lambda: SimpleNamespace(result=SimpleNamespace()),
            lambda **kw: SimpleNamespace(**kw),
        )  # fmt: skip

    t = threading.Thread(target=action_thread)
    t.start()
    end = time.monotonic() + 10
    while t.is_alive() and time.monotonic() < end:
        if woken.wait(0.005):
            woken.clear()
            requests.serve()
        if step_when():
            sim.take_a_step()
        if until():
            goal.is_cancel_requested = True
    t.join(timeout=5)
    return out["result"]


def test_simulate_steps_takes_the_steps_on_the_simulators_thread_with_feedback():
    sim = FakeSimulator("paused")
    goal = FakeGoal(5)
    res = run_goal(sim, goal)
    assert res.result.result == sc.RESULT_OK and goal.end == "succeeded"
    assert sim.steps == 5 and sim.calls == ["request 5"]
    assert goal.feedback[-1] == (5, 0)
    done = [c for c, _ in goal.feedback]
    assert done == sorted(done) and all(c + r == 5 for c, r in goal.feedback)


def test_simulate_steps_fails_unpaused_or_for_no_steps_and_a_cancel_gives_up_the_rest():
    sim = FakeSimulator("playing")
    goal = FakeGoal(3)
    res = run_goal(sim, goal)
    assert res.result.result == sc.RESULT_OPERATION_FAILED and goal.end == "aborted"
    assert "not paused" in res.result.error_message and sim.steps == 0
    goal = FakeGoal(0)
    assert run_goal(sim, goal).result.result == sc.RESULT_OPERATION_FAILED
    sim = FakeSimulator("paused")
    goal = FakeGoal(100)
    res = run_goal(sim, goal, step_when=lambda: sim.steps < 2, until=lambda: sim.steps >= 2)
    assert goal.end == "canceled" and sim.calls == ["request 100", "cancel"]
    assert sim.steps == 2 and "98 not taken" in res.result.error_message


@pytest.mark.system_ros
def test_the_constants_are_the_packages():
    msg = pytest.importorskip(
        "simulation_interfaces.msg",
        reason="simulation_interfaces is not installed (no pip wheel; the Docker image has it)",
    )
    srv = pytest.importorskip("simulation_interfaces.srv")
    s = msg.SimulationState
    assert (s.STATE_STOPPED, s.STATE_PLAYING, s.STATE_PAUSED, s.STATE_QUITTING) == (0, 1, 2, 3)
    r = msg.Result
    assert (r.RESULT_FEATURE_UNSUPPORTED, r.RESULT_OK, r.RESULT_INCORRECT_STATE) == (0, 1, 3)
    assert r.RESULT_OPERATION_FAILED == sc.RESULT_OPERATION_FAILED
    resp = srv.SetSimulationState.Response
    assert (resp.ALREADY_IN_TARGET_STATE, resp.STATE_TRANSITION_ERROR) == (101, 102)
    assert resp.INCORRECT_TRANSITION == sc.INCORRECT_TRANSITION
    assert srv.ResetSimulation.Request.SCOPE_ALL == sc.SCOPE_ALL
    f = msg.SimulatorFeatures
    assert (f.SIMULATION_RESET, f.SIMULATION_STATE_GETTING, f.SIMULATION_STATE_SETTING) == (
        20,
        24,
        25,
    )
    assert (f.SIMULATION_STATE_PAUSE, f.STEP_SIMULATION_SINGLE) == (26, 31)
    assert (f.STEP_SIMULATION_MULTIPLE, f.STEP_SIMULATION_ACTION) == (32, 33)
    action = pytest.importorskip("simulation_interfaces.action")
    assert {"completed_steps", "remaining_steps"} <= set(
        action.SimulateSteps.Feedback.get_fields_and_field_types()
    )
