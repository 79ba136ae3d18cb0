"""Hypothesis at two sizes, chosen by ``HYPOTHESIS_PROFILE``: ``dev`` (the default, the
README's fast tier: at most about 50 examples a test) and ``ci`` (each test's own count, as
``.ci/run``'s slow tier runs them, where every Hypothesis test counts as slow)."""

from __future__ import annotations

import os

from hypothesis import settings

DEV_EXAMPLES = 50
PROFILES = ("dev", "ci")

# print_blob: a failure prints the @reproduce_failure(...) line that replays it exactly
# (docs/install.md, "Reproducing a Hypothesis failure").
settings.register_profile("dev", max_examples=DEV_EXAMPLES, print_blob=True)
settings.register_profile("ci", max_examples=100,  # Hypothesis's own default, for tests naming none
                          print_blob=True)

PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "dev")
if PROFILE not in PROFILES:
    raise RuntimeError(f"HYPOTHESIS_PROFILE={PROFILE!r}: expected one of {', '.join(PROFILES)}")
settings.load_profile(PROFILE)


def examples(ci: int, dev: int = DEV_EXAMPLES) -> int:
    """A test's ``max_examples``: ``ci`` under the ci profile, at most ``dev`` under dev (a test
    whose every example compiles a kernel asks for fewer)."""
    return ci if PROFILE == "ci" else min(ci, dev)
