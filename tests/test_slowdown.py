"""The test-only lockstep slowdown (``COTRANSPORT_TEST_LOCKSTEP_SLOWDOWN``, README: a suite that
holds at any speed): its factor as read from the environment, and the wait it adds before a
step, F - 1 times what the step took so far, with the /clock keepalive going on meanwhile. On a
fake clock: no wall time is measured."""

from __future__ import annotations

import types

import pytest

from tests.extras import why

pytest.importorskip("rclpy", reason=why("ros"), exc_type=ImportError)

from cotransport_sim import sim_node
from cotransport_sim.scenario import ConfigError

pytestmark = pytest.mark.ros


@pytest.mark.parametrize(("text", "factor"), [(None, 1.0), ("", 1.0), ("3", 3.0), (" 1.5 ", 1.5)])
def test_the_factor_is_read_from_the_environment(monkeypatch, text, factor):
    if text is None:
        monkeypatch.delenv(sim_node.SLOWDOWN_VAR, raising=False)
    else:
        monkeypatch.setenv(sim_node.SLOWDOWN_VAR, text)
    assert sim_node._slowdown() == factor


@pytest.mark.parametrize("text", ["0.5", "fast", "inf", "nan", "-3"])
def test_a_bad_factor_is_an_error_that_names_the_variable(monkeypatch, text):
    monkeypatch.setenv(sim_node.SLOWDOWN_VAR, text)
    with pytest.raises(ConfigError, match=sim_node.SLOWDOWN_VAR):
        sim_node._slowdown()


class _FakeClock:
    def __init__(self, now: float) -> None:
        self.now = now
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


@pytest.mark.parametrize(("factor", "took"), [(3.0, 0.004), (3.0, 0.5), (1.5, 0.2)])
def test_a_step_waits_factor_minus_one_times_what_it_took(monkeypatch, factor, took):
    """A step that took ``took`` so far waits (F - 1) took more, in sleeps no longer than half
    the keepalive period, calling the keepalive after each."""
    clock = _FakeClock(100.0 + took)
    monkeypatch.setattr(sim_node, "time", types.SimpleNamespace(
        monotonic=clock.monotonic, sleep=clock.sleep
    ))  # fmt: skip
    kept: list[float] = []
    node = types.SimpleNamespace(slowdown=factor, _step_began=100.0, _keepalive=kept.append)
    sim_node.SimNode._slow_down(node)
    waited = clock.now - (100.0 + took)
    assert waited == pytest.approx((factor - 1.0) * took, abs=1e-12)
    assert clock.sleeps and max(clock.sleeps) <= sim_node.CLOCK_KEEPALIVE_S / 2 + 1e-12
    assert len(kept) == len(clock.sleeps)  # the keepalive after every sleep
    assert kept == pytest.approx(
        [100.0 + took + sum(clock.sleeps[: i + 1]) for i in range(len(clock.sleeps))]
    )
