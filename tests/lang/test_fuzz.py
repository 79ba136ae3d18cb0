"""Fuzzing the front end: whatever the text, only ShireError ever comes out."""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from shire_dsl.lang import ShireError, check_source
from tests.lang.strategies import programs
from tests.profiles import examples

ROOT = Path(__file__).resolve().parents[2]
SEEDS = [p.read_text() for p in sorted((ROOT / "intuitions").glob("*.intuit"))]
SEEDS += [p.read_text() for p in sorted((Path(__file__).parent / "bad").glob("*.intuit"))]
TOKENS = ["intuition", "for", '"CartPole-v1"', '"Taxi-v4"', "{", "}", "(", ")", "[", "]", ",", ":",
          "=", "==", "<", "obs", "observe", "let", "state", "threshold", "bins", "cases", "if",
          "otherwise", "node", "given", "default", "actions", "discrete", "box", "free", "loss",
          "hinge", "weight", "schedule", "linear", "decode", "0", "1", "0.5", "-", "/", "1e999",
          "x", "y", "abs", "select", "where", "\n", " ", "#", '"', "\\", "\x00", "é"]


def _run(text: str) -> None:
    try:
        check_source(text, "fuzz.intuit")
    except ShireError as exc:
        assert exc.errors, "a ShireError must carry at least one error"
        for d in exc.errors:
            assert d.span.line >= 1 and d.span.column >= 1
            d.render()


@st.composite
def mutated(draw) -> str:
    text = draw(st.sampled_from(SEEDS))
    for _ in range(draw(st.integers(1, 6))):
        if not text:
            break
        i = draw(st.integers(0, len(text) - 1))
        op = draw(st.sampled_from(["delete", "insert", "replace", "duplicate", "swap"]))
        if op == "delete":
            j = draw(st.integers(i, min(len(text), i + 12)))
            text = text[:i] + text[j:]
        elif op == "insert":
            text = text[:i] + draw(st.sampled_from(TOKENS)) + text[i:]
        elif op == "replace":
            text = text[:i] + draw(st.sampled_from(TOKENS)) + text[i + 1:]
        elif op == "duplicate":
            j = draw(st.integers(i, min(len(text), i + 40)))
            text = text[:j] + text[i:j] + text[j:]
        else:
            j = draw(st.integers(0, len(text) - 1))
            a, b = sorted((i, j))
            text = text[:a] + text[b:b + 1] + text[a + 1:b] + text[a:a + 1] + text[b + 1:]
    return text


FUZZ = settings(max_examples=examples(2500), deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FUZZ
@given(mutated())
def test_mutated_files_only_raise_shire_errors(text: str):
    _run(text)


@settings(max_examples=examples(1000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(TOKENS), max_size=40).map(" ".join))
def test_token_soup_only_raises_shire_errors(text: str):
    _run(text)


@settings(max_examples=examples(500), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=200))
def test_arbitrary_text_only_raises_shire_errors(text: str):
    _run(text)


@settings(max_examples=examples(500), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(programs())
# found by CI: a repeated node name whose first declaration has a bad parent reached the
# table-size check, which then looked up the parent's cardinality (KeyError)
@example('# head\nintuition _ for "CartPole-v1" { node _0 {a, b} given _ {  } observe _ = obs[0] '
         'observe _ = obs[0] observe _ = obs[0] node _0 {a, b} {  } }\n')
def test_generated_programs_only_raise_shire_errors(text: str):
    _run(text)
