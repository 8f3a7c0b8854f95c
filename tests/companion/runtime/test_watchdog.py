"""The control-loop watchdog thread, on a clock of the test's own."""

from __future__ import annotations

import threading

import pytest

from companion.params import ConfigError
from companion.runtime.config import CompanionConfig
from companion.runtime.watchdog import ControlWatchdog, WatchdogParams


class Clock:
    def __init__(self) -> None:
        self.now = 0.0
        self.reads = 0
        self.read = threading.Condition()

    def __call__(self) -> float:
        with self.read:
            self.reads += 1
            self.read.notify_all()
        return self.now

    def wait_reads(self, n: int) -> None:
        """Until the watchdog thread has looked at the clock ``n`` more times."""
        with self.read:
            target = self.reads + n
            assert self.read.wait_for(lambda: self.reads >= target, timeout=10)


def test_trips_once_when_the_steps_stop_and_not_while_they_come():
    clock = Clock()
    trips: list[float] = []
    watchdog = ControlWatchdog(0.25, trips.append, clock=clock)
    watchdog.start()
    try:
        for t in (0.1, 0.2, 0.3, 0.4):  # a step every 0.1 s
            clock.now = t
            watchdog.kick()
            clock.wait_reads(3)
        assert not watchdog.tripped.is_set() and trips == []
        clock.now = 0.6  # 0.2 s since the last step: still fine
        clock.wait_reads(3)
        assert not watchdog.tripped.is_set()
        clock.now = 0.7  # 0.3 s > 0.25 s
        assert watchdog.tripped.wait(10)
        assert trips == [pytest.approx(0.3)] and watchdog.stall == pytest.approx(0.3)
        clock.now = 5.0
        watchdog.kick()
    finally:
        watchdog.stop()
    assert len(trips) == 1


def test_a_failing_action_still_counts_as_tripped(caplog):
    clock = Clock()

    def broken(_: float) -> None:
        raise RuntimeError("MAVSDK gone")

    watchdog = ControlWatchdog(0.05, broken, clock=clock)
    watchdog.start()
    clock.now = 1.0
    assert watchdog.tripped.wait(10)
    watchdog.stop()
    assert any("watchdog action failed" in r.getMessage() for r in caplog.records)


def test_params():
    assert WatchdogParams().timeout == 0.5 and WatchdogParams().enabled
    with pytest.raises(ConfigError, match=r"watchdog\.timeout"):
        WatchdogParams.from_mapping({"timeout": 0.0})
    with pytest.raises(ConfigError, match="two control periods"):
        CompanionConfig.from_mapping({"watchdog": {"timeout": 0.03}})  # 50 Hz: 2 periods 0.04
