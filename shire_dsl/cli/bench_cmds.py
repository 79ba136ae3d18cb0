"""``shire bench``: the experiment grid behind Tables I and II."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.vocab import add_out, add_wandb, out_folder, wandb_flags


def register(sub: argparse._SubParsersAction) -> None:
    from shire_dsl.bench.grid import ROW_KEYS, VARIANTS

    b = sub.add_parser(
        "bench", help="run the paper's experiment grid (env x variant x seed) and its tables",
        description="Run rows x variants x seeds as separate `shire train` processes, each "
                    "with its own run directory under OUT/runs. Resumable: finished runs "
                    "(OUT/runs.jsonl) are skipped and killed runs continue from their "
                    "checkpoint. Writes OUT/table1.md, OUT/table2.md and "
                    "OUT/learning_curves.png.")
    add_out(b, "DIR", "grid directory", default="bench")
    b.add_argument("--rows", nargs="+", choices=list(ROW_KEYS), metavar="ROW",
                   help=f"rows to run: {', '.join(ROW_KEYS)} (default: every paper row, and the "
                        "control rows when --controls-dir exists)")
    b.add_argument("--controls-dir", default="benchmarks/controls", metavar="DIR",
                   help="the deliberately wrong intuitions of the control rows "
                        "(default: benchmarks/controls, in a checkout of the repository)")
    b.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS),
                   metavar="V", help=f"{', '.join(VARIANTS)} (default: all)")
    b.add_argument("--seeds", type=int, default=5, metavar="N", help="seeds 0..N-1 (default 5)")
    b.add_argument("--seed-list", type=int, nargs="+", metavar="S", help="explicit seeds")
    b.add_argument("--steps", action="append", default=[], metavar="ENV=N",
                   help="step budget for an env (repeatable); default twice the paper's vanilla "
                        "steps-to-solve")
    b.add_argument("--set", dest="overrides", action="append", default=[], metavar="ENV:KEY=VALUE",
                   help="train config override for one env's runs (repeatable), e.g. "
                        "CartPole-v1:n_epochs=10: `shire train --set KEY=VALUE` with the env "
                        "named first, since a grid trains several (docs/cli.md)")
    b.add_argument("--guide", dest="guides", action="append", default=[], metavar="TEXT",
                   help="run the shire variant under `--set guide=TEXT` instead of each file's "
                        "own guide (repeatable: one arm each), e.g. --guide 'prior beta 1'; "
                        "the guide is part of each run's name, so arms never share a run")
    b.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="runs at once (default: the number of CPUs)")
    b.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local process pool (default) or Ray")
    b.add_argument("--address", metavar="ADDR", help="Ray cluster address (default: a local instance)")
    b.add_argument("--tables-only", action="store_true",
                   help="do not run anything; rebuild the tables and plots from runs.jsonl")
    b.add_argument("--overhead", metavar="FILE",
                   help="overhead JSON from python -m shire_dsl.bench.overhead --json "
                        "(default: OUT/overhead.json, measured if missing)")
    add_wandb(b, grid=True)
    b.add_argument("--dry-run", action="store_true", help="list the runs and exit")
    b.add_argument("--pack", action="store_true",
                   help="after the tables: prepare OUT for committing (each recorded run keeps "
                        "config.toml, result.json, trust.csv.gz and metrics.csv.gz; checkpoints, "
                        "uncompressed metrics and console logs are removed). --tables-only "
                        "rebuilds from it")
    b.set_defaults(func=run_bench)


def _parse_steps(items: list[str]) -> dict[str, int]:
    out = {}
    for item in items:
        env, sep, value = item.partition("=")
        try:
            n = int(float(value))
        except ValueError:
            n = 0
        if not sep or not env or n <= 0:
            raise UsageError(f"--steps {item!r}: expected ENV=N with N a positive number")
        out[env] = n
    return out


def _parse_overrides(items: list[str], rows: list | None = None) -> dict[str, tuple[str, ...]]:
    """--set ENV:KEY=VALUE items per env, checked here as `shire train --set` checks them (a
    known key, a value the key takes: the env's preset config with all of the env's items
    validates, as train's does), so a bad one stops the grid before any run starts."""
    from shire_dsl.ppo.config import ConfigError
    from shire_dsl.ppo.config_sources import parse_override, resolve_config

    out: dict[str, tuple[str, ...]] = {}
    for item in items:
        env, sep, kv = item.partition(":")
        if not sep or "=" not in kv or not env:
            raise UsageError(f"--set {item!r}: expected ENV:KEY=VALUE, e.g. CartPole-v1:n_epochs=10")
        if kv.partition("=")[0].strip() == "guide":
            raise UsageError(f"--set {item!r}: give the guide as --guide TEXT, which names "
                             "the runs by it (a --set would resume or skip other guides' runs)")
        try:
            parse_override(kv)
        except ConfigError as exc:
            raise UsageError(f"--set {item!r}: {exc}") from None
        out[env] = (*out.get(env, ()), kv)
    for env, items in out.items():  # together: a batch_size may fit only with its num_envs
        values = dict(parse_override(kv) for kv in items)
        for env_id in {r.env_id for r in rows or () if env in (r.env_id, r.label)}:
            try:
                resolve_config(env_id, overrides=values)
            except ConfigError as exc:
                said = " ".join(f"{env}:{kv}" for kv in items)
                raise UsageError(f"--set {said!r}: {exc}") from None
    return out


def _plan(args: argparse.Namespace):
    """The grid the flags ask for, each flag checked; UsageError names the flag."""
    from shire_dsl.bench.grid import ROW_KEYS, plan_grid, row_by_key
    from shire_dsl.registry import intuitions_dir

    seeds = args.seed_list if args.seed_list else list(range(args.seeds))
    if not seeds or min(seeds) < 0:
        raise UsageError("--seeds/--seed-list: need at least one non-negative seed")
    if args.workers < 1:
        raise UsageError("--workers: must be at least 1")
    controls_dir = Path(args.controls_dir)
    keys = args.rows
    if keys is None:
        keys = [k for k in ROW_KEYS if not row_by_key(k).control or controls_dir.is_dir()]
    rows = [row_by_key(k) for k in keys]
    if any(r.control for r in rows) and not controls_dir.is_dir():
        raise UsageError(f"--controls-dir: {controls_dir} is not a directory; the control rows "
                         "need the intuitions in benchmarks/controls of the repository")
    steps = _parse_steps(args.steps)
    known = {r.env_id for r in rows} | {r.label for r in rows}
    for env in [*steps, *_parse_overrides(args.overrides)]:
        if env not in known:
            raise UsageError(f"--steps/--set: {env!r} is not an env of the chosen rows "
                             f"({', '.join(sorted({r.env_id for r in rows}))})")
    plan = plan_grid(Path(args.out), rows, args.variants, seeds, steps, Path(str(intuitions_dir())),
                     _parse_overrides(args.overrides, rows), controls_dir, _guides(args, rows))
    if args.wandb:
        plan.runs = [replace(spec, tracking=_tracking(args, spec)) for spec in plan.runs]
    return plan


def _guides(args: argparse.Namespace, rows: list) -> list[str]:
    """--guide TEXT arms in canonical form, each checked as `shire train --set guide=TEXT`
    checks it on every chosen row's env, before any run starts."""
    from shire_dsl.bench.grid import GUIDED_VARIANT, canonical_guide
    from shire_dsl.ppo.config import ConfigError
    from shire_dsl.ppo.config_sources import resolve_config

    if args.guides and GUIDED_VARIANT not in args.variants:
        raise UsageError(f"--guide: applies to the {GUIDED_VARIANT} variant's runs; add "
                         f"{GUIDED_VARIANT} to --variants")
    out: list[str] = []
    for text in args.guides:
        try:
            guide = canonical_guide(text)
            for env_id in {r.env_id for r in rows}:
                resolve_config(env_id, overrides={"guide": guide})
        except (ValueError, ConfigError) as exc:
            raise UsageError(f"--guide {text!r}: {exc}") from None
        if guide not in out:
            out.append(guide)
    return out


def _tracking(args: argparse.Namespace, spec) -> tuple[str, ...]:
    """A grid run's W&B flags: grouped by its row (a vanilla run that several rows share, by
    the first of them)."""
    from shire_dsl.bench.grid import ROW_KEYS

    keys = {label: key for key, label in ROW_KEYS.items()}
    group = keys.get(spec.rows[0], spec.rows[0]) if spec.rows else spec.env_id
    return ("--wandb", "--wandb-project", args.wandb_project, "--wandb-group", group)


def run_bench(args: argparse.Namespace) -> int:
    from shire_dsl.bench.executors import make_executor
    from shire_dsl.bench.runner import load_overhead, run_grid, write_outputs

    wandb_flags(args)
    out = out_folder(args.out, "-o")  # before any run
    plan = _plan(args)
    if args.dry_run:
        for spec in plan.runs:
            print(f"{spec.key}  steps={spec.steps}  " + " ".join(spec.command(plan.runs_dir / spec.key)))
        return 0
    status = 0
    if args.tables_only and not plan.records_path.exists():
        raise UsageError(f"--tables-only: {plan.records_path} does not exist; run the grid first")
    if not args.tables_only:
        executor = make_executor(args.executor, args.workers, args.address)
        try:
            counts = run_grid(plan, executor)
        finally:
            if hasattr(executor, "shutdown"):
                executor.shutdown()
        print(f"grid {out}: {counts['done']} run(s) finished now, {counts['skipped']} skipped "
              f"(already recorded), {counts['failed']} failed"
              + (f" (see {out / 'failures.jsonl'})" if counts["failed"] else ""))
        status = 1 if counts["failed"] else 0
    overhead_path = Path(args.overhead) if args.overhead else out / "overhead.json"
    if not overhead_path.exists() and not args.overhead and not args.tables_only:
        _measure_overhead(overhead_path)
    overhead = load_overhead(overhead_path)
    from shire_dsl.bench.plots import MissingRunError

    try:
        written = write_outputs(plan, overhead)
    except MissingRunError as exc:
        print(f"shire bench: error: {exc}", file=sys.stderr)
        return 1
    for path in written:
        print(f"wrote {path}")
    if args.pack:
        from shire_dsl.bench.runner import pack_grid

        n, freed = pack_grid(out)
        print(f"packed {n} run(s) in {out} for committing ({freed / 1e6:.1f} MB removed)")
    return status


def _measure_overhead(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)  # the benchmark ships in the package
    proc = subprocess.run([sys.executable, "-m", "shire_dsl.bench.overhead", "--json", str(path),
                           "--batch-sizes", "2048",
                           "--min-time", "0.2", "--pgmpy-samples", "100"],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        print(f"note: overhead benchmark failed; table2.md skipped:\n{proc.stderr[-1000:]}",
              file=sys.stderr)
