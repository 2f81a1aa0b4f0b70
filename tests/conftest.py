"""Test-suite settings shared by every test folder.

Hypothesis profiles: ``ci`` (chosen when the environment variable ``CI`` is set) replays a
fixed, derandomized set of examples so that a CI run is repeatable; locally the default
profile draws new examples each run, and ``--hypothesis-profile=deep`` draws many more
(run it when touching a detector: it is how batching bugs are found).
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("deep", max_examples=80, deadline=None)  # tests that fix
# max_examples themselves keep it; vary --hypothesis-seed to draw other examples there
if os.environ.get("CI"):
    settings.load_profile("ci")
