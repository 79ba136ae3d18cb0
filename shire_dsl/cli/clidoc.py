"""docs/cli.md's command sections, generated from the parsers that ``--help`` prints.

Each ``### `shire NAME``` section of docs/cli.md opens with the command's one-line help and
a table of its arguments (the flags, their metavars, their help with the defaults ``--help``
adds); what follows the table is written by hand and kept. ``python -m shire_dsl.cli.clidoc``
rewrites the generated parts in place; ``--check`` exits 1 where they differ from the
parsers (tests/test_docs_commands.py asserts that they do not).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from shire_dsl.cli.vocab import HelpFormatter

HEADER = "| flag | meaning |\n|---|---|\n"


def _commands() -> dict[str, argparse.ArgumentParser]:
    from shire_dsl.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _summaries() -> dict[str, str]:
    from shire_dsl.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a.help for a in sub._choices_actions}


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def table(parser: argparse.ArgumentParser) -> str:
    """The Markdown table of ``parser``'s arguments, as docs/cli.md shows them."""
    formatter = HelpFormatter(parser.prog)
    lines = []
    for action in parser._actions:
        if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
            continue
        if action.option_strings:
            name = ", ".join(f"`{s}`" for s in action.option_strings)
            if action.nargs != 0 and action.metavar:
                name += f" {_cell(str(action.metavar))}"
        else:
            name = f"`{_cell(str(action.metavar or action.dest))}`"
        lines.append(f"| {name} | {_cell(formatter._expand_help(action))} |")
    return HEADER + "\n".join(lines) + "\n"


def section(name: str, parser: argparse.ArgumentParser, summary: str) -> str:
    """The generated head of a command's section: its one-line help, then its table."""
    return f"### `shire {name}`\n\n{summary}.\n\n{table(parser)}"


_SECTION = re.compile(r"^### `shire (?P<name>[a-z-]+)`\n\n[^\n]*\n\n(?:\|[^\n]*\n)+", re.M)


def update(text: str) -> str:
    """docs/cli.md's text with every command's generated head rewritten from its parser; a
    command missing from the page is added at the end."""
    commands, summaries = _commands(), _summaries()
    seen = set()

    def rewrite(m: re.Match) -> str:
        name = m.group("name")
        if name not in commands:
            return m.group(0)
        seen.add(name)
        return section(name, commands[name], summaries[name])

    out = _SECTION.sub(rewrite, text)
    for name, parser in commands.items():
        if name not in seen:
            out = out.rstrip("\n") + "\n\n" + section(name, parser, summaries[name])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m shire_dsl.cli.clidoc", description=__doc__)
    parser.add_argument("path", nargs="?", default="docs/cli.md", help="the page (default: docs/cli.md)")
    parser.add_argument("--check", action="store_true", help="exit 1 if the page is out of date")
    args = parser.parse_args(argv)
    path = Path(args.path)
    text = path.read_text(encoding="utf-8")
    new = update(text)
    if args.check:
        if new != text:
            print(f"{path}: out of date with the parsers; run python -m shire_dsl.cli.clidoc",
                  file=sys.stderr)
            return 1
        return 0
    if new != text:
        from shire_dsl.io.fsio import write_atomic

        write_atomic(path, new)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
