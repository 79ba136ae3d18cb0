"""Property test: random well-typed expressions mean in the kernel what they mean in the
front end's ``fold`` (through the reference evaluator), on random observations."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from shire_dsl.compiler.reference import encode_sample
from shire_dsl.guide import compile_source
from shire_dsl.lang.errors import ShireError
from shire_dsl.lang.functions import FUNCTIONS
from tests.compiler.helpers import kernel_values
from tests.profiles import examples

NAMES = ["a", "b", "c", "d"]
NUMERIC = {name: f for name, f in FUNCTIONS.items() if name not in ("where", "select")}
numbers = st.one_of(st.integers(0, 5).map(str), st.sampled_from(["0.5", "1.5", "2.25", "0.1", "3"]))


def numeric(depth: int):
    leaf = st.one_of(st.sampled_from(NAMES), numbers, st.just("pi"))
    if depth <= 0:
        return leaf
    sub = numeric(depth - 1)
    return st.one_of(
        leaf,
        st.tuples(sub, st.sampled_from("+-*/"), sub).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        sub.map(lambda x: f"-({x})"),
        st.sampled_from(sorted(NUMERIC)).flatmap(
            lambda n: st.lists(sub, min_size=NUMERIC[n].min_args,
                               max_size=NUMERIC[n].max_args or NUMERIC[n].min_args + 2)
            .map(lambda args, n=n: f"{n}({', '.join(args)})")),
        st.tuples(condition(depth - 1), sub, sub).map(lambda t: f"where({t[0]}, {t[1]}, {t[2]})"),
        st.tuples(sub, st.lists(sub, min_size=2, max_size=4)).map(
            lambda t: f"select({t[0]}, {', '.join(t[1])})"),
    )


def condition(depth: int):
    sub = numeric(max(depth - 1, 0))
    comparison = st.tuples(sub, st.sampled_from(["<", "<=", ">", ">=", "==", "!="]), sub).map(
        lambda t: f"({t[0]} {t[1]} {t[2]})")
    if depth <= 0:
        return comparison
    inner = condition(depth - 1)
    return st.one_of(
        comparison,
        st.tuples(inner, st.sampled_from(["and", "or"]), inner).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        inner.map(lambda x: f"not {x}"),
    )


@settings(max_examples=examples(80), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(numeric(3), condition(2), st.integers(0, 2**31 - 1))
def test_random_expressions_match_the_reference(expr, cond, seed):
    text = f"""intuition expr for "CartPole-v1" {{
      observe a = obs[0], b = obs[1], c = obs[2], d = obs[3]
      let e = {expr}
      let k = {cond}
      state s {{lo, hi}} = threshold(e, 0.0)
      state t {{no, yes, maybe}} = cases {{
        yes if k
        maybe if e > 1 or not k
        no otherwise
      }}
      node push {{left, right}} given s, t {{ default: 0.5, 0.5 }}
      actions discrete {{ 0: push=left  1: push=right }}
    }}"""
    try:
        it = compile_source(text, "expr.intuit")
    except ShireError as exc:  # a generated constant that folds to inf or NaN is refused
        assume("folds to" not in str(exc))
        raise
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(32, 4, generator=g, dtype=torch.float64) * 2
    obs[:4] = torch.round(obs[:4])  # whole numbers: ties in select, equal comparisons
    obs[4, 1] = obs[4, 0]
    values = {m.name: value for m, value in kernel_values(it, obs)}
    e_kernel, k_kernel = values.get("e"), values.get("k")
    for i, row in enumerate(obs.tolist()):
        env = encode_sample(it.checked, row).env
        for name, got_all in (("e", e_kernel), ("k", k_kernel)):
            if got_all is None:
                continue
            got = float(got_all[i]) if isinstance(got_all, torch.Tensor) and got_all.dim() else (
                float(got_all))
            want = env[name]
            if math.isfinite(want):
                assert math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-9), (name, row, got, want)
            else:
                assert not math.isfinite(got), (name, row, got, want)
    # Where every input is finite, the encoded states match the reference too.
    finite = [i for i in range(len(obs))
              if math.isfinite(encode_sample(it.checked, obs[i].tolist()).env.get("e", 0.0))
              and (e_kernel is None or not isinstance(e_kernel, torch.Tensor) or e_kernel.dim() == 0
                   or math.isfinite(float(e_kernel[i])))]
    if finite:
        sub = obs[finite]
        got = it.kernel.encode.evidence(sub, torch.float64)
        want = []
        for row in sub.tolist():
            idx = encode_sample(it.checked, row).indices
            want.append(sum(x * s for x, s in zip(idx, it.ir.evidence_strides, strict=True)))
        assert got.tolist() == want


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(condition(2), condition(1), st.integers(0, 2**31 - 1))
def test_random_soft_cases_match_the_reference(first, second, seed):
    text = f"""intuition soft for "CartPole-v1" {{
      observe a = obs[0], b = obs[1], c = obs[2], d = obs[3]
      let k = {second}
      state t {{no, yes, maybe}} = cases {{
        yes if {first}
        maybe if k or a > b
        no otherwise
      }} softness 0.7
      node push {{left, right}} given t {{ default: 0.5, 0.5 }}
      actions discrete {{ 0: push=left  1: push=right }}
    }}"""
    it = compile_source(text, "soft.intuit")
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(16, 4, generator=g, dtype=torch.float64)
    obs[:3] = torch.round(obs[:3])
    v = kernel_values(it, obs)
    finite = [all(math.isfinite(float(x[i])) for m, x in v
                  if m.numeric and isinstance(x, torch.Tensor) and x.dim()) for i in range(len(obs))]
    members = it.kernel.encode.states(obs, torch.float64)[0]
    for i, row in enumerate(obs.tolist()):
        if not finite[i]:
            continue
        want = encode_sample(it.checked, row).memberships[0]
        assert members[i].tolist() == pytest.approx(list(want), abs=1e-9), (row, first, second)
        assert float(members[i].sum()) == pytest.approx(1.0)
