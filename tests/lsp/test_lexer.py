"""The Pygments lexer, the TextMate grammar and inspect's colours agree with the language."""

from __future__ import annotations

import json
import re
import tomllib
from importlib.metadata import entry_points
from pathlib import Path

import pytest

pygments = pytest.importorskip("pygments")
from pygments.token import Comment, Error, Keyword, Name, Number, String  # noqa: E402

from shire_dsl.cli import main  # noqa: E402
from shire_dsl.lsp import words  # noqa: E402
from shire_dsl.lsp.lexer import IntuitLexer  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "intuitions").glob("*.intuit"))
GOOD = sorted([*(ROOT / "tests" / "lang" / "data").glob("*.intuit"),
               *(ROOT / "tests" / "compiler" / "nets").glob("*.intuit"),
               *(ROOT / "benchmarks" / "controls").glob("*.intuit")])
VSCODE = ROOT / "editors" / "vscode"


@pytest.mark.parametrize("path", SHIPPED + GOOD, ids=lambda p: p.name)
def test_every_token_of_a_valid_file_is_lexed(path):
    text = path.read_text(encoding="utf-8")
    tokens = list(IntuitLexer().get_tokens(text))
    assert [v for t, v in tokens if t is Error] == []
    assert "".join(v for _, v in tokens) == text if text.endswith("\n") else text + "\n"


def test_the_kinds_of_token():
    src = 'state lean {a, b} = threshold(abs(theta) - pi, 1e-3)  # why\ndescription "x"\n'
    kinds = {v: t for t, v in IntuitLexer().get_tokens(src) if v.strip()}
    assert kinds["state"] is Keyword.Declaration and kinds["lean"] is Name.Class
    assert kinds["threshold"] is Keyword and kinds["abs"] is Name.Builtin
    assert kinds["pi"] is Name.Constant and kinds["theta"] is Name
    assert kinds["1e-3"] in Number and kinds["# why"] in Comment and kinds['"x"'] in String


def test_characters_outside_the_language_are_errors():
    errors = [v for t, v in IntuitLexer().get_tokens("let x = y @ 2; 'z'") if t is Error]
    assert errors == ["@", ";", "'", "'"]


def test_keywords_are_the_grammar_s_words():
    assert {"intuition", "state", "threshold", "hinge", "until_reward", "otherwise"} <= words.keywords()
    assert "obs" not in words.keywords()


def test_the_guide_clause_s_words_are_keywords_and_floor_stays_a_function():
    from shire_dsl.lang.model import GUIDE_KINDS

    assert {"guide", *GUIDE_KINDS, "beta", "floor", "share", "continue", "lambda", "rise"} <= (
        words.keywords())
    src = "let f = floor(x)\nguide prior beta 2 floor 0.1 + rollin share 0.3\n"
    tokens = [(t, v) for t, v in IntuitLexer().get_tokens(src) if v.strip()]
    assert tokens[3] == (Name.Builtin, "floor")
    assert [v for t, v in tokens[7:] if t is Keyword] == [
        "guide", "prior", "beta", "floor", "rollin", "share"]


def test_the_entry_point_names_the_lexer():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert pyproject["project"]["entry-points"]["pygments.lexers"] == {
        "intuit": "shire_dsl.lsp.lexer:IntuitLexer"}
    installed = [e for e in entry_points(group="pygments.lexers") if e.name == "intuit"]
    if not installed:
        pytest.skip("this install predates the entry point (pip install -e . again)")
    from pygments.lexers import get_lexer_by_name, get_lexer_for_filename

    assert isinstance(get_lexer_by_name("intuit"), IntuitLexer)
    assert isinstance(get_lexer_for_filename("cartpole.intuit"), IntuitLexer)


def test_the_vscode_folder_is_an_extension_with_the_language_s_words():
    package = json.loads((VSCODE / "package.json").read_text(encoding="utf-8"))
    (language,) = package["contributes"]["languages"]
    (grammar,) = package["contributes"]["grammars"]
    assert language["extensions"] == [".intuit"] and grammar["language"] == language["id"]
    assert (VSCODE / language["configuration"]).is_file()
    config = json.loads((VSCODE / language["configuration"]).read_text(encoding="utf-8"))
    assert config["comments"]["lineComment"] == "#"
    tm = json.loads((VSCODE / grammar["path"]).read_text(encoding="utf-8"))
    assert tm["scopeName"] == grammar["scopeName"]
    repo = tm["repository"]
    listed = set(re.fullmatch(r"\\b\((.*)\)\\b", repo["keyword"]["match"]).group(1).split("|"))
    declared = {"intuition", "state", "node", "let", "observe"}
    assert listed | declared == set(words.keywords())
    functions, constants = words.builtins()
    alternatives = [set(m.group(1).split("|")) for p in repo["builtin"]["patterns"]
                    if (m := re.search(r"\((.*?)\)", p["match"]))]
    assert set(functions) in alternatives and set(constants) in alternatives


def test_tmlanguage_number_pattern_matches_the_grammar_s_numbers():
    tm = json.loads((VSCODE / "syntaxes" / "intuit.tmLanguage.json").read_text(encoding="utf-8"))
    number = re.compile(tm["repository"]["number"]["match"])
    for text in ("0", "0.8", ".5", "1e-3", "2.5E+4"):
        assert number.fullmatch(text), text


def test_inspect_colours_a_terminal_only(monkeypatch, capsys):
    path = str(ROOT / "intuitions" / "cartpole.intuit")
    monkeypatch.delenv("NO_COLOR", raising=False)
    monkeypatch.setenv("TERM", "xterm")
    assert main(["inspect", path]) == 0
    plain = capsys.readouterr().out
    assert "\x1b[" not in plain  # captured output is no terminal
    monkeypatch.setattr("sys.stdout.isatty", lambda: True, raising=False)
    assert main(["inspect", path, "--kernel"]) == 0
    coloured = capsys.readouterr().out
    assert "\x1b[" in coloured
    assert re.sub(r"\x1b\[[0-9;]*m", "", coloured).strip() == _kernel(path).strip()
    monkeypatch.setenv("NO_COLOR", "1")
    assert main(["inspect", path]) == 0
    assert capsys.readouterr().out == plain


def _kernel(path: str) -> str:
    from shire_dsl.guide import load

    return load(path).kernel_source


def test_the_docs_intuit_blocks_lex_without_errors():
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    fence = re.compile(r"```intuit\n(.*?)```", re.S)
    blocks = [b for p in docs for b in fence.findall(p.read_text(encoding="utf-8"))]
    assert blocks
    for block in blocks:
        assert [v for t, v in IntuitLexer().get_tokens(block) if t is Error] == [], block
