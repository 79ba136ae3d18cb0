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


def commands(path: Path, inline: bool = True) -> list[tuple[int, str]]:
    """(line, command) of every shire command in ``path``: lines of code blocks that start
    with ``shire`` (or ``$ shire``, continued over trailing backslashes, or in an indented
    block over more deeply indented lines), and inline code (unless not ``inline``)."""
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
        elif not block and inline:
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


# -- the cheap ones, run as written -------------------------------------------------------------
# What README.md and docs/ show, run: a page's code blocks (what a reader copies) in order, as
# one session in a scratch folder that sees the checkout's intuitions/, examples/ and
# benchmarks/ (so `shire new -o acrobot.intuit` makes the file the next `shire check` reads),
# and inline `check`, `fmt`, `inspect` and `rollout` commands that name files, from the
# checkout. Only what trains nothing runs: train and bench plan (--print-config, --dry-run),
# rollout plays one short episode per policy, and only new and compile write (into the
# scratch folder). A command with a placeholder (FILE, RUN, <env>, ...) or a path that is not
# there is not run.
MANUAL = sorted([ROOT / "README.md", *ROOT.glob("docs/**/*.md")])
CHEAP = {"check", "fmt", "inspect", "new", "rollout", "train", "bench", "compile"}
INLINE_CHEAP = {"check", "fmt", "inspect", "rollout"}
PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_=:]*$|[<>\[\]]|\.\.\.|^\S*\|\S*$|ENV:|KEY=")
WRITES = {"-w", "--write", "--resume", "--record", "--pack", "--output"}
FILE_VALUE = re.compile(r"/|\.(intuit|yml|yaml|toml|npz)$")
SHARED = ("intuitions", "examples", "benchmarks", "shire_dsl")


def _exists(word: str, where: Path) -> bool:
    from shire_dsl import registry

    if (where / word).exists():
        return True
    try:
        registry.resolve_intuition(word)
    except LookupError:
        return False
    return True


def cheap_argv(command: str, where: Path = ROOT, inline: bool = False) -> list[str] | None:
    """The argv a documented command runs with in the folder ``where``, None where it is
    not run (see above)."""
    words = _tokens(command)[1:]
    if not words or words[0] not in (INLINE_CHEAP if inline else CHEAP):
        return None
    name, rest = words[0], words[1:]
    if any(PLACEHOLDER.search(w) for w in rest) or WRITES & {w.split("=")[0] for w in rest}:
        return None
    actions = {s: a for a in SUBCOMMANDS[name]._actions for s in a.option_strings}
    positional, i = 0, 0
    while i < len(rest):  # every positional, and every value that names a file, must be there
        word = rest[i]
        action = actions.get(word.split("=")[0])
        if action is not None:
            value = word.split("=", 1)[1] if "=" in word else (
                rest[i + 1] if action.nargs != 0 and i + 1 < len(rest) else "")
            if action.dest == "out" and name in ("new", "compile"):
                if Path(value).is_absolute() or ".." in Path(value).parts or inline:
                    return None  # they write only into the scratch folder
            elif action.dest != "out" and FILE_VALUE.search(value) and not _exists(value, where):
                return None
            i += 1 if "=" in word or action.nargs == 0 else 2
            continue
        if word.startswith("-") or not _exists(word, where):
            return None
        positional += 1
        i += 1
    if inline and not positional:
        return None
    if name == "train":
        return [name, *rest, "--print-config"]
    if name == "bench":
        return [name, *rest, "--dry-run"]
    if name == "rollout":
        return [name, *rest, "--episodes", "1", "--max-steps", "50"]
    return [name, *rest]


def _parses(argv: list[str]) -> bool:
    import contextlib
    import io

    with contextlib.redirect_stderr(io.StringIO()):
        try:
            _, extra = build_parser().parse_known_args(argv)
        except SystemExit:
            return False
    return not extra


