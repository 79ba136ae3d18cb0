"""The one numbering of joint states, and that every reader of a table uses it."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shire_dsl import load
from shire_dsl.lang import radix

LUNAR = Path(__file__).resolve().parents[2] / "intuitions" / "lunarlander.intuit"
sizes_st = st.lists(st.integers(1, 5), min_size=0, max_size=4)


@given(sizes_st)
def test_index_and_digits_are_inverse_in_combos_order(sizes):
    combos = list(radix.combos(sizes))
    assert len(combos) == int(np.prod(sizes))
    for i, d in enumerate(combos):
        assert radix.index(d, sizes) == i
        assert radix.digits(i, sizes) == d
        assert sum(x * s for x, s in zip(d, radix.strides(sizes), strict=True)) == i
    table = radix.digit_table(sizes)
    assert table.shape == (len(combos), len(sizes))
    assert [tuple(r) for r in table.tolist()] == combos


def test_first_variable_is_most_significant():
    assert radix.strides([2, 3, 4]) == (12, 4, 1)
    assert radix.index([1, 0, 2], [2, 3, 4]) == 14
    assert radix.digits(14, [2, 3, 4]) == (1, 0, 2)


def test_index_takes_arrays_elementwise():
    a, b = np.array([0, 1, 1]), np.array([2, 0, 1])
    assert radix.index([a, b], [2, 3]).tolist() == [2, 3, 4]


def test_index_rejects_a_digit_count_that_does_not_match():
    with pytest.raises(ValueError, match="2 digits for 3 variables"):
        radix.index([0, 1], [2, 2, 2])


def test_cpt_rows_and_configurations_are_read_by_the_same_rule():
    """A CPT row found by row_index holds the distribution the file wrote for that key."""
    checked = load(LUNAR).checked
    node = checked.node("main")
    for r in range(len(node.table)):
        digits = dict(zip(node.parents, checked.row_digits("main", r), strict=True))
        assert checked.row_index("main", digits) == r
    amap = checked.action_map
    assert [checked.config_index(a) for a in amap.assignments] == list(load(LUNAR).ir.action_configs)
