"""Suite-wide settings: a deterministic run.

Hypothesis draws the same examples on every run (``derandomize``) and keeps no example database
between runs, so a run's outcome depends on the code only, not on what an earlier run found or
on chance. Exploring further is a deliberate act: ``pytest --hypothesis-profile=explore``.
"""

from __future__ import annotations

from hypothesis import settings

settings.register_profile("deterministic", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, database=None, print_blob=True)
settings.load_profile("deterministic")
