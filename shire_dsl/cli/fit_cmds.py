"""``shire new`` (a skeleton for any env) and ``shire fit`` (CPTs re-estimated from data)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.runs import read_run
from shire_dsl.cli.vocab import RUN_SEED_DEFAULT, add_force, add_out, add_quiet, backup, note, writable
from shire_dsl.io.fsio import write_atomic


def register(sub: argparse._SubParsersAction) -> None:
    n = sub.add_parser(
        "new", help="write a skeleton .intuit for a Gymnasium environment",
        description="Write a skeleton intuition for ENV: one observe line per observation "
                    "component with its bounds (a decode hint for a Discrete observation), an "
                    "actions block naming every action, and one example state and node with "
                    "uniform rows. It passes `shire check` and `shire rollout` as written.")
    n.add_argument("--env", required=True, metavar="ENV",
                   help="Gymnasium id, e.g. Acrobot-v1, or module:Env-vN")
    add_out(n, "FILE", "write here (default: stdout)", old=("--output",))
    add_quiet(n)
    env_kwargs.add_flag(n, "the skeleton records them (its `for` clause says `with ...`)")
    add_force(n, "FILE")
    n.set_defaults(func=run_new)

    f = sub.add_parser(
        "fit", help="re-estimate an intuition's CPTs from (observation, action) data",
        description="Keep INTUIT's structure and re-estimate every CPT from data with pgmpy: "
                    "BayesianEstimator with the written CPT as Dirichlet pseudo-counts (each row "
                    "worth --prior-strength samples; 0 is maximum likelihood), EM where the net "
                    "has hidden nodes, soft states by their membership weights. Prints (or "
                    "writes to OUT) the formatted file with only the CPT rows changed, each with "
                    "a comment giving its sample count; a row with no data keeps the prior.")
    f.add_argument("intuit", metavar="INTUIT",
                   help="the .intuit file whose CPTs are fitted, or a shipped intuition by name "
                        "(e.g. cartpole; then the fitted copy goes to stdout or -o, never over it)")
    src = f.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", metavar="RUN", help="roll out this run directory's greedy policy")
    src.add_argument("--dataset", metavar="NAME", help="a local Minari dataset id")
    src.add_argument("--npz", metavar="FILE", help="an .npz with `obs` [N, ...] and `actions` [N, ...]")
    add_out(f, "OUT", "write the fitted file here (default: stdout); OUT may be INTUIT itself "
                      "only with --force or --in-place, and a backup is kept", old=("--output",))
    f.add_argument("--in-place", action="store_true",
                   help="write the fitted file over INTUIT, keeping the old one as INTUIT.bak")
    add_force(f)
    add_quiet(f)
    f.add_argument("--prior-strength", type=float, default=10.0, metavar="N",
                   help="pseudo-samples each written row is worth (default 10; 0: maximum likelihood)")
    f.add_argument("--episodes", type=int, default=20, metavar="N",
                   help="--run: episodes to roll out (default 20)")
    f.add_argument("--seed", type=int, metavar="S",
                   help=f"--run: seed of the first episode {RUN_SEED_DEFAULT}")
    f.add_argument("--stochastic", action="store_true", help="--run: sample the policy's actions")
    f.add_argument("--digits", type=int, default=4, metavar="D",
                   help="decimals of the written probabilities (default 4)")
    f.add_argument("--diff", action="store_true", help="print each row's old and new distribution")
    env_kwargs.add_flag(f, "laid over the intuition's `with` keywords and, with --run, the "
                           "run's recorded env_kwargs (the env the data is checked against)")
    f.set_defaults(func=run_fit)


def run_new(args: argparse.Namespace) -> int:
    from shire_dsl.fit.skeleton import SkeletonError, env_shape, skeleton_text, with_clause

    kwargs = env_kwargs.parse(args.env_kwargs)
    env_kwargs.check_env(args.env, kwargs)
    out = None if args.out is None else writable(args.out, args.force)
    try:
        text = skeleton_text(env_shape(args.env, kwargs), kwargs)
    except SkeletonError as exc:
        raise UsageError(str(exc)) from None
    if out is None:
        sys.stdout.write(text)
        return 0
    write_atomic(out, text)
    flag = "" if with_clause(kwargs) is not None else f" --env-kwargs '{json.dumps(kwargs)}'"
    note(args, f"{out}: skeleton for {args.env}; next: shire check {out}{flag} && "
               f"shire rollout {out}{flag}")
    return 0


def run_fit(args: argparse.Namespace) -> int:
    from shire_dsl.fit import data as fit_data
    from shire_dsl.fit.estimate import FitError, fit_intuition
    from shire_dsl.fit.write import diff_text, fitted_text
    from shire_dsl.lang import ShireError

    if args.prior_strength < 0:
        raise UsageError("--prior-strength must be >= 0")
    if args.episodes < 1:
        raise UsageError("--episodes must be >= 1")
    if not 1 <= args.digits <= 15:
        raise UsageError("--digits must be between 1 and 15")
    kwargs = env_kwargs.parse(args.env_kwargs)
    if args.run is not None:  # the run, its env and its checkpoint, before any work
        kwargs = {**read_run(args.run, kwargs, "--run").env_kwargs, **kwargs}
    args.intuit = str(_intuit_path(args))
    intuition = _load(args.intuit, kwargs)
    out = _fit_out(args)  # before the data: a rollout can take a while
    try:
        pairs = _source(args, intuition, fit_data)
    except fit_data.DataError as exc:
        raise UsageError(str(exc)) from None
    try:
        fit = fit_intuition(intuition, pairs, args.prior_strength)
        text = fitted_text(intuition, fit, args.digits)
    except FitError as exc:
        raise UsageError(str(exc)) from None
    except ShireError as exc:  # observations the kernel cannot encode (NaN, range)
        raise UsageError(f"{pairs.origin}: {exc.diagnostics[0].message}") from None
    _data_notes(args, intuition, pairs)
    if args.diff:
        print(diff_text(intuition, fit), file=sys.stderr)
    if out is None:
        sys.stdout.write(text)
        return 0
    kept = backup(out) if out.exists() and out.resolve() == Path(args.intuit).resolve() else None
    write_atomic(out, text)
    note(args, f"{out}: fitted from {pairs.origin} ({pairs.n} samples)"
               + (f"; the old file is kept as {kept}" if kept else ""))
    return 0


def _data_notes(args: argparse.Namespace, intuition, pairs) -> None:
    """What the user should know of the data: out-of-bounds and exactly-zero Box actions."""
    from shire_dsl.fit.estimate import zero_actions

    for text in pairs.warnings:
        note(args, f"shire fit: warning: {text}")
    zeros = zero_actions(intuition.ir, pairs.actions)
    if zeros:
        note(args, f"{pairs.origin}: {zeros} of {pairs.n} actions are exactly 0 in a bound "
                   "dimension: neither sign, so each such dimension counts half negative, half "
                   "positive")


def _fit_out(args: argparse.Namespace) -> Path | None:
    """Where fit writes, checked before the data is read: INTUIT itself only with --in-place
    or --force (a backup is kept), another existing file only with --force."""
    if args.in_place:
        if args.out is not None and Path(args.out).resolve() != Path(args.intuit).resolve():
            raise UsageError("--in-place writes INTUIT itself; drop -o/--out")
        return writable(args.intuit, True, "--in-place")
    if args.out is None:
        return None
    same = Path(args.out).exists() and Path(args.out).resolve() == Path(args.intuit).resolve()
    if same and not args.force:
        raise UsageError(f"-o {args.out} is INTUIT itself: pass --in-place (or --force) to "
                         "replace it; the old file is kept as a .bak beside it")
    return writable(args.out, args.force)


def _intuit_path(args: argparse.Namespace) -> Path:
    """INTUIT as every command takes an intuition: a file, or a shipped one by name. A
    shipped one is read, never written over: --in-place (or -o onto it) is refused."""
    from shire_dsl import registry

    if Path(args.intuit).is_file():
        return Path(args.intuit)
    try:
        path = registry.resolve_intuition(args.intuit)
    except LookupError as exc:
        raise UsageError(str(exc)) from None
    onto = args.out is not None and Path(args.out).exists() and Path(args.out).resolve() == path
    if args.in_place or onto:
        raise UsageError(f"{args.intuit}: a shipped intuition is not written over; write the "
                         f"fitted copy with -o FILE")
    return path


def _load(path: str, kwargs: dict):
    import shire_dsl
    from shire_dsl.lang import ShireError

    try:
        return shire_dsl.load(path, env_kwargs=kwargs)
    except ShireError as exc:
        raise UsageError(f"cannot load intuition {path}:\n{exc.render()}") from None


def _source(args: argparse.Namespace, intuition, fit_data):
    if args.npz is not None:
        return fit_data.from_npz(args.npz, intuition)
    if args.dataset is not None:
        return fit_data.from_minari(args.dataset, intuition)
    return fit_data.from_run(args.run, intuition, args.episodes, args.seed,
                             deterministic=not args.stochastic,
                             env_kwargs=env_kwargs.parse(args.env_kwargs))
