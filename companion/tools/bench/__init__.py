"""Benchmarks of the numerical core: they print figures (text or JSON) and assert nothing.

Each benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> dict``; the
``hippo bench NAME`` command prints the dict as text or, with ``--json``, as one JSON object.
"""
