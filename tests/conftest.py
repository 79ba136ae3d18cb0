"""Two tiers: ``python -m pytest`` (the README's command) runs the fast one, deselecting
tests marked ``slow``; ``python -m pytest -m slow`` runs the rest (.ci/run runs both).

A test not marked slow that takes more than ``SHIRE_FAST_TEST_S`` seconds (default 15) fails,
named, so that the fast tier stays fast. What counts is the smaller of its wall time and its
CPU time (this process's and its finished children's, setup included): a loaded machine
stretches the first, not the second, so the bound catches slow tests, not busy machines.
"""

from __future__ import annotations

import os
import resource
import time

import pytest

from tests import profiles

FAST_TEST_S = float(os.environ.get("SHIRE_FAST_TEST_S", "15"))
_START = pytest.StashKey[tuple[float, float]]()


def _cpu_s() -> float:
    own, children = (resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if profiles.PROFILE != "ci":
        return
    for item in items:  # at the ci profile's counts, Hypothesis tests are slow ones
        if getattr(getattr(item, "obj", None), "is_hypothesis_test", False):
            item.add_marker(pytest.mark.slow)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item):
    item.stash[_START] = (time.perf_counter(), _cpu_s())
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item):
    result = yield
    wall0, cpu0 = item.stash[_START]
    wall, cpu = time.perf_counter() - wall0, _cpu_s() - cpu0
    if min(wall, cpu) > FAST_TEST_S and item.get_closest_marker("slow") is None:
        pytest.fail(f"{item.nodeid} took {wall:.1f} s ({cpu:.1f} s of CPU), more than the fast "
                    f"tier's {FAST_TEST_S:g} s: make it cheaper, or mark it @pytest.mark.slow "
                    "(and keep a fast test of the same code)", pytrace=False)
    return result
