"""``shire rollout`` (an intuition as a policy) and ``shire explain`` (a policy against it)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.lang_cmds import INTUITION_PATHS
from shire_dsl.cli.runs import read_run
from shire_dsl.cli.vocab import (
    RUN_SEED_DEFAULT,
    add_force,
    add_format,
    add_out,
    add_quiet,
    figure_path,
    writable,
)
from shire_dsl.io.fsio import write_atomic


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser(
        "rollout", help="act greedily on an intuition alone and compare with a random policy",
        description="Roll out the intuition as a policy (the argmax of its action distribution "
                    "mapped to an env action) and a uniformly random policy on the same seeds; "
                    "print both mean returns, and whether the default trust (returns) would "
                    "guide with it: clearly better than random, and solving the task.")
    r.add_argument("paths", nargs="+", metavar="FILE|DIR|NAME", help=INTUITION_PATHS)
    r.add_argument("--episodes", type=int, default=10, metavar="N", help="episodes per policy")
    r.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the first episode (an intuition alone has no run to take one from)")
    r.add_argument("--max-steps", type=int, metavar="N",
                   help="cut episodes at N steps (default: the env's own limit)")
    add_format(r, "one JSON object per file")
    env_kwargs.add_flag(r, "the intuition is checked against the env these make")
    r.set_defaults(func=run_rollout)

    e = sub.add_parser(
        "explain", help="compare a trained policy with its intuition, by abstract state",
        description="Roll out a run's greedy policy; for every abstract-state combination print "
                    "how often it was visited, the intuition's action distribution and the "
                    "policy's, then the agreement rate on confident rows. Two run directories "
                    "(e.g. vanilla and SHIRE) are shown side by side.")
    e.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="one or two run directories")
    e.add_argument("--episodes", type=int, metavar="N", help="episodes to roll out (default 10; "
                   "20 with --suggest)")
    e.add_argument("--seed", type=int, metavar="S",
                   help=f"seed of the first episode {RUN_SEED_DEFAULT}")
    e.add_argument("--intuition", metavar="FILE|NAME",
                   help="score every run against this intuition: a path, a shipped name or "
                        "'default' (default: each run against the intuition it trained with; "
                        "a vanilla run against the other run's, or the env's shipped one)")
    add_format(e, "a JSON list, one object per run")
    e.add_argument("--plot", metavar="PNG", help="also write a bar chart")
    add_quiet(e)
    e.add_argument("--suggest", action="store_true",
                   help="for each distrusted row, or one whose verdict flips inside it, the value "
                        "and threshold that split it, as .intuit text (docs/explain.md)")
    add_out(e, "FILE", "with --suggest: write the intuition with the best convincing split "
                       "applied", old=("--suggest-out",))
    add_force(e, "PNG or FILE")
    env_kwargs.add_flag(e, "laid over the run's own env_kwargs")
    e.set_defaults(func=run_explain)


def _positive(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise UsageError(f"{name}: must be at least 1 (got {value})")


def run_rollout(args: argparse.Namespace) -> int:
    import shire_dsl
    from shire_dsl.cli.lang_cmds import expand_paths
    from shire_dsl.explain import rollout_intuition
    from shire_dsl.lang import ShireError

    _positive("--episodes", args.episodes)
    _positive("--max-steps", args.max_steps)
    kwargs = env_kwargs.parse(args.env_kwargs)
    status = 0
    for path in expand_paths(args.paths):
        try:
            intuition = shire_dsl.load(path, env_kwargs=kwargs)
        except ShireError as exc:
            print(exc.render())
            status = 1
            continue
        res = rollout_intuition(intuition, args.episodes, args.seed, args.max_steps, kwargs)
        if args.format == "json":
            print(json.dumps({"file": str(path), **res.as_dict()}))
        else:
            d = res.as_dict()
            print(f"{path}: {res.env_id}: intuition {res.intuition_mean:.1f} "
                  f"(± {d['intuition_std']:.1f}), random {res.random_mean:.1f} "
                  f"(± {d['random_std']:.1f}) over {res.episodes} episodes; "
                  + _guide_line(d))
    return status


def _guide_line(d: dict) -> str:
    """What the default trust would do with this teacher, in words."""
    if not d["better_than_random"]:
        return "trust returns would not guide: not clearly better than random"
    if d["competence_bar"] is None:
        return "trust returns would guide (no solved return known, so no competence bar)"
    verb = "would guide" if d["competent"] else "would not guide"
    return (f"trust returns {verb}: the bar is {d['competence_bar']:.1f} (the solved return "
            f"{d['solved_reward']:g}), and the teacher's mean less 2 standard errors is "
            f"{'at or above' if d['competent'] else 'below'} it")


def run_explain(args: argparse.Namespace) -> int:
    from shire_dsl.cli.train_cmds import resolve_intuition_path
    from shire_dsl.explain import explain_run, plot, render_explanations, scoring_intuitions

    _positive("--episodes", args.episodes)
    if args.out and not args.suggest:
        raise UsageError("-o/--out FILE needs --suggest (it writes the refined intuition)")
    if args.suggest and (len(args.run_dirs) > 1 or args.plot):
        raise UsageError("--suggest takes one run directory and no --plot")
    if len(args.run_dirs) > 2:
        raise UsageError("explain takes one or two run directories")
    kwargs = env_kwargs.parse(args.env_kwargs)
    envs = {d: read_run(d, kwargs).env_id for d in args.run_dirs}
    if len(set(envs.values())) > 1:
        raise UsageError("the runs trained different environments: "
                         + ", ".join(f"{d}: {e}" for d, e in envs.items()))
    if args.plot is not None:  # before the long analysis
        figure_path(args.plot, args.force, "--plot")
    if args.out is not None:
        writable(args.out, args.force, "-o")
    override = None
    if args.intuition:
        override = resolve_intuition_path(args.intuition, next(iter(envs.values())))
    if args.suggest:
        return _run_suggest(args, override)
    try:
        chosen = scoring_intuitions(args.run_dirs, override)
        explanations = [explain_run(d, args.episodes or 10, args.seed, scoring=s, env_kwargs=kwargs)
                        for d, s in zip(args.run_dirs, chosen, strict=True)]
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.format == "json":
        print(json.dumps([ex.as_dict() for ex in explanations], indent=2))
    else:
        print(render_explanations(explanations))
    if args.plot:
        wrote = plot(explanations, Path(args.plot))
        if not args.quiet:
            print(f"wrote {wrote}", file=sys.stderr if args.format == "json" else sys.stdout)
    return 0


def _run_suggest(args: argparse.Namespace, override: str | None) -> int:
    from shire_dsl.explain.render import render_suggestions
    from shire_dsl.explain.suggest import suggest_run

    try:
        s = suggest_run(args.run_dirs[0], args.episodes or 20, args.seed, override,
                        env_kwargs=env_kwargs.parse(args.env_kwargs))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    as_json = args.format == "json"
    # a list of one object per run, as explain --format json prints
    print(json.dumps([s.as_dict()], indent=2) if as_json else render_suggestions(s))
    if args.out:
        out = sys.stderr if as_json else sys.stdout
        if s.refined is None:
            print(f"no convincing split: {args.out} not written", file=out)
            return 0
        write_atomic(Path(args.out), s.refined)
        if not args.quiet:
            print(f"wrote {args.out} (the split of row {s.best.label} applied)", file=out)
    return 0
