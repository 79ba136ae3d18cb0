from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from shire_dsl.cli import main
from shire_dsl.lang import format_source, parse
from tests.lang.strategies import programs
from tests.profiles import examples

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "intuitions").glob("*.intuit"))
BAD = Path(__file__).parent / "bad"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_files_are_canonical(path: Path):
    text = path.read_text()
    assert format_source(text) == text


@settings(max_examples=examples(400), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(programs())
def test_format_round_trip(text: str):
    tree = parse(text)
    formatted = format_source(text)
    assert parse(formatted) == tree
    assert format_source(formatted) == formatted  # idempotent


def test_comments_survive_formatting():
    text = """# top
intuition c for "CartPole-v1" {
    observe theta = obs[2]   # the pole angle
  # the lean
  state lean {left, right} = threshold(theta,0.0)
  node push {left,right} given lean {
      left: 0.8,0.2 # mostly left
    # before right
    right: 0.2, 0.8
  }
  actions discrete { 0: push=left  1: push=right }
  # trailing
}
"""
    out = format_source(text)
    for c in ["# top", "# the pole angle", "# the lean", "# mostly left", "# before right",
              "# trailing"]:
        assert c in out
    assert "  observe theta = obs[2]  # the pole angle\n" in out
    assert "    left: 0.8, 0.2  # mostly left\n" in out
    assert "    1: push=right\n" in out
    assert parse(out) == parse(text)


def test_minimal_parentheses():
    text = 'intuition c for "CartPole-v1" { let a = ((1 + 2)) * (3 - (4 - 5)) / -(x) + (not (a < b)) }'
    out = format_source(text)
    assert "let a = (1 + 2) * (3 - (4 - 5)) / -x + (not a < b)" in out


def test_fmt_write_is_atomic_and_keeps_file_on_error(tmp_path: Path):
    good = tmp_path / "good.intuit"
    good.write_text('intuition c for "CartPole-v1" {   observe theta=obs[2] }\n')
    assert main(["fmt", "--write", str(good)]) == 0
    assert good.read_text() == 'intuition c for "CartPole-v1" {\n  observe theta = obs[2]\n}\n'
    assert main(["fmt", "--check", str(good)]) == 0
    broken = tmp_path / "broken.intuit"
    original = 'intuition c for "CartPole-v1" { observe theta = obs[2\n'
    broken.write_text(original)
    assert main(["fmt", "--write", str(broken)]) == 1
    assert broken.read_text() == original
    assert sorted(os.listdir(tmp_path)) == ["broken.intuit", "good.intuit"]  # no temp files left


def test_fmt_check_flags_non_canonical(tmp_path: Path, capsys):
    f = tmp_path / "x.intuit"
    f.write_text('intuition c for "CartPole-v1" { observe theta=obs[2] }')
    assert main(["fmt", "--check", str(f)]) == 1
    assert "not in canonical form" in capsys.readouterr().out


def test_fmt_prints_to_stdout():
    proc = subprocess.run([sys.executable, "-m", "shire_dsl", "fmt", str(SHIPPED[0])],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout == SHIPPED[0].read_text()


def test_comments_come_from_the_lexer():
    from shire_dsl.lang import format as fmt
    from shire_dsl.lang.parser import Comment, parse_with_comments

    text = ('intuition s for "CartPole-v1" {  # head\n'
            '  description "a # is text in a string"\n'
            '  observe x = obs[0]\t# tab before\n'
            '  # own line\n'
            '}\n')
    tree, comments = parse_with_comments(text)
    assert tree == parse(text)
    assert comments == (Comment(1, 34, "# head"), Comment(3, 22, "# tab before"),
                        Comment(4, 3, "# own line"))
    assert not hasattr(fmt, "_comments")  # no second scanner of the text
    assert format_source(text).splitlines()[-2:] == ["  # own line", "}"]
