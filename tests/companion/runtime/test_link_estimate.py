"""The link's wait for a fresh estimate: both streams (odometry pose, velocity) since the call."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from companion.runtime.link import LinkLost, LinkParams, MavsdkLink


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _pose(link: MavsdkLink, clock: _Clock) -> None:
    link._pose = (clock.now, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), clock.now)
    link._notify()


def _velocity(link: MavsdkLink, clock: _Clock) -> None:
    link._velocity = (clock.now, np.zeros(3))
    link._notify()


@pytest.mark.asyncio
async def test_a_fresh_estimate_waits_for_the_lagging_stream_instead_of_failing():
    clock = _Clock()
    link = MavsdkLink(LinkParams(), clock=clock)
    link.connected = True
    _pose(link, clock)
    _velocity(link, clock)
    clock.now = 1.0  # the loop was busy: both streams 1 s old
    waiting = asyncio.create_task(link.wait_for_estimate(fresh=True))
    await asyncio.sleep(0)
    _pose(link, clock)  # the pose is new, the velocity still 1 s old: not an estimate yet
    await asyncio.sleep(0)
    assert not waiting.done()
    with pytest.raises(LinkLost, match="old"):
        link.latest_estimate()  # (what the wait returned before: a stale-estimate error)
    clock.now = 1.02
    _velocity(link, clock)
    estimate = await asyncio.wait_for(waiting, 1.0)
    assert estimate.stamp == 1.0
