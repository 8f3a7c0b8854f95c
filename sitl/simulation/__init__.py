"""Scenarios and runs: scenario files, the stepping loop, lock step, ``hippo sitl``, campaigns."""
