"""``shire compile`` and ``shire inspect``."""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.lang_cmds import INTUITION_PATHS, expand_paths
from shire_dsl.cli.vocab import add_out, add_quiet, out_folder
from shire_dsl.io.fsio import fsync_dir, fsync_file, write_atomic


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "compile", help="compile .intuit files to a torch kernel, its table and a BIF net",
        description="Compile each FILE (directories are searched for *.intuit) into DIR: "
                    "NAME.py (the generated torch kernel module), NAME.pt (the table q(c|e) "
                    "and its row and column names, torch.save) and NAME.bif (the net, for pgmpy "
                    "and other BIF readers). Outputs are written atomically: into a temporary "
                    "directory beside DIR, then moved into place, so a failed compile leaves "
                    "nothing half-written. Exit 1 if a file has errors (then nothing is written).")
    c.add_argument("paths", nargs="+", metavar="FILE|DIR|NAME", help=INTUITION_PATHS)
    add_out(c, "DIR", "output directory (required)", old=("--output",), required=True)
    add_quiet(c)
    c.set_defaults(func=run_compile)

    i = sub.add_parser(
        "inspect", help="show an intuition's graph, CPTs, compiled table, kernel or a trace",
        description="Without options: the graph, every CPT with state names and the compiled "
                    "table (evidence combination -> distribution over action configurations). "
                    "--dot, --kernel and --obs print those views instead (in that order when "
                    "combined).")
    i.add_argument("paths", nargs="+", metavar="FILE|DIR|NAME",
                   help=INTUITION_PATHS + "; each is inspected in turn")
    i.add_argument("--dot", action="store_true", help="the graph in Graphviz DOT")
    i.add_argument("--kernel", action="store_true", help="the generated kernel's source")
    i.add_argument("--obs", metavar="V1,V2,...",
                   help="trace one observation: comma-separated values of a Box observation, or "
                        "the integer of a Discrete one (write --obs=-0.1,0,... when the first "
                        "value is negative)")
    env_kwargs.add_flag(i, "the file is checked against, and --obs read for, the env these make")
    i.set_defaults(func=run_inspect)


def module_stem(path: Path) -> str:
    """A Python module name for the outputs of ``path``."""
    stem = re.sub(r"\W", "_", path.stem, flags=re.ASCII) or "intuition"
    return f"_{stem}" if stem[0].isdigit() else stem


def _print_errors(path: Path, exc) -> None:
    print(exc.render(), file=sys.stderr)
    n = len(exc.errors)
    print(f"{path}: {n} error{'s' if n != 1 else ''}", file=sys.stderr)


