"""A deterministic stand-in for the wall clock in planning-budget tests."""

from __future__ import annotations


class TickingClock:
    """A clock [s] that advances ``tick`` every time it is read.

    The planner reads its clock at the start of a call and between cost buckets, so each
    reading stands for work that took ``tick`` seconds: a model of a slow computer that does
    not depend on the machine the test runs on.
    """

    def __init__(self, tick: float) -> None:
        self.t = 0.0
        self.tick = tick

    def __call__(self) -> float:
        self.t += self.tick
        return self.t
