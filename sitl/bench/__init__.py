"""Laptop benchmarks of the simulator (``hippo bench sitl``) and the stand-in (``stand-in``)."""
