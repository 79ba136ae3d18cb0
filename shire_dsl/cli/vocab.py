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
import os
import sys
from pathlib import Path
from typing import Any

from shire_dsl.cli.errors import UsageError


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds "(default: X)" where the help does not already say its default; leaves out the
    unset ones (None, False, []), whose help says what happens instead."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        # by identity: 0 == False, and a default of 0 is worth showing
        if "default" in text or default is None or default is False or default is argparse.SUPPRESS \
                or default == []:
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


# The default seed of every command that rolls out a run's policy (ppo.evaluate.default_rollout_seed).
RUN_SEED_DEFAULT = ("(default: the seed of the run's final evaluation, its seed + 500,000, where "
                    "shire eval starts)")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress, notes or warnings: errors and results only")


def note(args: argparse.Namespace, text: str) -> None:
    """A note on stderr, unless -q."""
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr)


def add_force(parser: argparse.ArgumentParser, what: str = "OUT") -> None:
    parser.add_argument("--force", action="store_true", help=f"overwrite {what} if it exists")


def make_folder(path: Path, flag: str) -> None:
    """Create ``path`` (a folder) and its missing parents, or refuse in one line (exit 2)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = next(p for p in (path, *path.parents) if p.exists() and not p.is_dir())
        raise UsageError(f"{flag}: {blocker} is a file, not a folder") from None
    except OSError as exc:
        raise UsageError(f"{flag}: cannot create the folder {path} ({exc.strerror})") from None
    if not os.access(path, os.W_OK):
        raise UsageError(f"{flag}: cannot write in the folder {path}")


def writable(path: str | Path, force: bool, flag: str = "-o") -> Path:
    """Where a command will write the file ``path``, checked before any work: refused in one
    line (exit 2) if it exists and ``force`` is not given, or if it is a folder; its missing
    folders are created (as ``train --out`` and ``compile -o`` do)."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{flag} {path}: is a folder; name a file")
    if path.exists() and not force:
        raise UsageError(f"{flag} {path}: exists (pass --force to overwrite it)")
    make_folder(path.absolute().parent, f"{flag} {path}")
    return path


def backup(path: Path) -> Path:
    """Copy ``path`` to the first free ``NAME.bak``, ``NAME.bak.2``, ... before it is
    overwritten in place; returns the copy."""
    from shire_dsl.io.fsio import write_atomic

    copy, n = path.with_name(path.name + ".bak"), 1
    while copy.exists():
        n += 1
        copy = path.with_name(f"{path.name}.bak.{n}")
    write_atomic(copy, path.read_bytes())
    return copy
