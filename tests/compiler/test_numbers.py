"""Numbers in a generated kernel: as the author wrote them (``-pi / 2``, ``1e-3``) where
Python reads that text back to the very float the language folds it to, otherwise the
shortest literal of that float (``repr``); the table's numbers too, so that nothing is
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


def test_numbers_print_as_written_and_the_table_as_the_shortest_literal():
    it = compile_source(SOURCE)
    src = it.kernel_source
    for line in [
        "l_scaled = o_x * (0.1 * 0.9)",  # folded in Python to the float fold gives
        "l_huge = o_v * 1e22 + 2.50",
        "l_tiny = o_theta - 1e-3",
        "s_a = (l_scaled >= -0.3).long()  # lo below -0.3",
        "B_EDGES = (-pi / 2, 0.0, pi / 2)",
        "_rt.soft_threshold(l_huge, 2 * pi, 1e-2)",  # 2 * pi, softness 1e-2
        "(0.3333333333333333, 0.6666666666666666),  # a=lo, b=down, c=lo",  # 1/3, 2/3
        "(0.9, 0.1),  # a=hi, b=down, c=lo",
    ]:
        assert line in src, line


def test_numbers_as_written_compute_the_folded_floats():
    it = compile_source(SOURCE)
    obs = torch.randn(64, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    v = it.kernel.encode.values(obs, torch.float64)
    assert torch.equal(v["l_scaled"], obs[:, 0] * 0.09000000000000001)
    assert torch.equal(v["l_huge"], obs[:, 1] * 1e22 + 2.5)
    assert torch.equal(v["l_tiny"], obs[:, 2] - 0.001)
    assert it.kernel.B_EDGES == (-1.5707963267948966, 0.0, 1.5707963267948966)


def test_a_constant_python_cannot_write_as_written_is_its_float():
    it = compile_source(SOURCE.replace("x * (0.1 * 0.9)", "x * (1 / 3 + mod(-7, 3))"))
    assert "l_scaled = o_x * 2.3333333333333335" in it.kernel_source  # mod(-7, 3) is 2


def test_the_printed_table_is_the_exact_table():
    it = compile_source(SOURCE)
    assert torch.equal(runtime.kernel_table(it.kernel), it.table)
