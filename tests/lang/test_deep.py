"""Property tests: expressions of any length and depth get an answer or a ShireError from
every command that reads them (check, fmt, compile, inspect --obs), never a crash.

Long chains, unary runs, nested calls and mixtures are drawn around the nesting limit
(where the checker hands them on to the compiler) and well past it; a run draws
1,000 + 200 + 30 examples. The 300,000-term and 50,000-minus cases are in test_limits.py.
"""

from __future__ import annotations

import random
import tempfile
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shire_dsl.cli import main
from shire_dsl.explain.trace import trace
from shire_dsl.guide import compile_source
from shire_dsl.lang import ShireError, check, check_source, parse
from shire_dsl.lang.format import format_tree
from shire_dsl.lang.limits import MAX_NESTING
from tests.profiles import examples

TEMPLATE = '''intuition deep for "CartPole-v1" {
  observe x = obs[0], w = obs[3]
  let y = %(value)s
  state a {l, r} = threshold(y, %(const)s)
  state b {l, r} = cases {
    l if %(cond)s
    r otherwise
  }
  node p {l, r} given a, b { default: 0.5, 0.5 }
  actions discrete { 0: p=l  1: p=r }
  loss hinge margin %(margin)s
}
'''

# Each wraps an expression e in one more level (some in two: a call and its argument list).
WRAPS = [  # X and W stand for the observations (or constants, in a constant position)
    "-{}", "+{}", "-({})", "abs({})", "({} + X)", "(X - {})", "{} * W", "(W / {})",
    "max(X, {}, 1)", "min({}, W)", "where(X > 0, {}, 0.5)", "select(X, {}, W)",
    "atan2({}, 1)", "clip({}, -1, 1)", "wrap({})", "sqrt(abs({}))", "mod({}, 2)",
]
CHAINS = [" + ", " - ", " * ", " / "]


@st.composite
def deep_expression(draw, constant: bool = False) -> str:
    """An expression some levels deep: mostly near MAX_NESTING, sometimes far past it."""
    depth = draw(st.one_of(
        st.integers(1, 30),
        st.integers(MAX_NESTING - 8, MAX_NESTING + 8),
        st.integers(MAX_NESTING - 8, MAX_NESTING + 8),
        st.integers(MAX_NESTING + 9, 250),
    ))
    if draw(st.integers(0, 49)) == 0:  # now and then far past the limit
        depth = draw(st.sampled_from([1_000, 3_000]))
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))
    shape = draw(st.sampled_from(["chain", "unary", "calls", "mixed"]))
    leaf = "1" if constant else "x"
    if shape == "chain":
        return rng.choice(CHAINS).join([leaf] * depth)
    if shape == "unary":
        return "".join(rng.choice("-+") for _ in range(depth)) + leaf
    if shape == "calls":
        return "abs(" * depth + leaf + ")" * depth
    text = leaf
    for _ in range(depth):
        wrap = rng.choice(WRAPS)
        x, w = ("2", "3") if constant else ("x", "w")
        text = wrap.replace("X", x).replace("W", w).format(text)
    return text


@st.composite
def programs(draw) -> str:
    """The template with one deep expression in a run-time and in a constant position."""
    where = draw(st.sampled_from(["value", "cond", "const", "margin"]))
    slots = {"value": "x", "cond": "w > 0", "const": "0.0", "margin": "1.0"}
    deep = draw(deep_expression(constant=where in ("const", "margin")))
    slots[where] = f"{deep} > 0" if where == "cond" else deep
    return TEMPLATE % slots


def _check(text: str):
    try:
        return check_source(text, "deep.intuit")
    except ShireError as exc:
        assert exc.errors and all(d.span.line >= 1 and d.span.column >= 1 for d in exc.errors)
        return None


MANY = settings(max_examples=examples(1000), deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@MANY
@given(programs())
def test_check_and_fmt_answer_any_expression(text: str):
    try:  # parsed once, then checked and formatted as `shire check` and `shire fmt` do
        tree = parse(text, "deep.intuit")
    except ShireError as exc:
        assert "nests more than" in exc.errors[0].message
        return
    try:
        check(tree, text, "deep.intuit")
    except ShireError as exc:
        assert exc.errors
    formatted = format_tree(tree, text)
    assert parse(formatted) == tree  # the formatter keeps the tree at any depth it accepts


@settings(max_examples=examples(200, dev=8), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(programs())
def test_compile_and_trace_whatever_the_checker_accepts(text: str):
    checked = _check(text)
    if checked is None:
        return
    intuition = compile_source(text, "deep.intuit")  # codegen walks the depth the checker let by
    assert intuition.table.shape == (4, 2)
    obs = [0.1, 0.2, 0.3, -0.4]
    try:
        t = trace(intuition, obs)
    except ShireError as exc:  # a deep let that overflows at this observation: both refuse it
        assert "inf" in exc.errors[0].message or "NaN" in exc.errors[0].message
        return
    # the trace's walk through the text lands where the generated kernel does
    kernel_q = intuition.q(torch.tensor([obs], dtype=torch.float64))[0]
    assert list(t.q.values()) == pytest.approx(kernel_q.tolist(), abs=1e-9)
    assert t.render().startswith("trace of deep for CartPole-v1")


@settings(max_examples=examples(30, dev=4), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(programs())
def test_the_cli_commands_exit_0_or_1(text: str):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "deep.intuit"
        path.write_text(text)
        check, fmt, compiled, inspected = (
            main(["check", "-q", str(path)]), main(["fmt", "--check", str(path)]),
            main(["compile", "-q", "-o", str(Path(tmp) / "out"), str(path)]),
            main(["inspect", str(path), "--obs=0.1,0.2,0.3,-0.4"]))
    # the commands agree: compile and inspect succeed exactly when check does (inspect may
    # still refuse the one observation, with 1), and fmt only fails on a file check refuses
    # or one it would rewrite; never 2 (usage) or 3 (internal)
    assert compiled == check and fmt in (0, 1) and inspected in (check, 1)
    assert check == 1 or inspected in (0, 1)
    if check == 1:
        assert inspected == 1
