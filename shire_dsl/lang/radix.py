"""How every joint state is numbered: mixed radix, the first variable most significant.

One rule serves the evidence (the abstract states in declaration order), the action-node
configurations, a CPT's parent combinations and a Discrete observation's ``decode``. Every
module that turns digits into an index or back calls these, so the orders cannot drift
apart (the compiled table, the loss's columns, ``shire inspect``, ``shire explain`` and
``shire fit`` all read rows by it).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np


def strides(sizes: Sequence[int]) -> tuple[int, ...]:
    """Place values: index = sum(digit * stride); the last variable's stride is 1."""
    return tuple(math.prod(sizes[k + 1:]) for k in range(len(sizes)))


def index(digits: Sequence[Any], sizes: Sequence[int]) -> Any:
    """The index of ``digits``. Digits may be numpy arrays (one index per element)."""
    if len(digits) != len(sizes):
        raise ValueError(f"{len(digits)} digits for {len(sizes)} variables")
    out: Any = 0
    for d, n in zip(digits, sizes, strict=True):
        out = out * n + d
    return out


def digits(i: int, sizes: Sequence[int]) -> tuple[int, ...]:
    """The digits of index ``i`` (the inverse of :func:`index`)."""
    out = []
    for n in reversed(sizes):
        out.append(i % n)
        i //= n
    return tuple(reversed(out))


def combos(sizes: Sequence[int]) -> Iterator[tuple[int, ...]]:
    """Every joint state's digits, in index order."""
    return itertools.product(*[range(n) for n in sizes])


def digit_table(sizes: Sequence[int]) -> np.ndarray:
    """D[i, k]: variable k's digit in joint state i, shape [prod(sizes), len(sizes)]."""
    return np.array(list(combos(sizes)), dtype=np.int64).reshape(math.prod(sizes), len(sizes))
