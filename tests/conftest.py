"""Shared test settings.

Hypothesis runs derandomized by default, so a CI run explores the same examples every time and a
red run is reproducible from a clean clone; ``HYPOTHESIS_PROFILE=explore`` draws fresh random
examples (and more of them) to look for new counterexamples locally. A counterexample found that
way becomes an explicit regression test (e.g. tests/test_chain_solver.py::test_root_bracket_across_a_gap).
"""

import os

from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
