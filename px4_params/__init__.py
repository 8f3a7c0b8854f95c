"""PX4 parameter sets of the vehicle (QGroundControl ``.params`` files), shipped as package data.

The files live in this directory of the source tree and in the installed wheel alike; read them
through :func:`param_file` (``importlib.resources``), never by a path relative to the checkout.
"""

from __future__ import annotations

from importlib.resources import files
from importlib.resources.abc import Traversable

HIPPOCAMPUS = "hippocampus.params"
"""The HippoCampus set: applied to the vehicle (``hippo params apply``), served by the stand-in."""


def param_file(name: str = HIPPOCAMPUS) -> Traversable:
    """The shipped parameter file ``name`` (a resource of this package; ``.read_text()`` it)."""
    resource = files(__name__) / name
    if not resource.is_file():
        available = sorted(r.name for r in files(__name__).iterdir() if r.name.endswith(".params"))
        raise FileNotFoundError(f"no parameter file {name!r} shipped; available: {available}")
    return resource
