"""Numbers in a generated kernel: the shortest literal that reads back to the same float
(``repr``), for numbers from the source and for folded ones alike, so that nothing is
rounded on the way into the module."""

from __future__ import annotations

import torch

from shire_dsl.compiler import runtime
from shire_dsl.guide import compile_source

SOURCE = """intuition numbers for "CartPole-v1" {
  observe x = obs[0], v = obs[1], theta = obs[2]

  let scaled = x * (0.1 * 0.9)
  let huge = v * 1e22 + 2.50
  let tiny = theta - 1e-3

  state a {lo, hi} = threshold(scaled, -0.3)
  state b {down, lo, hi, up} = bins(tiny, [-pi / 2, 0.0, pi / 2])
  state c {lo, hi} = threshold(huge, 2 * pi) softness 1e-2

  node push {left, right} given a, b, c {
    (hi, down, lo): 0.9, 0.1
    default: 1/3, 2/3
  }

  actions discrete {
    0: push=left
    1: push=right
  }
}
"""


def test_numbers_print_as_the_shortest_literal_of_their_value():
    it = compile_source(SOURCE)
    src = it.kernel_source
    for line in [
        "l_scaled = o_x * 0.09000000000000001",  # folded: the float 0.1 * 0.9 is, not 0.09
        "l_huge = (o_v * 1e+22) + 2.5",  # 1e22 and 2.50 as Python writes them
        "l_tiny = o_theta - 0.001",  # 1e-3
        "s_a = (l_scaled >= (-0.3)).long()  # lo below -0.3",
        "(-1.5707963267948966, 0.0, 1.5707963267948966)",  # -pi / 2, 0.0, pi / 2
        "torch.sigmoid((l_huge - 6.283185307179586) / 0.01)",  # 2 * pi, softness 1e-2
        "(0.3333333333333333, 0.6666666666666666),  # a=lo, b=down, c=lo",  # 1/3, 2/3
        "(0.9, 0.1),  # a=hi, b=down, c=lo",
    ]:
        assert line in src, line


def test_the_printed_table_is_the_exact_table():
    it = compile_source(SOURCE)
    assert torch.equal(runtime.kernel_table(it.kernel), it.table)
