import os

import rerun as rr
from hypothesis import settings

# Hypothesis: the same 40 examples per property every run (CI is repeatable); HYPOTHESIS_PROFILE=wide
# draws 300 new ones per property, to search further.
settings.register_profile("repeatable", max_examples=40, derandomize=True)
settings.register_profile("wide", max_examples=300)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


def pytest_configure(config):
    rr.set_strict_mode(True)
