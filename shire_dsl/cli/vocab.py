"""The words every ``shire`` command shares, defined once (docs/cli.md lists them):

- ``-o/--out``: where a command writes (a file or a directory);
- ``--format text|json``: machine-readable output is ``--format json``;
- ``-q/--quiet``: no progress, notes or warnings; errors and results only;
- an intuition is a path, a shipped name (``cartpole``) or ``default``;
- ``--help`` shows every default.

Old spellings stay for one release as hidden aliases that warn on stderr.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds "(default: X)" where the help does not already say its default; leaves out the
    unset ones (None, False, []), whose help says what happens instead."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "default" in text or default in (None, False, argparse.SUPPRESS) or default == []:
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            shown = " ".join(map(str, default)) if isinstance(default, list) else default
            return f"{text} (default: {shown})".strip()
        return text


class Deprecated(argparse.Action):
    """An old spelling: warns that ``new`` replaces it, then stores as ``new`` does."""

    def __init__(self, option_strings, dest, new: str, **kwargs: Any) -> None:
        self.new = new
        kwargs.setdefault("help", argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"{parser.prog}: warning: {option_string} is deprecated and will be removed; "
              f"use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)


def alias(parser: argparse.ArgumentParser, old: str, new: str, dest: str, **kwargs: Any) -> None:
    """Keep ``old`` working for one release as a hidden, warning alias of ``new``."""
    parser.add_argument(old, dest=dest, action=Deprecated, new=new, **kwargs)


def add_out(parser: argparse.ArgumentParser, metavar: str, help: str,
            old: tuple[str, ...] = (), **kwargs: Any) -> None:
    """``-o/--out PATH``, every writer's flag (``old`` spellings kept as aliases)."""
    parser.add_argument("-o", "--out", dest="out", metavar=metavar, help=help, **kwargs)
    for spelling in old:
        alias(parser, spelling, "-o/--out", "out", metavar=metavar)


def add_format(parser: argparse.ArgumentParser, json_help: str) -> None:
    """``--format text|json`` (and the old ``--json`` as an alias)."""
    parser.add_argument("--format", choices=("text", "json"), default="text",
                        help=f"text: for people; json: {json_help}")
    alias(parser, "--json", "--format json", "format", nargs=0, const="json")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress, notes or warnings: errors and results only")


def note(args: argparse.Namespace, text: str) -> None:
    """A note on stderr, unless -q."""
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr)
