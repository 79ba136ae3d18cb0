"""The guide clause: parsed, checked against GUIDE_KINDS, printed back, and read on its own
as ``--set guide=...`` gives it (the bad cases in a file are under tests/lang/bad/guide_*)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shire_dsl.cli import main
from shire_dsl.lang import (
    GUIDE_KINDS,
    GuidePart,
    GuideSpec,
    ShireError,
    check_file,
    check_source,
    format_guide,
    format_source,
    parse,
    parse_guide_text,
)
from tests.profiles import examples

ROOT = Path(__file__).resolve().parents[2]
GUIDED = Path(__file__).parent / "data" / "guided.intuit"
CARTPOLE = ROOT / "intuitions" / "cartpole.intuit"

BODY = """intuition c for "CartPole-v1" {
  observe theta = obs[2]
  state lean {left, right} = threshold(theta, 0.0)
  node push {left, right} given lean { left: 0.8, 0.2  right: 0.2, 0.8 }
  actions discrete { 0: push=left  1: push=right }
  %s
}
"""


def _defaults(kind: str) -> tuple[tuple[str, float], ...]:
    return tuple((s.name, s.default) for s in GUIDE_KINDS[kind])


# ---------------------------------------------------------------- the list of kinds


def test_the_kinds_and_their_settings():
    assert tuple(GUIDE_KINDS) == ("hinge", "prior", "rollin", "shaping", "off")
    assert {k: _defaults(k) for k in GUIDE_KINDS} == {
        "hinge": (), "off": (),
        "prior": (("beta", 1.0), ("floor", 0.1), ("ablate", 0.0)),
        "rollin": (("share", 0.3), ("continue", 0.97)),
        "shaping": (("lambda", 0.9), ("rise", 100000.0)),
    }
    for settings_ in GUIDE_KINDS.values():  # every default lies in its own range
        assert all(s.admits(s.default) for s in settings_)


@pytest.mark.parametrize(("kind", "name", "inside", "outside"), [
    ("prior", "beta", [1e-9, 1, 50], [0, -1, math.inf, math.nan]),
    ("prior", "floor", [1e-6, 0.5, 1], [0, 1.0001]),
    ("rollin", "share", [0, 0.3, 0.999], [1, -0.1]),
    ("rollin", "continue", [0, 0.97], [1, 1.5]),
    ("shaping", "lambda", [0, 0.9, 1], [-0.01, 1.01]),
    ("shaping", "rise", [1, 100000, 1e7], [0, -5, 2.5]),
    ("prior", "ablate", [0, 1], [0.5, 2, -1]),
])
def test_each_setting_admits_its_range(kind, name, inside, outside):
    setting = next(s for s in GUIDE_KINDS[kind] if s.name == name)
    assert all(setting.admits(v) for v in inside)
    assert not any(setting.admits(v) for v in outside)


def test_the_mechanisms_are_names_to_the_grammar_not_keywords():
    # Checked against GUIDE_KINDS by the guide pass, so the list is written once (and a
    # misspelt mechanism gets a did-you-mean, not a syntax error).
    grammar = (ROOT / "shire_dsl" / "lang" / "grammar.lark").read_text()
    clause = grammar[grammar.index("guide_decl:"):grammar.index("// Expressions")]
    assert not any(f'"{k}"' in clause for k in GUIDE_KINDS)
    # and a user's names may still be the words
    c = check_source(BODY.replace("theta", "share") % "guide rollin share 0.5")
    assert c.guide.part("rollin").setting("share") == 0.5


# ---------------------------------------------------------------- in a file


def test_a_file_without_a_guide_clause_leaves_it_to_the_trainer():
    assert check_file(CARTPOLE).guide is None


def test_the_checked_clause_fills_every_setting_in_canonical_order():
    spec = check_file(GUIDED).guide
    assert spec == GuideSpec((GuidePart("prior", (("beta", 2.0), ("floor", 0.05), ("ablate", 0.0))),
                              GuidePart("rollin", (("share", 0.3), ("continue", 0.97)))))
    assert spec.kinds == ("prior", "rollin") and spec.part("shaping") is None
    assert spec.part("rollin").setting("continue") == 0.97
    assert (spec.span.line, spec.span.column) == (19, 3)
    assert (spec.parts[1].span.line, spec.parts[1].span.column) == (19, 35)
    with pytest.raises(KeyError):
        spec.part("prior").setting("share")


@pytest.mark.parametrize("clause", [
    "guide prior beta 1.0 floor 0.1",
    "guide prior beta 2 + rollin share 0.3 continue 0.95",
    "guide rollin",
    "guide hinge",
    "guide off",
    "guide shaping lambda 0.5 rise 1e5 + hinge + prior floor 1",
    "guide   rollin\n    continue 0.5+prior   # a comment\n",
])
def test_good_clauses_check_and_round_trip_through_fmt(clause):
    text = BODY % clause
    checked = check_source(text)
    formatted = format_source(text)
    assert parse(formatted) == parse(text)
    assert format_source(formatted) == formatted
    assert check_source(formatted).guide == checked.guide
    (line,) = [ln for ln in formatted.splitlines() if ln.lstrip().startswith("guide")]
    assert "  " not in line.strip().split("#")[0].strip()  # one space between words


def test_fmt_keeps_the_clause_as_written():
    assert "  guide rollin continue 0.5 + prior  # a comment\n" in format_source(
        BODY % "guide   rollin continue 0.5+prior   # a comment")
    assert GUIDED.read_text() == format_source(GUIDED.read_text())


def test_the_order_written_does_not_change_the_spec():
    a = check_source(BODY % "guide rollin + prior beta 2").guide
    b = check_source(BODY % "guide prior beta 2 + rollin").guide
    assert a == b and a.kinds == ("prior", "rollin")


def test_one_run_reports_every_guide_error():
    text = BODY % "guide prio + rollin share 2 shar 1 + off\n  guide hinge"
    with pytest.raises(ShireError) as info:
        check_source(text, "f.intuit")
    got = [(d.span.line, d.span.column, d.message) for d in info.value.errors]
    assert got == [
        (6, 9, "unknown guide mechanism 'prio'"),
        (6, 29, "guide rollin share 2 is out of range"),
        (6, 31, "guide rollin has no setting 'shar'"),
        (6, 40, "'guide off' cannot be combined with other mechanisms"),
        (7, 3, "a second guide clause"),
    ]
    assert info.value.errors[0].did_you_mean == ("prior",)


# ---------------------------------------------------------------- the text on its own


@pytest.mark.parametrize(("text", "canonical"), [
    ("prior", "prior beta 1 floor 0.1"),
    ("prior beta 1.0 floor 0.1", "prior beta 1 floor 0.1"),
    ("rollin + prior beta 2", "prior beta 2 floor 0.1 + rollin share 0.3 continue 0.97"),
    ("shaping rise 2e5 lambda .5", "shaping lambda 0.5 rise 200000"),
    ("hinge + rollin continue 0", "hinge + rollin share 0.3 continue 0"),
    ("prior beta 1e-05", "prior beta 1e-05 floor 0.1"),
    ("off", "off"),
    ("  hinge  ", "hinge"),
])
def test_parse_guide_text_and_format_guide(text, canonical):
    spec = parse_guide_text(text)
    assert format_guide(spec) == canonical
    assert parse_guide_text(canonical) == spec


def test_the_text_and_the_clause_give_the_same_spec():
    text = "prior beta 2 floor 0.05 + rollin share 0.3"
    assert parse_guide_text(text) == check_file(GUIDED).guide


@pytest.mark.parametrize(("text", "column", "message", "hint"), [
    ("prio", 1, "unknown guide mechanism 'prio'", "did you mean 'prior'?"),
    ("rolin share 0.3", 1, "unknown guide mechanism 'rolin'", "'hinge', 'prior', 'rollin'"),
    ("prior beta 2 + hinge margin 1", 22, "guide hinge has no setting 'margin'",
     "hinge takes no settings"),
    ("shaping lamda 0.5", 9, "guide shaping has no setting 'lamda'", "did you mean 'lambda'?"),
    ("prior floor 0", 13, "guide prior floor 0 is out of range", "0 < floor <= 1"),
    ("prior beta -2", 12, "guide prior beta -2 is out of range", "beta > 0"),
    ("shaping rise 10.5", 14, "guide shaping rise 10.5 is out of range", "a whole number"),
    ("rollin share 1", 14, "guide rollin share 1 is out of range", "0 <= share < 1"),
    ("rollin + prior + rollin", 18, "guide mechanism 'rollin' is given twice", None),
    ("prior beta 1 beta 2", 14, "guide prior beta is given twice", None),
    ("hinge + off", 9, "'guide off' cannot be combined with other mechanisms", "drop 'off'"),
    ("prior beta=2", 11, "unexpected '='; expected '-' or a number", "`beta 2`"),
    ("prior beta", 11, "unexpected end of file; expected '-' or a number", None),
    ("prior +", 8, "unexpected end of file; expected a name", None),
    ("prior beta 2 3", 14, "unexpected '3'", None),
    ("prior beta pi", 12, "unexpected 'pi'", None),
    ("", 1, "no guidance mechanism", "hinge, prior, rollin, shaping, off"),
    ("   ", 1, "no guidance mechanism", None),
])
def test_parse_guide_text_errors_name_the_column(text, column, message, hint):
    with pytest.raises(ShireError) as info:
        parse_guide_text(text, "--set guide")
    first = info.value.errors[0]
    assert (first.span.line, first.span.column) == (1, column)
    assert first.message.startswith(message)
    if hint is not None:
        assert hint in first.hint
    rendered = info.value.render()
    assert rendered.startswith(f"--set guide:1:{column}: error: {first.message}")
    assert "^" in rendered or not text  # the caret under the text (an empty one has no line)


def _spec_texts():
    """Random valid guide texts: a set of mechanisms, some settings written, in any order."""
    values = {s.name: (st.integers(int(s.low), 1).map(float) if s.switch else
                       st.integers(1, 10**7).map(float) if s.integer else st.floats(
        s.low, min(s.high, 1e6), allow_nan=False).filter(s.admits)) for ks in GUIDE_KINDS.values()
        for s in ks}

    @st.composite
    def texts(draw) -> str:
        kinds = draw(st.lists(st.sampled_from([k for k in GUIDE_KINDS if k != "off"]),
                              min_size=1, unique=True))
        terms = []
        for kind in kinds:
            names = draw(st.lists(st.sampled_from([s.name for s in GUIDE_KINDS[kind]] or ["-"]),
                                  unique=True).map(lambda n: [x for x in n if x != "-"]))
            terms.append(" ".join([kind, *(f"{n} {draw(values[n])!r}" for n in names)]))
        return " + ".join(terms)

    return texts()


@settings(max_examples=examples(200), deadline=None)
@given(_spec_texts())
def test_format_guide_is_the_inverse_of_parse_guide_text(text):
    spec = parse_guide_text(text)
    canonical = format_guide(spec)
    assert parse_guide_text(canonical) == spec
    assert format_guide(parse_guide_text(canonical)) == canonical
    # every setting is there, at its value
    assert re.fullmatch(r"[a-z]+( [a-z]+ \S+)*( \+ [a-z]+( [a-z]+ \S+)*)*", canonical)
    assert all(len(p.settings) == len(GUIDE_KINDS[p.kind]) for p in spec.parts)


# ---------------------------------------------------------------- shire inspect


def test_inspect_shows_the_guide_clause(capsys):
    assert main(["inspect", str(GUIDED)]) == 0
    out = capsys.readouterr().out
    assert "\nguide: prior beta 2 floor 0.05 + rollin share 0.3 continue 0.97\n" in out
    assert main(["inspect", str(CARTPOLE)]) == 0
    assert "\nguide: (default)\n" in capsys.readouterr().out
