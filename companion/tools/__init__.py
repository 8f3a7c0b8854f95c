"""Operator and laptop tools: the ``hippo`` CLI, run/demo, PX4 parameter tool, benchmarks."""
