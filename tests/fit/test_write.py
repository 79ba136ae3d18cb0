"""The fitted file: the formatted text byte for byte outside the CPT rows, a count comment
on every row, wildcard and default rows made explicit, and it checks and is fmt-clean."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import shire_dsl
from shire_dsl.fit.data import checked_pairs
from shire_dsl.fit.estimate import fit_intuition
from shire_dsl.fit.write import diff_text, fitted_text, rounded
from shire_dsl.guide import compile_source
from shire_dsl.lang import check_source, format_source

ROOT = Path(__file__).resolve().parents[2]


def _row_lines(text: str) -> set[int]:
    tree = check_source(text).tree
    return {r.span.line for item in tree.items if hasattr(item, "rows") for r in item.rows}


@pytest.mark.parametrize("digits", [1, 4, 12])
def test_rounded_rows_sum_to_one(digits):
    rng = np.random.default_rng(digits)
    for _ in range(50):
        p = rng.dirichlet(np.ones(5))
        parts = rounded(p, digits)
        assert sum(round(float(x) * 10**digits) for x in parts) == 10**digits
        assert max(abs(float(x) - v) for x, v in zip(parts, p, strict=True)) <= 10**-digits


def test_only_the_cpt_rows_change():
    path = ROOT / "intuitions" / "cartpole.intuit"
    intuition = shire_dsl.load(path)
    rng = np.random.default_rng(0)
    obs = rng.normal(0, 0.1, size=(200, 4))
    pairs = checked_pairs(obs, (obs[:, 2] > 0).astype(int), intuition, "t")
    text = fitted_text(intuition, fit_intuition(intuition, pairs, 5.0))
    before = format_source(path.read_text()).split("\n")
    after = text.split("\n")
    assert len(before) == len(after)
    rows = _row_lines(format_source(path.read_text()))
    changed = {i for i, (a, b) in enumerate(zip(before, after, strict=True), start=1) if a != b}
    assert changed == rows
    assert all("# fit: " in after[i - 1] and "samples" in after[i - 1] for i in rows)
    assert format_source(text) == text
    check_source(text)


def test_wildcard_and_default_rows_become_explicit_and_refits_do_not_stack_comments():
    path = ROOT / "intuitions" / "taxi.intuit"
    intuition = shire_dsl.load(path)
    rng = np.random.default_rng(1)
    obs, actions = rng.integers(0, 500, size=300), rng.integers(0, 6, size=300)
    fit = fit_intuition(intuition, checked_pairs(obs, actions, intuition, "t"), 10.0)
    text = fitted_text(intuition, fit, digits=3)
    again = compile_source(text, "taxi_fit.intuit")
    assert again.checked.node("move").table  # checks, compiles
    code = [line.split("#")[0] for line in text.split("\n")]
    assert not any(" _)" in c or "default:" in c for c in code)
    assert text.count("# fit:") == 3 * 3 * 2  # every combination its own row
    assert "# the one left: (south, east, _)" in text  # the author's comment stays
    # Refit the fitted file: its rows keep one count comment each.
    text2 = fitted_text(again, fit_intuition(again, checked_pairs(obs, actions, again, "t"), 10.0), 3)
    assert all(line.count("# fit:") <= 1 for line in text2.split("\n"))
    assert "# the one left" in text2


def test_written_probabilities_are_the_estimates_and_no_data_says_so():
    path = ROOT / "intuitions" / "cartpole_angvel.intuit"
    intuition = shire_dsl.load(path)
    rng = np.random.default_rng(2)
    obs = rng.normal(0, 0.1, size=(300, 4))
    obs[:, 2:] = np.abs(obs[:, 2:])  # the pole only ever leans right
    fit = fit_intuition(intuition, checked_pairs(obs, rng.integers(0, 2, 300), intuition, "t"), 2.0)
    text = fitted_text(intuition, fit, digits=12)
    assert "# fit: no data, written row kept" in text
    again = compile_source(text)
    for node in fit.nodes:
        np.testing.assert_allclose(np.array(again.checked.node(node.name).table), node.table,
                                   rtol=0, atol=1e-9)
    diff = diff_text(intuition, fit)
    assert "->" in diff and "no data" in diff
