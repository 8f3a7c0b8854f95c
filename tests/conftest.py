"""Suite-wide settings: a deterministic run, safe in parallel (pytest-xdist).

Hypothesis draws the same examples on every run (``derandomize``) and keeps no example database
between runs, so a run's outcome depends on the code only, not on what an earlier run found or
on chance. Exploring further is a deliberate act: ``pytest --hypothesis-profile=explore``.

``make test`` runs the suite in worker processes (``-n auto --dist loadgroup``); every process
here is one of them, or the only one:

* the planner's numba kernels are compiled (or loaded from numba's on-disk cache) once per
  process when its session starts, before any test and outside every test's timeout (a cold
  compile of all of them takes a few minutes on a slow machine), under a file lock: one process
  compiles and writes the cache, the others wait and then load it, instead of compiling the
  same kernels side by side (and the subprocesses tests start, e.g. ``hippo demo``, find the
  cache warm);
* ports handed to someone else to bind come from :mod:`tests.ports` (a block per worker), and
  so do those ``hippo demo`` and the detection flood pick for themselves in-process;
* the integration tests run one after the other on one worker (xdist group ``realtime``), the
  others' tests spread over all workers: they run a stand-in and the service in real time, and
  two at once beside the other workers' numerics overloaded a 2-core machine (a stand-in fell
  0.5 s behind); they are started first, being the longest, so that they do not end the run
  on one worker while the others are idle.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

import pytest
from hypothesis import settings

from tests import ports

settings.register_profile("deterministic", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, database=None, print_blob=True)
settings.load_profile("deterministic")


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile or load the fused kernels when the session starts (see the module docstring)."""
    _compile_kernels()


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """The same for a run whose conftest came too late for the session start (loaded already:
    instant)."""
    _compile_kernels()


def _compile_kernels() -> None:
    """Compile or load the fused kernels, one process at a time (see the module docstring)."""
    from companion.model.vehicle import HIPPO3
    from companion.planning import fused
    from companion.planning.feasibility import FeasibilityLimits
    from companion.planning.planner import Planner

    cache = Path(os.environ.get("NUMBA_CACHE_DIR") or Path(fused.__file__).parent / "__pycache__")
    cache.mkdir(parents=True, exist_ok=True)
    with (cache / "tests-warm-up.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
        Planner(HIPPO3, FeasibilityLimits.from_vehicle(HIPPO3)).warm_up()


@pytest.fixture(autouse=True)
def _worker_ports(monkeypatch: pytest.MonkeyPatch) -> None:
    """In-process callers of the CLI's port picker get a port of this worker's block too."""
    monkeypatch.setattr("companion.tools.run_command.free_udp_port", ports.free_udp_port)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Integration tests first (stable otherwise) and, under xdist, on one worker in turn."""
    items.sort(key=lambda item: item.get_closest_marker("integration") is None)
    if config.pluginmanager.hasplugin("xdist"):
        for item in items:
            if item.get_closest_marker("integration") is not None:
                item.add_marker(pytest.mark.xdist_group("realtime"))
