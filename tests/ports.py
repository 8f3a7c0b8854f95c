"""Free loopback UDP ports for tests that hand a port to someone else to bind (safe under xdist).

A port found by binding port 0 and closing the socket is free only until someone else binds:
another pytest-xdist worker, MAVSDK or any other socket bound to port 0 may be given the same
port by the kernel before the test's own consumer (a stand-in thread, a child process) binds
it. So these ports are not drawn from the kernel's ephemeral range (where port 0 bindings land,
32768–60999 by default on Linux) but from 20000–32767, split into one block of 1000 per
worker (``PYTEST_XDIST_WORKER`` = gw0, gw1, …): no other worker of the run is handed a port of
this worker's block. Within the block ports are handed out in turn from a random start (two
runs at the same time rarely walk the same ports), each checked free by binding it first.
Tests that can keep their socket bind port 0 and keep it instead (e.g. ``tests/sitl/px4/mavlink/
peer.py``).
"""

from __future__ import annotations

import itertools
import os
import random
import socket
import threading

FIRST, LAST = 20_000, 32_767  # below Linux's ephemeral range, clear of MAVLink's 14540/14550
BLOCK = 1000


def _block(worker: str | None) -> range:
    """This worker's ports: gw0 → 20000–20999, gw1 → 21000–21999, … (wrapping after gw11)."""
    index = int(worker[2:]) if worker and worker.startswith("gw") and worker[2:].isdigit() else 0
    start = FIRST + BLOCK * (index % ((LAST + 1 - FIRST) // BLOCK))
    return range(start, start + BLOCK)


_PORTS = _block(os.environ.get("PYTEST_XDIST_WORKER"))
_turn = itertools.count(random.randrange(BLOCK))
_lock = threading.Lock()


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1, free now and handed to no other worker of this run."""
    for _ in range(BLOCK):
        with _lock:
            port = _PORTS[next(_turn) % BLOCK]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue  # in use (by an earlier test still, or another program): the next one
        return port
    raise RuntimeError(f"no free UDP port in {_PORTS.start}–{_PORTS.stop - 1}")
