"""The on-board companion application of the HippoCampus ring-catching stack.

Numerical core (pure numpy, no I/O): ``vehicle``, ``params``, ``primitive`` and the modules
built on them. Asyncio edges (MAVSDK link, detection input, service) live apart from it.
This package never imports ``sitl``.
"""

__version__ = "0.1.0"