def run_compile(args: argparse.Namespace) -> int:
    from shire_dsl.guide import load
    from shire_dsl.lang import ShireError

    out = out_folder(args.out, "-o")  # before any file is compiled
    paths = expand_paths(args.paths)
    stems: dict[str, Path] = {}
    for p in paths:
        stem = module_stem(p)
        if stem in stems:
            raise UsageError(f"{p} and {stems[stem]} would both write {stem}.py, .pt and .bif")
        stems[stem] = p

    compiled = []
    failed = False
    for p in paths:
        try:
            compiled.append((p, module_stem(p), load(p)))
        except ShireError as exc:
            _print_errors(p, exc)
            failed = True
    if failed:
        return 1
    try:
        written = write_outputs(out, compiled)
    except OSError as exc:  # nothing was moved into place (see write_outputs): a full disk
        print(f"shire compile: error: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    if not args.quiet:
        for (p, _stem, intuition), names in zip(compiled, written, strict=True):
            print(f"{p}: compiled {intuition.name} for {intuition.env_id} -> "
                  + ", ".join(str(out / n) for n in names))
    return 0


def _render_files(tmp: Path, stem: str, intuition) -> list[str]:
    """Write one intuition's three outputs into ``tmp``; return their names."""
    from shire_dsl.io.artifacts import save_table
    from shire_dsl.io.bif import write_bif

    ir = intuition.ir
    names = [f"{stem}.py", f"{stem}.pt", f"{stem}.bif"]
    write_atomic(tmp / names[0], intuition.kernel_source)
    save_table(tmp / names[1], ir, intuition.table)  # atomically, through fsio.write_atomic
    write_bif(ir, tmp / names[2])
    fsync_file(tmp / names[2])  # written by pgmpy
    return names


def write_outputs(out: Path, compiled: list) -> list[list[str]]:
    """Render every output into a temporary directory beside ``out``, then move them in.

    A new ``out`` is the temporary directory renamed (one atomic step). Into an existing
    ``out`` each file is moved with ``os.replace`` (atomic per file), only after all of
    them were written, so that an error while rendering leaves ``out`` as it was.
    """
    parent = out.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=parent))
    try:
        written = [_render_files(tmp, stem, intuition) for _p, stem, intuition in compiled]
        if not out.exists():
            os.chmod(tmp, 0o777 & ~_umask())
            os.rename(tmp, out)
        else:
            for names in written:
                for n in names:
                    os.replace(tmp / n, out / n)
            tmp.rmdir()
        fsync_dir(out)  # the renames into out, then out's own name in parent
        fsync_dir(parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return written


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def parse_obs(text: str) -> list[float]:
    """``"v1,v2,..."`` as floats; a UsageError names the first bad value."""
    parts = [p.strip() for p in text.split(",")]
    if not parts or any(p == "" for p in parts):
        raise UsageError(f"--obs {text!r}: expected comma-separated numbers such as 0.1,0,-0.02,0")
    values = []
    for i, p in enumerate(parts, start=1):
        try:
            v = float(p)
        except ValueError:
            raise UsageError(f"--obs: value {i} ({p!r}) is not a number") from None
        if not math.isfinite(v):
            raise UsageError(f"--obs: value {i} ({p!r}) is not a finite number")
        values.append(v)
    return values


def run_inspect(args: argparse.Namespace) -> int:
    obs = parse_obs(args.obs) if args.obs is not None else None
    paths = expand_paths(args.paths)
    status = 0
    for path in paths:
        if len(paths) > 1:
            _emit(f"== {path}")
        status = max(status, _inspect_one(path, args, obs))
    return status


def _inspect_one(path: Path, args: argparse.Namespace, obs: list[float] | None) -> int:
    from shire_dsl.explain import describe
    from shire_dsl.lang import ShireError

    try:
        ir, table, intuition = _inspect_target(path, args, obs)
    except ShireError as exc:
        _print_errors(path, exc)
        return 1

    sections: list[tuple[str, str | None]] = []  # (text, the language that colours it on a terminal)
    if not (args.dot or args.kernel or obs is not None):
        sections += [(describe.graph_text(ir), "intuit"), ("CPTs:\n" + describe.cpt_text(ir), "intuit"),
                     (describe.table_text(ir, table), "intuit")]
    if args.dot:
        sections.append((describe.graph_dot(ir), None))
    if args.kernel:
        sections.append((intuition.kernel_source.rstrip(), "python"))
    if obs is not None:
        from shire_dsl.explain.trace import trace

        row = _obs_row(intuition, obs)
        try:
            sections.append((trace(intuition, row).render(), "intuit"))
        except ShireError as exc:
            print(exc.render(), file=sys.stderr)
            return 1
    _emit("\n\n".join(_coloured(text, language) for text, language in sections))
    return 0


def _inspect_target(path: Path, args: argparse.Namespace, obs: list[float] | None):
    """(IR, table, compiled intuition or None). The kernel is built (torch) only for --kernel
    and --obs; the graph, the CPTs and the table come from the checker and exact inference."""
    kwargs = env_kwargs.parse(args.env_kwargs)
    if args.kernel or obs is not None:
        from shire_dsl.guide import load

        intuition = load(path, env_kwargs=kwargs)
        return intuition.ir, intuition.table, intuition
    from shire_dsl.compiler.infer import exact_table
    from shire_dsl.compiler.lower import lower
    from shire_dsl.lang import check_file

    ir = lower(check_file(path, kwargs))
    return ir, exact_table(ir), None


def _coloured(text: str, language: str | None) -> str:
    """``text`` highlighted when stdout is a terminal and Pygments is installed."""
    from shire_dsl.lsp.highlight import highlight, wants_colour

    return highlight(text, language) if language and wants_colour(sys.stdout) else text


def _emit(text: str) -> None:
    """Print, and stay quiet if the reader went away (``shire inspect ... | head``)."""
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the exit-time flush does not fail


def _obs_row(intuition, values: list[float]):
    env = intuition.checked.env
    if env.obs_kind == "box":
        if len(values) != env.obs_n:
            raise UsageError(f"--obs: {env.env_id} observations have {env.obs_n} components "
                             f"({env.describe_obs()}); got {len(values)} value"
                             f"{'s' if len(values) != 1 else ''}")
        return values
    if len(values) != 1:
        raise UsageError(f"--obs: {env.env_id} observations are one integer "
                         f"({env.describe_obs()}); got {len(values)} values")
    v = values[0]
    if v != int(v) or not 0 <= v < env.obs_n:
        raise UsageError(f"--obs: {env.env_id} observations are integers 0 to {env.obs_n - 1}; "
                         f"got {v:g}")
    return int(v)
