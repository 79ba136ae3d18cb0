"""The ``shire`` command line: one module per command family, imported lazily.

Each command module exposes ``register(subparsers)`` which adds its parsers and sets
``func`` to a callable ``(args) -> int``. Heavy imports (torch, gymnasium) happen inside
those callables so that ``shire --help`` and ``shire check`` start fast.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.vocab import HelpFormatter, check_seeds

# Order is the order shown in ``shire --help``.
COMMAND_MODULES = (
    "shire_dsl.cli.lang_cmds",  # check, fmt
    "shire_dsl.cli.compile_cmds",  # compile, inspect, rollout
    "shire_dsl.cli.train_cmds",  # train
    "shire_dsl.cli.eval_cmds",  # eval
    "shire_dsl.cli.explain_cmds",  # explain
    "shire_dsl.cli.bench_cmds",  # bench
    "shire_dsl.cli.export_cmds",  # export
    "shire_dsl.cli.fit_cmds",  # new, fit
    "shire_dsl.cli.lsp_cmds",  # lsp
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 on usage errors already
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Version(argparse.Action):
    """argparse's version action, reading the version only when it is asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show program's version number and exit"):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from shire_dsl import __version__

        parser._print_message(f"shire-dsl {__version__}\n", sys.stdout)
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="shire",
        description="Write intuition as .intuit text, compile it, and train RL policies with it.",
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    parser.set_defaults(_commands=sub.choices)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for command in sub.choices.values():  # --help shows every default, in every command
        command.formatter_class = HelpFormatter
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # said by the command that got them ("shire fit: error: ..."), not by "shire"
        command = getattr(args, "_commands", {}).get(getattr(args, "command", None), parser)
        command.error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        check_seeds(args)  # one rule for every command's seeds, before any of them runs
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"shire {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `shire check DIR | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the exit's flush cannot fail again
        return 141
    except Exception as exc:
        from shire_dsl.io.fsio import DamagedFile
        from shire_dsl.lang.errors import ShireError

        if isinstance(exc, DamagedFile):  # a file of ours cut short, wherever it was read
            print(f"shire {args.command}: error: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, ShireError):  # bad user input that reached a command unhandled
            print(exc.render(), file=sys.stderr)
            return 1
        if os.environ.get("SHIRE_DEBUG"):
            raise
        print(f"shire {args.command}: internal error: {type(exc).__name__}: {exc}\n"
              "this is a bug in shire-dsl; rerun with SHIRE_DEBUG=1 for the traceback",
              file=sys.stderr)
        return 3


__all__ = ["UsageError", "build_parser", "main"]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
