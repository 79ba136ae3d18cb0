"""``shire eval``: a trained run's policy on fresh evaluation episodes (and, with
``--record``, those episodes as a Minari dataset)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.runs import read_run
from shire_dsl.cli.vocab import add_format


def register(sub: argparse._SubParsersAction) -> None:
    _eval_parser(sub)


def _eval_parser(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("eval", help="evaluate a trained run's policy",
                       description="Run evaluation episodes with the saved policy of a run "
                                   "directory and print the mean and std of the return. With "
                                   "no flags it repeats the run's final evaluation exactly "
                                   "(result.json's final_eval): the same episodes, the same "
                                   "seed (the run's seed + 500,000), greedy unless the run "
                                   "evaluated stochastically.")
    e.add_argument("run_dir", metavar="DIR",
                   help="the run directory whose policy is evaluated (shire train --out)")
    e.add_argument("--episodes", type=int, metavar="N",
                   help="evaluation episodes (default: the run's final_eval_episodes, or 100 "
                        "if it had none)")
    e.add_argument("--seed", type=int, metavar="S",
                   help="seed of the evaluation envs (default: the seed of the run's final "
                        "evaluation, its seed + 500,000, where explain and fit --run start too)")
    e.add_argument("--stochastic", action="store_true", default=None,
                   help="sample actions instead of taking the most likely one (default: as "
                        "the run's eval_deterministic says)")
    env_kwargs.add_flag(e, "laid over the run's own env_kwargs (the env it is evaluated on)")
    e.add_argument("--record", metavar="NAME",
                   help="also save the episodes as the local Minari dataset NAME (e.g. "
                        "cartpole/ppo-v0; under MINARI_DATASETS_PATH), for shire fit --dataset")
    add_format(e, "one JSON object: mean, std, episodes, returns, mode, seed")
    e.set_defaults(func=run_eval)


def run_eval(args: argparse.Namespace) -> int:
    from shire_dsl.ppo import load_agent
    from shire_dsl.ppo.config import ConfigError
    from shire_dsl.ppo.plan import plan_eval

    if args.episodes is not None and args.episodes < 1:
        raise UsageError("--episodes must be >= 1")
    run_dir = Path(args.run_dir)
    kwargs = env_kwargs.parse(args.env_kwargs)
    read_run(run_dir, kwargs)
    try:
        agent = load_agent(run_dir, kwargs)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    plan = plan_eval(agent.config, args.episodes, args.seed, False if args.stochastic else None)
    if args.record:
        res, dataset = _record(agent, args.record, plan)
    else:
        res, dataset = agent.evaluate(plan.episodes, plan.seed, plan.deterministic), None
    _print_eval(args, agent, res, dataset, plan)
    return 0


def _record(agent, name: str, plan):
    """``shire eval --record``: the evaluation's own episodes, saved as a Minari dataset."""
    from shire_dsl.fit.data import DataError, record_minari

    try:
        return record_minari(agent, name, plan.episodes, plan.seed, plan.deterministic)
    except DataError as exc:
        raise UsageError(str(exc)) from None
    except ValueError as exc:  # minari: a bad or taken dataset id
        raise UsageError(f"--record {name}: {exc}") from None


def _print_eval(args: argparse.Namespace, agent, res, dataset, plan) -> None:
    c = agent.config
    if args.format == "json":
        import json

        extra = {} if dataset is None else {"recorded": args.record, "recorded_steps": dataset.total_steps}
        print(json.dumps({"run_dir": str(args.run_dir), "env_id": c.env_id, **res.as_dict(),
                          "returns": list(res.returns), "mode": plan.mode, "seed": plan.seed,
                          "policy_steps": agent.step, **extra}))
        return
    recorded = "" if dataset is None else (f"; recorded as Minari dataset {args.record!r} "
                                           f"({dataset.total_steps:,} steps)")
    print(f"{args.run_dir}: {c.env_id}: return {res.mean:.2f} +/- {res.std:.2f} over {res.episodes} "
          f"episodes ({plan.mode}, policy after {agent.step:,} steps){recorded}")
    sys.stdout.flush()
