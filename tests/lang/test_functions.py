from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from shire_dsl.guide import compile_source
from shire_dsl.lang.functions import FUNCTIONS, _wrap, fold
from shire_dsl.lang.parser import parse
from tests.profiles import examples


def _expr(text: str):
    tree = parse(f'intuition t for "CartPole-v1" {{ let v = {text} }}')
    return tree.items[0].value


@pytest.mark.parametrize("text, value", [
    ("1 + 2 * 3", 7.0), ("-(2 - 5) / 2", 1.5), ("abs(-2)", 2.0), ("sign(-3)", -1.0),
    ("atan2(1, 0)", math.pi / 2), ("hypot(3, 4)", 5.0), ("mod(-1, 3)", 2.0), ("mod(1, -3)", -2.0),
    ("min(3, 1, 2)", 1.0), ("max(3, 1, 2)", 3.0), ("clip(5, 0, 1)", 1.0),
    ("select(1, 10, 20, 30)", 20.0), ("select(7, 10, 20, 30)", 30.0),
    ("where(1 < 2, 4, 5)", 4.0), ("floor(-0.5)", -1.0), ("1 / 0", math.inf),
    ("wrap(pi)", -math.pi), ("wrap(3 * pi)", -math.pi), ("wrap(-pi)", -math.pi),
])
def test_fold(text, value):
    assert fold(_expr(text)) == pytest.approx(value)


@settings(max_examples=examples(300), deadline=None)
@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_stays_in_half_open_interval(x):
    assert -math.pi <= _wrap(x) < math.pi


def test_kernel_wrap_agrees_with_fold_at_the_boundary():
    k = compile_source('''intuition w for "CartPole-v1" {
  observe a = obs[0]
  state s {lo, hi} = threshold(wrap(a), 3.0)
  node n {l, r} given s { lo: 0.9, 0.1  hi: 0.1, 0.9 }
  actions discrete { 0: n=l  1: n=r }
}''')
    obs = torch.tensor([[math.pi, 0, 0, 0], [3 * math.pi, 0, 0, 0], [3.1, 0, 0, 0]],
                       dtype=torch.float64)
    assert k.encode(obs).tolist() == [0, 0, 1]  # wrap(pi) is -pi, below the threshold


def test_every_function_has_a_folding_rule():
    from shire_dsl.lang.functions import _FOLD

    assert set(_FOLD) == set(FUNCTIONS)
