"""The two tiers: an unmarked test over the fast tier's bound fails and is named, a slow one
does not, the default command deselects the slow ones, and the ci profile makes Hypothesis
tests slow ones at their own counts (each run in a child pytest, with the bound lowered so
that the check itself stays quick)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CASES = '''
import time
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from tests.profiles import examples


def _busy(seconds):
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_quick():
    pass


def test_burns():
    _busy(1.0)


@pytest.mark.slow
def test_burns_but_says_so():
    _busy(1.0)


@settings(max_examples=examples(120), database=None)
@given(st.integers())
def test_counts_its_examples(x):
    with open("examples.txt", "a") as fh:
        fh.write("x\\n")
'''


def _pytest(tmp_path: Path, *args: str, profile: str = "dev") -> subprocess.CompletedProcess:
    tests = tmp_path / "tests"
    tests.mkdir(exist_ok=True)
    (tests / "__init__.py").write_text("")
    for name in ("conftest.py", "profiles.py"):
        (tests / name).write_text((ROOT / "tests" / name).read_text())
    (tests / "test_cases.py").write_text(CASES)
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    env = {"PATH": "/usr/bin:/bin", "SHIRE_FAST_TEST_S": "0.5", "HYPOTHESIS_PROFILE": profile}
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)


def test_an_unmarked_slow_test_fails_named_and_the_default_skips_marked_ones(tmp_path):
    done = _pytest(tmp_path, "-rf")
    assert done.returncode == 1, done.stdout
    assert "1 failed, 2 passed, 1 deselected" in done.stdout
    assert "tests/test_cases.py::test_burns took" in done.stdout
    assert "mark it @pytest.mark.slow" in done.stdout
    assert "test_quick" not in done.stdout.split("short test summary")[1]
    assert 0 < _examples(tmp_path) <= 50  # the dev profile


def _examples(tmp_path: Path) -> int:
    return (tmp_path / "examples.txt").read_text().count("x")


def test_the_slow_tier_spares_marked_tests_and_takes_hypothesis_at_its_ci_counts(tmp_path):
    done = _pytest(tmp_path, "-m", "slow", profile="ci")
    assert done.returncode == 0, done.stdout
    assert "2 passed, 2 deselected" in done.stdout  # the burner marked slow, and Hypothesis
    assert _examples(tmp_path) == 120
