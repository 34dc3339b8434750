"""heap: the start-up objects kept out of the garbage collector's passes, and nothing leaked."""

from __future__ import annotations

import gc
import weakref

import pytest

from cotransport_agent.heap import freeze_start_up, frozen


class _Cycle:
    def __init__(self) -> None:
        self.me = self


@pytest.fixture
def collector_off():
    """No automatic collection in between, so that each assertion sees what the test did."""
    was = gc.isenabled()
    gc.disable()
    yield
    gc.unfreeze()
    if was:
        gc.enable()


def test_inside_frozen_the_older_objects_are_skipped_and_after_it_their_garbage_goes(
    collector_off,
):
    old = _Cycle()
    ref = weakref.ref(old)
    del old  # garbage from before the run: a cycle, only a collection frees it
    with frozen():
        assert gc.get_freeze_count() > 0
        new = _Cycle()
        new_ref = weakref.ref(new)
        del new
        gc.collect()
        assert ref() is not None  # frozen: no pass looked at it
        assert new_ref() is None  # the run's own garbage is collected as usual
    assert gc.get_freeze_count() == 0
    gc.collect()
    assert ref() is None


def test_freeze_start_up_collects_the_start_ups_garbage_and_freezes_the_rest(collector_off):
    garbage, kept = _Cycle(), _Cycle()
    ref = weakref.ref(garbage)
    del garbage
    freeze_start_up()
    assert ref() is None
    assert gc.get_freeze_count() > 0
    assert gc.is_tracked(kept) and all(o is not kept for o in gc.get_objects())  # frozen


def test_a_frozen_inside_another_freeze_leaves_it_frozen(collector_off):
    freeze_start_up()
    before = gc.get_freeze_count()
    with frozen():
        with frozen():
            pass
        assert gc.get_freeze_count() >= before
    assert gc.get_freeze_count() >= before  # the start-up's freeze outlives the run's
    with frozen():
        pass
    assert gc.get_freeze_count() >= before