INLINE_RUNS = sorted({(p, n, tuple(a)) for p in MANUAL for n, c in commands(p)
                      if (n, c) not in commands(p, inline=False)
                      and (a := cheap_argv(c, inline=True)) is not None and _parses(a)},
                     key=lambda case: (str(case[0]), case[1]))
SESSIONS = [p for p in MANUAL if commands(p, inline=False)]


def test_the_cheap_check_picks_what_it_can_run():
    assert cheap_argv("shire check intuitions/cartpole_angvel.intuit") == [
        "check", "intuitions/cartpole_angvel.intuit"]
    assert cheap_argv("shire inspect FILE") is None  # a placeholder
    assert cheap_argv("shire check acrobot.intuit") is None  # not made yet
    assert cheap_argv("shire new --env Acrobot-v1 -o acrobot.intuit") is not None  # the scratch folder
    assert cheap_argv("shire fmt --write intuitions/cartpole.intuit") is None  # writes the checkout
    assert cheap_argv("shire train --hyperparams my.yml --env CartPole-v1") is None  # no such file
    assert cheap_argv("shire train --env CartPole-v1")[-1] == "--print-config"
    assert len(INLINE_RUNS) >= 3 and len(SESSIONS) >= 3


def _run(argv: list[str]) -> tuple[int, str]:
    import contextlib
    import io

    from shire_dsl.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(list(argv))
    return code, err.getvalue()


@pytest.mark.parametrize("path", SESSIONS, ids=[str(p.relative_to(ROOT)) for p in SESSIONS])
def test_every_cheap_command_of_a_page_runs_as_written(path, tmp_path, monkeypatch):
    for name in SHARED:
        (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    ran = []
    for line, command in commands(path, inline=False):
        argv = cheap_argv(command, tmp_path)
        if argv is None or not _parses(argv):
            continue
        code, err = _run(argv)
        assert code == 0, f"{path.relative_to(ROOT)}:{line}: shire {' '.join(argv)}: exit {code}\n{err}"
        ran.append(argv[0])
    if path.name == "walkthrough.md":  # the page a new user follows first
        assert ran[:4] == ["new", "check", "rollout", "inspect"]


@pytest.mark.parametrize(("path", "line", "argv"), INLINE_RUNS,
                         ids=[f"{p.relative_to(ROOT)}:{n}:{a[0]}" for p, n, a in INLINE_RUNS])
def test_every_cheap_inline_command_runs(path, line, argv, monkeypatch):
    monkeypatch.chdir(ROOT)
    code, err = _run(list(argv))
    assert code == 0, f"{path.relative_to(ROOT)}:{line}: shire {' '.join(argv)}: exit {code}\n{err}"


def test_docs_cli_md_is_what_the_parsers_print():
    from shire_dsl.cli import clidoc

    text = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert clidoc.update(text) == text, "docs/cli.md is out of date: python -m shire_dsl.cli.clidoc"


DOC_PATH = re.compile(r"^(?!/)[\w.-]+(?:/[\w.-]+)+\.(?:intuit|yml|yaml|toml|npz|json|py)$")


def missing_files(path: Path) -> list[str]:
    """The checkout files the commands of ``path`` name (``dir/name.ext``) that are not there
    and that no earlier command of the page writes (its -o/--out)."""
    made, out = set(), []
    for line, command in commands(path):
        words = _tokens(command)
        for i, word in enumerate(words):
            value = word.split("=", 1)[-1]
            if words[i - 1] in ("-o", "--out") or word.startswith(("-o=", "--out=")):
                made.add(value)
            elif DOC_PATH.match(value) and not (ROOT / value).exists() and not any(
                    value == m or value.startswith(m.rstrip("/") + "/") for m in made):
                out.append(f"{path.relative_to(ROOT)}:{line}: {value}")
    return out


def test_the_files_documented_commands_name_are_in_the_checkout():
    assert missing_files(ROOT / "docs" / "configuration.md") == []
    assert not [m for p in MANUAL for m in missing_files(p)]
