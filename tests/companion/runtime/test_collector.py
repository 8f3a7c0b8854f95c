"""The garbage collector between the control steps: off in the steps, on between them."""

from __future__ import annotations

import gc

import pytest

from companion.runtime.collector import StepCollector


class _Cycle:
    def __init__(self) -> None:
        self.me = self


def test_no_automatic_collection_in_a_run_and_the_due_generation_after_each_step():
    collected: list[int] = []

    def watch(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            collected.append(info["generation"])

    was = gc.isenabled()
    gc.callbacks.append(watch)
    try:
        with StepCollector(middle_every=3, full_every=6) as collector:
            assert not gc.isenabled()
            assert collected == [2]  # the start's one full collection, before the freeze
            collected.clear()
            for _ in range(50_000):  # far beyond the young generation's threshold
                _Cycle()
            assert collected == []  # nothing collected inside the "step"
            generations = []
            for _ in range(6):
                collected.clear()
                collector.after_step()
                generations.append(list(collected))
            assert generations == [[0], [0], [1], [0], [0], [2]]
            assert collector.steps == 6 and collector.longest > 0.0
            assert collector.seconds >= collector.longest
        assert gc.isenabled() == was
        assert gc.get_freeze_count() == 0  # unfrozen again
    finally:
        gc.callbacks.remove(watch)


def test_the_step_garbage_is_collected_after_the_step():
    with StepCollector() as collector:
        before = gc.get_count()[0]
        for _ in range(1000):
            _Cycle()
        assert gc.get_count()[0] >= before + 1000  # still there: no automatic collection
        collector.after_step()
        assert gc.get_count()[0] < 1000


def test_what_was_alive_at_the_start_is_frozen_for_the_run():
    keep = [_Cycle() for _ in range(100)]
    with StepCollector():
        assert gc.get_freeze_count() >= len(keep)
    assert gc.get_freeze_count() == 0


def test_outside_a_run_it_does_nothing_and_rejects_negative_intervals():
    collector = StepCollector()
    assert collector.after_step() == 0.0 and collector.steps == 0
    collector.stop()  # not started: nothing to restore
    with pytest.raises(ValueError, match="must be >= 0"):
        StepCollector(middle_every=-1)
    disabled = StepCollector(middle_every=0, full_every=0)
    with disabled:
        disabled.after_step()
        assert disabled.steps == 1


def test_the_freeze_before_the_run_is_not_repeated_by_the_start():
    """The service freezes before arming (a full collection: slow after compiling) and starts
    the collector at the control loop: that start collects nothing more."""
    collected: list[int] = []

    def watch(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            collected.append(info["generation"])

    gc.callbacks.append(watch)
    try:
        collector = StepCollector()
        collector.freeze()
        assert collected == [2] and gc.get_freeze_count() > 0 and gc.isenabled()
        collector.start()
        assert collected == [2] and not gc.isenabled()
        collector.stop()
        assert gc.isenabled() and gc.get_freeze_count() == 0
        frozen_only = StepCollector()
        frozen_only.freeze()
        frozen_only.stop()  # never started: unfrozen all the same
        assert gc.get_freeze_count() == 0 and gc.isenabled()
    finally:
        gc.callbacks.remove(watch)
