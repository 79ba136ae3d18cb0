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


def alias(parser: argparse.ArgumentParser | argparse._MutuallyExclusiveGroup, old: str, new: str,
          dest: str, **kwargs: Any) -> None:
    """Keep ``old`` working for one release as a hidden, warning alias of ``new``."""
    parser.add_argument(old, dest=dest, action=Deprecated, new=new, **kwargs)


def add_out(parser: argparse.ArgumentParser, metavar: str, help: str,
            old: tuple[str, ...] = (), required: bool = False, **kwargs: Any) -> None:
    """``-o/--out PATH``, every writer's flag (``old`` spellings kept as aliases). A
    ``required`` one is, with its aliases, a required group: the usage shows ``-o PATH``
    unbracketed, and an old spelling still satisfies it."""
    where = parser.add_mutually_exclusive_group(required=True) if required else parser
    where.add_argument("-o", "--out", dest="out", metavar=metavar, help=help, **kwargs)
    for spelling in old:
        alias(where, spelling, "-o/--out", "out", metavar=metavar)


def add_format(parser: argparse.ArgumentParser, json_help: str) -> None:
    """``--format text|json`` (and the old ``--json`` as an alias)."""
    parser.add_argument("--format", choices=("text", "json"), default="text",
                        help=f"text: for people; json: {json_help}")
    alias(parser, "--json", "--format json", "format", nargs=0, const="json")


# The default seed of every command that rolls out a run's policy (ppo.evaluate.default_rollout_seed).
RUN_SEED_DEFAULT = ("(default: the seed of the run's final evaluation, its seed + 500,000, where "
                    "shire eval starts)")


def add_wandb(parser: argparse.ArgumentParser, grid: bool = False) -> None:
    """``--wandb``, ``--wandb-project`` (and for one run, ``--wandb-group``): W&B tracking."""
    each = ("each grid run to Weights & Biases, one W&B run each, grouped by row (a vanilla "
            "run that rows share: by the first)" if grid else "the run to Weights & Biases")
    parser.add_argument("--wandb", action="store_true",
                        help=f"also log {each}: the scalars --tensorboard writes, the config, the "
                             "intuition's text and the result (needs pip install "
                             "'shire-dsl[wandb]'; WANDB_MODE=offline logs to disk only)")
    parser.add_argument("--wandb-project", metavar="P", default="shire-dsl",
                        help="the W&B project, with --wandb")
    if not grid:
        parser.add_argument("--wandb-group", metavar="G",
                            help="the W&B group, with --wandb (shire bench: the row)")


def wandb_flags(args: argparse.Namespace) -> None:
    """Refuse --wandb-project/--wandb-group without --wandb, and --wandb without the package,
    before any work."""
    import importlib.util

    if not args.wandb:
        given = [f for f, v in (("--wandb-project", args.wandb_project != "shire-dsl"),
                                ("--wandb-group", getattr(args, "wandb_group", None))) if v]
        if given:
            raise UsageError(f"{given[0]} names where W&B logs; it needs --wandb")
        return
    if importlib.util.find_spec("wandb") is None:
        raise UsageError("--wandb: the wandb package is not installed "
                         "(pip install 'shire-dsl[wandb]')")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress, notes or warnings: errors and results only")


def note(args: argparse.Namespace, text: str) -> None:
    """A note on stderr, unless -q."""
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr)


def add_force(parser: argparse.ArgumentParser, what: str = "OUT") -> None:
    parser.add_argument("--force", action="store_true", help=f"overwrite {what} if it exists")


# A seed is what the run config takes (PPOConfig.seed: 0 <= seed < 2**31), in every command.
SEED_MAX = 2**31 - 1
# Every flag that takes a seed (by its dest), checked by one rule before any command runs.
SEED_FLAGS = {"seed": "--seed", "seed_list": "--seed-list"}


def check_seeds(args: argparse.Namespace) -> None:
    """Refuse a seed outside 0..SEED_MAX in one line (exit 2), whichever command took it."""
    for dest, flag in SEED_FLAGS.items():
        value = getattr(args, dest, None)
        for seed in value if isinstance(value, list) else [] if value is None else [value]:
            if not 0 <= seed <= SEED_MAX:
                raise UsageError(f"{flag} {seed}: a seed is an integer from 0 to {SEED_MAX} "
                                 f"(2**31 - 1)")


def out_folder(path: str | Path, flag: str) -> Path:
    """A folder a command will make (or write into), checked before any work and without
    making it: refused in one line (exit 2) if it or a folder above it is a file, or if the
    nearest existing folder cannot be written in."""
    path = Path(path)
    for where in (path, *path.absolute().parents):
        if not where.exists():
            continue
        if not where.is_dir():
            said = "" if where == path else f" {where}"
            raise UsageError(f"{flag} {path}:{said} is a file, not a folder; name a folder")
        if not os.access(where, os.W_OK | os.X_OK):
            raise UsageError(f"{flag} {path}: cannot write in the folder {where}")
        break
    return path


def figure_path(path: str | Path, force: bool, flag: str) -> Path:
    """Where a command will save a figure: :func:`writable`, and a format matplotlib writes
    (by the suffix; none is a PNG), checked before the work that draws it."""
    from matplotlib.backend_bases import FigureCanvasBase  # what this matplotlib writes

    path = Path(path)
    suffix = path.suffix.lstrip(".").lower()
    formats = sorted(FigureCanvasBase.get_supported_filetypes())
    if suffix and suffix not in formats:
        raise UsageError(f"{flag} {path}: matplotlib cannot write .{suffix} files; name a .png, "
                         f".pdf or .svg file (or one of .{', .'.join(formats)})")
    return writable(path, force, flag)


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
