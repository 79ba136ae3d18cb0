"""``shire check`` and ``shire fmt``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.vocab import add_quiet, note
from shire_dsl.io.fsio import write_atomic  # beside the target, fsynced, renamed over it


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="check .intuit files and print a summary of each",
                       description="Parse and check .intuit files (directories are searched "
                                   "for *.intuit). Exit 0 if all are valid, 1 on errors.")
    p.add_argument("paths", nargs="+", metavar="FILE|DIR|NAME", help=INTUITION_PATHS)
    add_quiet(p)
    p.add_argument("--no-warnings", action="store_true", help="do not print warnings")
    p.add_argument("--format", choices=("text", "json"), default="text",
                   help="text: diagnostics on stderr, a summary per file on stdout; json: one "
                        "JSON list of every diagnostic on stdout (for editors and CI)")
    env_kwargs.add_flag(p, "the file is checked against the spaces of the env these make")
    p.set_defaults(func=run_check)

    f = sub.add_parser("fmt", help="print the canonical form of an .intuit file",
                       description="Print the canonical form; --write rewrites the file in place "
                                   "(atomically), --check exits 1 if it is not canonical.")
    f.add_argument("paths", nargs="+", metavar="FILE|DIR|NAME", help=INTUITION_PATHS)
    add_quiet(f)
    mode = f.add_mutually_exclusive_group()
    mode.add_argument("-w", "--write", action="store_true", help="rewrite the files in place")
    mode.add_argument("--check", action="store_true",
                      help="list files that are not in canonical form; exit 1 if any")
    f.set_defaults(func=run_fmt)


INTUITION_PATHS = (".intuit files, directories (searched for *.intuit) or shipped intuitions by "
                   "name, e.g. cartpole")


def expand_paths(paths: list[str]) -> list[Path]:
    """Files as given, directories expanded to their *.intuit files (sorted), and shipped
    intuitions by name (``cartpole``, ``cartpole.intuit``)."""
    from shire_dsl import registry

    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = sorted(p.rglob("*.intuit"))
            if not found:
                raise UsageError(f"{raw}: no .intuit files in this directory")
            out += found
        elif p.exists():
            out.append(p)
        else:
            try:
                out.append(registry.resolve_intuition(raw))
            except LookupError as exc:
                raise UsageError(str(exc).replace("no such file", "no such file or directory",
                                                  1)) from None
    return out


def summary(checked) -> str:
    hidden = sum(1 for n in checked.nodes if n.role == "hidden")
    return (f"{checked.file}: ok: intuition {checked.name} for {checked.env.env_id}: "
            f"{len(checked.nodes) + len(checked.states)} nodes "
            f"({len(checked.states)} abstract states, {hidden} hidden, "
            f"{len(checked.action_nodes)} action), "
            f"{checked.n_evidence} evidence combinations, "
            f"{checked.n_configs} action configurations")


def run_check(args: argparse.Namespace) -> int:
    import json

    from shire_dsl.lang import ShireError, check_file

    kwargs = env_kwargs.parse(args.env_kwargs)
    failed = 0
    found = []  # every diagnostic of the run, for --format json
    for path in expand_paths(args.paths):
        try:
            checked = check_file(path, kwargs)
        except ShireError as exc:
            failed += 1
            shown = [d for d in exc.diagnostics if not (args.no_warnings and d.severity != "error")]
            found += shown
            if args.format == "text":
                print("\n".join(d.render() for d in shown), file=sys.stderr)
                n = len(exc.errors)
                print(f"{path}: {n} error{'s' if n != 1 else ''}", file=sys.stderr)
            continue
        warnings = [] if args.no_warnings else [*checked.warnings, *_table_warnings(checked)]
        found += warnings
        if args.format == "text" and not args.quiet:  # -q: errors only
            for w in warnings:
                print(w.render(), file=sys.stderr)
            print(summary(checked))
    if args.format == "json":
        print(json.dumps([d.to_json() for d in found], indent=2))
    return 1 if failed else 0


def _table_warnings(checked) -> list:
    # Imported here: it infers the table, which a file with errors never needs.
    from shire_dsl.explain.diagnose import unreachable_q

    return unreachable_q(checked)


def run_fmt(args: argparse.Namespace) -> int:
    from shire_dsl.lang import ShireError, format_source
    from shire_dsl.lang.limits import read_source

    status = 0
    for path in expand_paths(args.paths):
        try:
            text = read_source(path)  # a byte-order mark is dropped: the canonical form has none
            formatted = format_source(text, str(path))
        except ShireError as exc:
            print(exc.render(), file=sys.stderr)
            status = 1
            continue
        if args.check or args.write:
            text = path.read_bytes().decode("utf-8")  # compare with the file as it is
        if args.check:
            if formatted != text:
                print(f"{path}: not in canonical form (run `shire fmt --write {path}`)")
                status = 1
        elif args.write:
            if formatted != text:
                write_atomic(path, formatted)
                note(args, f"{path}: reformatted")
        else:
            sys.stdout.write(formatted)
    return status
