"""Bad observations: NaN, inf, out of range or mis-shaped inputs raise an error that names
the component (or let, or state input) and the first bad sample, never a wrong lookup."""

from __future__ import annotations

import math

import pytest
import torch

from shire_dsl.guide import ObservationError, load
from shire_dsl.lang import ShireError
from tests.compiler.helpers import SHIPPED, TEST_NETS

NET = {p.stem: p for p in TEST_NETS}
LANDER = next(p for p in SHIPPED if p.stem == "lunarlander")
TAXI = next(p for p in SHIPPED if p.stem == "taxi")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("column,name", [(2, "vx"), (4, "angle"), (0, "px")])
def test_non_finite_observation_names_the_component_and_sample(bad, column, name):
    it = load(LANDER)
    obs = torch.zeros(50, 8)
    obs[:, 3] = -0.5
    obs[17, column] = bad
    obs[30, column] = bad
    for call in (it.encode, it.q, it.prepare):
        with pytest.raises(ObservationError) as info:
            call(obs)
        err = info.value
        assert err.component == name and err.batch_index == 17
        text = str(err)
        assert f"observation '{name}' (obs[{column}])" in text
        assert "batch index 17" in text
        assert "lunarlander.intuit:" in text.splitlines()[0]  # file:line:col of the observe


def test_error_is_a_shire_error_and_a_value_error_with_a_caret():
    it = load(LANDER)
    obs = torch.zeros(3, 8)
    obs[1, 4] = math.nan
    with pytest.raises(ValueError) as info:
        it.encode(obs)
    assert isinstance(info.value, ShireError)
    lines = str(info.value).splitlines()
    assert "observe" in lines[1] and "^" in lines[2]


def test_nan_from_a_let_names_the_let():
    it = load(NET["guarded"])
    obs = torch.tensor([[4.0, 0, 1.0, 0], [1.0, 0, 0.5, 0], [-1.0, 0, 0.5, 0]])
    with pytest.raises(ObservationError) as info:
        it.encode(obs)
    assert info.value.component == "root" and info.value.batch_index == 2
    assert "let 'root' is NaN at batch index 2" in str(info.value)
    # theta / x with x = 0: inf (or NaN for 0/0) in the let 'ratio'.
    obs = torch.tensor([[4.0, 0, 1.0, 0], [0.0, 0, 0.5, 0]])
    with pytest.raises(ObservationError) as info:
        it.encode(obs)
    assert info.value.component == "ratio" and info.value.batch_index == 1
    assert "inf" in str(info.value)


def test_huge_but_finite_values_are_not_an_error():
    it = load(next(p for p in SHIPPED if p.stem == "cartpole"))
    obs = torch.full((4096, 4), 3e38, dtype=torch.float32)  # the check's sum overflows
    assert it.encode(obs).tolist() == [1] * 4096
    # ... while an overflow inside a let is one (hypot of huge components is inf).
    lander = torch.full((4, 8), 3e38, dtype=torch.float32)
    with pytest.raises(ObservationError, match="let 'distance' is inf"):
        load(LANDER).encode(lander)


def test_taxi_observation_out_of_range_or_not_whole():
    it = load(TAXI)
    with pytest.raises(ObservationError, match=r"batch index 2 is 500, outside its Discrete\(500\)"):
        it.encode(torch.tensor([0, 499, 500, 7]))
    with pytest.raises(ObservationError, match="batch index 0 is -1"):
        it.q(torch.tensor([-1]))
    with pytest.raises(ObservationError, match="not a whole number"):
        it.encode(torch.tensor([1.0, 2.5]))
    with pytest.raises(ObservationError, match="not a whole number"):
        it.encode(torch.tensor([math.nan]))
    assert it.encode(torch.tensor([1.0, 2.0])).tolist() == it.encode(torch.tensor([1, 2])).tolist()


def test_shape_errors():
    it = load(LANDER)
    with pytest.raises(ObservationError, match=r"shape \[B, 8\]; got shape \[8\]"):
        it.encode(torch.zeros(8))
    with pytest.raises(ObservationError, match=r"got shape \[5, 4\]"):
        it.encode(torch.zeros(5, 4))
    with pytest.raises(ObservationError, match=r"\[B\] or \[B, 1\]"):
        load(TAXI).encode(torch.zeros(5, 2, dtype=torch.long))


def test_bad_values_in_taxi_lookups_still_raise():
    """A Discrete-observation kernel looks values up in a table; values whose lets are NaN
    are flagged when the table is built, and a batch that contains one raises."""
    from shire_dsl.guide import compile_source

    it = compile_source("""intuition frozen for "FrozenLake-v1" {
      observe (row, col) = decode(obs, [4, 4])
      let r = sqrt(col - 1)
      state s {lo, hi} = threshold(r, 1.0)
      node go {left, down, right, up} given s { default: 0.25, 0.25, 0.25, 0.25 }
      actions discrete { 0: go=left  1: go=down  2: go=right  3: go=up }
    }""", "frozen.intuit")
    assert it.encode(torch.tensor([1, 2, 3, 5])).shape == (4,)  # col >= 1 everywhere
    with pytest.raises(ObservationError) as info:
        it.encode(torch.tensor([1, 2, 4, 8]))  # obs 4 and 8: col 0
    assert info.value.component == "r" and info.value.batch_index == 2
