"""Test-suite configuration: Hypothesis profiles.

``ci`` (the default) is reproducible: examples come from a fixed seed (``derandomize``), so
every run of the suite tests the same inputs, and no deadline applies (timing is noisy on a
busy machine). ``slow`` draws many more, random, examples: ``RMPC_HYPOTHESIS=slow pytest``.
A test's own ``@settings`` overrides the profile's count.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None,
                          print_blob=True)
settings.register_profile("slow", max_examples=1000, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("RMPC_HYPOTHESIS", "ci"))
