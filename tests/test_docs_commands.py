"""Every ``shire ...`` command the docs show names a real command and only flags that command
has, spelt as they are now: an unknown flag, or a deprecated alias (``--json``,
``--suggest-out``, ...), fails here with the file and line to fix."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from shire_dsl.cli import build_parser
from shire_dsl.cli.vocab import Deprecated

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([*ROOT.glob("docs/**/*.md"), ROOT / "README.md", *ROOT.glob("benchmarks/**/*.md"),
               *ROOT.glob("examples/**/*.md")])
FENCE = re.compile(r"^\s*(```|~~~)")
INLINE = re.compile(r"`(shire [^`]+)`")
PROMPT = re.compile(r"^\s*(?:\$ )?(shire [^#]*)")
INDENTED = re.compile(r"^( {4,})(?:\$ )?(shire [^#]*)")  # a Markdown code block by indentation
NUMBER = re.compile(r"^-[0-9.]")


def commands(path: Path) -> list[tuple[int, str]]:
    """(line, command) of every shire command in ``path``: lines of code blocks that start
    with ``shire`` (or ``$ shire``, continued over trailing backslashes, or in an indented
    block over more deeply indented lines), and inline code."""
    found, block, pending, indent = [], False, None, None
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if FENCE.match(line):
            block = not block
            continue
        if indent is not None:
            if line.startswith(" " * (indent + 1)) and not line.strip().startswith("shire"):
                found[-1] = (found[-1][0], found[-1][1] + " " + line.strip())
                continue
            indent = None
        if not block and (m := INDENTED.match(line)):
            found.append((n, m.group(2).rstrip()))
            indent = len(m.group(1))
            continue
        if pending is not None:
            pending = (pending[0], pending[1] + " " + line.strip().removesuffix("\\"))
            if not line.rstrip().endswith("\\"):
                found.append(pending)
                pending = None
            continue
        if block and (m := PROMPT.match(line)):
            text = m.group(1).rstrip()
            if text.endswith("\\"):
                pending = (n, text.removesuffix("\\"))
            else:
                found.append((n, text))
        elif not block:
            found += [(n, m.group(1)) for m in INLINE.finditer(line)]
    # each command of `a && b`, `a | b` or `a; b`; an error message ("shire fit: error") is no command
    out = []
    for n, text in found:
        for part in re.split(r"&&|\|\||;|\s\|\s", text):
            part = part.strip()
            if part.startswith("shire ") and not re.match(r"shire [a-z-]+:", part):
                out.append((n, part))
    return out


CASES = [(p, n, c) for p in DOCS for n, c in commands(p)]


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


SUBCOMMANDS = _subcommands()


def _tokens(command: str) -> list[str]:
    try:
        return shlex.split(command)
    except ValueError:  # an unclosed quote in an excerpt: read it word by word
        return command.split()


def problems(command: str) -> list[str]:
    """What is wrong with one documented command (nothing: [])."""
    words = _tokens(command)[1:]
    if not words or words[0].startswith("-"):
        return []  # `shire --version`, `shire --help`
    name = words[0]
    if name not in SUBCOMMANDS:
        return [f"no command {name!r}"] if name.isidentifier() and not name.isupper() else []
    actions = {s: a for a in SUBCOMMANDS[name]._actions for s in a.option_strings}
    out = []
    for word in words[1:]:
        flag = word.strip("[]").split("=", 1)[0]  # a synopsis writes [--flag X]
        if not flag.startswith("-") or NUMBER.match(flag) or flag in ("-", "--", "..."):
            continue
        action = actions.get(flag)
        if action is None:
            out.append(f"shire {name} has no flag {flag}")
        elif isinstance(action, Deprecated):
            out.append(f"shire {name} {flag} is deprecated: write {action.new}")
    return out


def test_the_docs_show_commands():
    assert len(CASES) > 100
    assert {c.split()[1] for _, _, c in CASES} >= set(SUBCOMMANDS)


def test_the_check_catches_what_it_is_for():
    assert problems("shire explain RUN --suggest-out x.intuit") == [
        "shire explain --suggest-out is deprecated: write -o/--out"]
    assert problems("shire rollout cartpole --json") == [
        "shire rollout --json is deprecated: write --format json"]
    assert problems("shire fit f.intuit --npz d.npz --bogus") == ["shire fit has no flag --bogus"]
    assert problems("shire frobnicate x") == ["no command 'frobnicate'"]
    assert problems("shire inspect cartpole --obs=-0.1,0,0,0 --env-kwargs a=1") == []


@pytest.mark.parametrize(("path", "line", "command"), CASES,
                         ids=[f"{p.relative_to(ROOT)}:{n}" for p, n, _ in CASES])
def test_every_documented_command_parses(path, line, command):
    assert not problems(command), f"{path.relative_to(ROOT)}:{line}: {command}"
