"""Property test: random well-typed expressions mean in the kernel what they mean in the
front end's ``fold`` (through the reference evaluator), on random observations."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shire_dsl.compiler.reference import encode_sample
from shire_dsl.guide import compile_source
from shire_dsl.lang import ast
from shire_dsl.lang.errors import ShireError
from shire_dsl.lang.functions import FUNCTIONS, NotConstant, fold
from tests.compiler.helpers import kernel_values
from tests.profiles import examples

NAMES = ["a", "b", "c", "d"]
NUMERIC = {name: f for name, f in FUNCTIONS.items() if name not in ("where", "select")}
NUMBERS = ["0", "1", "2", "3", "4", "5", "0.5", "1.5", "2.25", "0.1"]

# The generators draw (text, AST) pairs: the AST is what the front end folds, so that a
# constant part which folds to inf or NaN (``pi / 0``, ``sqrt(-(3))``, ``exp(exp(exp(5)))``)
# is never drawn. The checker refuses such a part (test_a_constant_division_by_zero_is_refused
# below, and tests/lang/bad/constant_not_finite.intuit); these tests are about what the kernel
# computes, so every expression they draw must check.


def _finite_where_constant(pair: tuple[str, ast.Expr]) -> bool:
    try:
        return math.isfinite(fold(pair[1]))
    except NotConstant:
        return True


def _leaf():
    return st.one_of(
        st.sampled_from(NAMES).map(lambda n: (n, ast.Name(n))),
        st.sampled_from(NUMBERS).map(lambda x: (x, ast.Number(float(x), x))),
        st.just(("pi", ast.Name("pi"))))


def _binary(t):
    (lt, lx), op, (rt, rx) = t
    return f"({lt} {op} {rt})", ast.Binary(op, lx, rx)


def _call(name: str, args: list):
    return f"{name}({', '.join(t for t, _ in args)})", ast.Call(ast.Ident(name),
                                                               tuple(x for _, x in args))


def numeric_pairs(depth: int):
    leaf = _leaf()
    if depth <= 0:
        return leaf
    sub = numeric_pairs(depth - 1)
    return st.one_of(
        leaf,
        st.tuples(sub, st.sampled_from("+-*/"), sub).map(_binary),
        sub.map(lambda x: (f"-({x[0]})", ast.Unary("-", x[1]))),
        st.sampled_from(sorted(NUMERIC)).flatmap(
            lambda n: st.lists(sub, min_size=NUMERIC[n].min_args,
                               max_size=NUMERIC[n].max_args or NUMERIC[n].min_args + 2)
            .map(lambda args, n=n: _call(n, args))),
        st.tuples(condition_pairs(depth - 1), sub, sub).map(lambda t: _call("where", list(t))),
        st.tuples(sub, st.lists(sub, min_size=2, max_size=4)).map(
            lambda t: _call("select", [t[0], *t[1]])),
    ).filter(_finite_where_constant)


def condition_pairs(depth: int):
    sub = numeric_pairs(max(depth - 1, 0))
    comparison = st.tuples(sub, st.sampled_from(["<", "<=", ">", ">=", "==", "!="]), sub).map(
        _binary)
    if depth <= 0:
        return comparison
    inner = condition_pairs(depth - 1)
    return st.one_of(
        comparison,
        st.tuples(inner, st.sampled_from(["and", "or"]), inner).map(_binary),
        inner.map(lambda x: (f"not {x[0]}", ast.Unary("not", x[1]))),
    )


def numeric(depth: int):
    """Numeric expression text whose every constant part folds to a finite number."""
    return numeric_pairs(depth).map(lambda pair: pair[0])


def condition(depth: int):
    """Boolean expression text whose every constant part folds to a finite number."""
    return condition_pairs(depth).map(lambda pair: pair[0])


def test_the_generators_draw_no_constant_that_folds_to_inf_or_nan():
    """What the generators exclude is what the checker refuses: a constant that is not finite."""
    assert not _finite_where_constant(("(pi / 0)", ast.Binary("/", ast.Name("pi"),
                                                                ast.Number(0.0, "0"))))
    assert not _finite_where_constant(("sqrt(-(3))", ast.Call(ast.Ident("sqrt"), (
        ast.Unary("-", ast.Number(3.0, "3")),))))
    assert _finite_where_constant(("(a / 0)", ast.Binary("/", ast.Name("a"), ast.Number(0.0, "0"))))
    assert _finite_where_constant(("(pi / 2)", ast.Binary("/", ast.Name("pi"), ast.Number(2.0, "2"))))


SOFT_DIVISION_BY_ZERO = """intuition soft for "CartPole-v1" {
  observe a = obs[0], b = obs[1], c = obs[2], d = obs[3]
  let k = (b < 3 / (1 - 1))
  state t {no, yes, maybe} = cases {
    yes if (a < (pi / 0))
    maybe if k or a > b
    no otherwise
  } softness 0.7
  node push {left, right} given t { default: 0.5, 0.5 }
  actions discrete { 0: push=left  1: push=right }
}"""


def test_a_constant_division_by_zero_is_refused_at_its_place():
    """The draw that once failed the soft-cases test: a literal and a constant-zero divisor,
    each refused at file:line:col of the division, with the reason."""
    with pytest.raises(ShireError) as err:
        compile_source(SOFT_DIVISION_BY_ZERO, "soft.intuit")
    found = [(d.file, d.span.line, d.span.column, d.message, d.hint)
             for d in err.value.diagnostics]
    assert [f[:3] for f in found] == [("soft.intuit", 3, 16), ("soft.intuit", 5, 18)]
    assert all("folds to inf" in m and "division by zero" in h for *_, m, h in found)
    assert str(err.value).startswith("soft.intuit:3:16: error: this constant folds to inf")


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
    it = compile_source(text, "expr.intuit")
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
