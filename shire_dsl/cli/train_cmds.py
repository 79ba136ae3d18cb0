"""``shire train``: the in-house PPO, with an intuition as one flag (``shire eval``:
:mod:`shire_dsl.cli.eval_cmds`)."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.runs import read_run
from shire_dsl.cli.vocab import add_out, add_quiet, add_wandb, note, out_folder, wandb_flags
from shire_dsl.io import rundir

# Flags that --resume takes besides itself: every other one would change the saved config
# (W&B tracking is not config: a resumed run goes on logging to the same W&B run).
_RESUME_TAKES = frozenset({"help", "resume", "quiet", "wandb", "wandb_project", "wandb_group"})
# Flags that mean something only with an intuition: refused without one, since a run the
# user takes for the gradient-free control (--intuition-detach) would be plain PPO.
_INTUITION_ONLY = {"intuition_coef": "--intuition-coef", "intuition_schedule": "--intuition-schedule",
                   "intuition_detach": "--intuition-detach"}


def register(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser(
        "train", help="train PPO on an environment, optionally with an intuition",
        description="Train the in-house PPO. Config layers, lowest first: built-in defaults "
                    "(SB3's), the preset for --env (shire_dsl/hyperparams/ppo.yml, the settings "
                    "the benchmark grid runs) or the --hyperparams entry in its place, --config "
                    "FILE, then --set and the named flags. Writes a run directory (config.toml, "
                    "metrics.csv, result.json, checkpoint.pt).",
        epilog="Solved state (the paper's protocol; --stop-on-solve ends the run there): once "
               "solve_window training episodes (default 100) have finished and the mean return "
               "of the last solve_window of them reaches the Solved State Reward (--solved-reward, "
               "else the paper's value for the env), solve_eval_episodes (default 100) evaluation "
               "episodes on separately seeded envs decide; steps_to_solve is the step count at "
               "the check that passed. Before the window is full there is no check, whatever the "
               "returns. After a failed check the next waits for solve_recheck_episodes "
               "(default 10) more training episodes. Set any of them with --set, e.g. "
               "--set solve_window=10.",
    )
    _env_flags(t)
    _intuition_flags(t)
    _run_flags(t)
    t.set_defaults(func=run_train, resume_conflicts={
        a.dest: next(o for o in a.option_strings if o.startswith("--"))
        for a in t._actions if a.dest not in _RESUME_TAKES})


def _env_flags(t: argparse.ArgumentParser) -> None:
    t.add_argument("--env", metavar="ENV",
                   help="Gymnasium environment id, e.g. CartPole-v1, or module:Env-vN to import "
                        "the module that registers it")
    env_kwargs.add_flag(t, "also env_kwargs in --config; the intuition is checked against the "
                           "env these make")
    t.add_argument("--hyperparams", metavar="FILE.yml",
                   help="an RL Baselines3 Zoo hyperparameter file (hyperparams/ppo.yml format); "
                        "its entry replaces the preset")
    t.add_argument("--hyperparams-key", metavar="KEY",
                   help="the entry of --hyperparams to read (default: --env; without --env the "
                        "key is the env id)")


def _intuition_flags(t: argparse.ArgumentParser) -> None:
    t.add_argument("--intuition", metavar="FILE|NAME",
                   help="an .intuit file, a shipped intuition by name (e.g. cartpole), or "
                        "'default' for the shipped one for ENV (default: none, a vanilla run)")
    t.add_argument("--intuition-coef", type=float, metavar="X",
                   help="coefficient of the intuition loss (overrides the file)")
    t.add_argument("--intuition-schedule", metavar="S",
                   help="constant | linear:N | until_reward:R[:N episodes, default 10] "
                        "(default: the file's)")
    t.add_argument("--intuition-detach", action="store_true", default=None,
                   help="add the intuition loss with its gradient cut (a control run)")


def _run_flags(t: argparse.ArgumentParser) -> None:
    t.add_argument("--steps", type=int, metavar="N",
                   help="total environment steps, rounded up to whole rollouts of num_envs x "
                        "num_steps (a line says so when it is) (default: the env's preset)")
    t.add_argument("--seed", type=int, metavar="S", help="(default: the config's, 0)")
    t.add_argument("--config", metavar="FILE", help="a TOML run config")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="set any config key (repeatable), e.g. --set n_epochs=4; `shire bench "
                        "--set ENV:KEY=VALUE` sets one in the grid's runs of ENV (docs/cli.md)")
    t.add_argument("--num-envs", type=int, metavar="N", help="parallel envs (default: the env's preset)")
    t.add_argument("--async", dest="vector_async", action="store_true", default=None,
                   help="step the envs in subprocesses (gymnasium AsyncVectorEnv)")
    t.add_argument("--stop-on-solve", action=argparse.BooleanOptionalAction, default=None,
                   help="end the run at the confirmed solved state, or not (default: the "
                        "config's, off)")
    t.add_argument("--solved-reward", type=float, metavar="R",
                   help="override the Solved State Reward")
    t.add_argument("--tensorboard", action="store_true", default=None,
                   help="also write TensorBoard logs to RUN/tb")
    add_wandb(t)
    add_out(t, "DIR", "run directory (default: runs/<env>-<tag>-s<seed>-<time>)")
    t.add_argument("--resume", metavar="DIR", help="continue a killed run from its checkpoint")
    t.add_argument("--print-config", action="store_true",
                   help="print the resolved config (as config.toml would hold it) and exit "
                        "without training")
    add_quiet(t)


def resolve_intuition_path(value: str, env_id: str | None) -> Path:
    """``--intuition``: a path, a shipped name or ``default`` (see registry.resolve_intuition)."""
    from shire_dsl.ppo import plan

    try:
        return plan.resolve_intuition_path(value, env_id)
    except plan.PlanError as exc:
        raise UsageError(str(exc)) from None


def _gather_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """--set and the named flags, by the config key each sets."""
    from shire_dsl.ppo.config import ConfigError
    from shire_dsl.ppo.config_sources import parse_override

    overrides: dict[str, Any] = {}
    for item in args.overrides:
        try:
            key, value = parse_override(item)
        except ConfigError as exc:
            raise UsageError(f"config: {exc}") from None
        overrides[key] = value
    named = {
        "env_id": args.env,
        "total_steps": args.steps,
        "seed": args.seed,
        "num_envs": args.num_envs,
        "vector_env": "async" if args.vector_async else None,
        "stop_on_solve": args.stop_on_solve,
        "solved_reward": args.solved_reward,
        "tensorboard": args.tensorboard,
        "intuition_coef": args.intuition_coef,
        "intuition_schedule": args.intuition_schedule,
        "intuition_detach": args.intuition_detach,
    }
    overrides.update({k: v for k, v in named.items() if v is not None})
    if args.env_kwargs:
        overrides["env_kwargs"] = env_kwargs.parse(args.env_kwargs)
    return overrides


def run_train(args: argparse.Namespace) -> int:
    from shire_dsl.ppo.config_sources import config_to_toml
    from shire_dsl.ppo.plan import default_run_dir

    wandb_flags(args)
    if args.resume:
        return _resume(args)
    config, aux = plan_train(args)
    given = [flag for dest, flag in _INTUITION_ONLY.items() if getattr(args, dest) is not None]
    if aux is None and given:
        raise UsageError(f"{given[0]} needs an intuition: give --intuition FILE|NAME (or "
                         "intuition in --config); without one the run is plain PPO")
    env_kwargs.check_env(config.env_id, config.env_kwargs, _kwargs_source(args))
    if args.print_config:
        sys.stdout.write(config_to_toml(config))
        return 0
    if config.stop_on_solve and config.resolved_solved_reward is None:
        raise UsageError(f"--stop-on-solve: {config.env_id} has no Solved State Reward (neither "
                         "the paper nor its spec gives one), so nothing would stop the run; give "
                         "--solved-reward R")
    run_dir = out_folder(args.out or default_run_dir(config), "--out")  # before any work
    if (run_dir / rundir.METRICS_FILE).exists():
        raise UsageError(f"--out {run_dir}: already holds a run (use --resume {run_dir})")
    return _train(config, aux, run_dir, resume=False, args=args)


def _kwargs_source(args: argparse.Namespace) -> str:
    """Where a train's env kwargs came from, for the message that refuses them."""
    if args.env_kwargs:
        return "--env-kwargs"
    if any(item.partition("=")[0].strip() == "env_kwargs" for item in args.overrides):
        return "--set env_kwargs"
    return f"--config {args.config}: env_kwargs" if args.config else "env_kwargs"


def _finished(run_dir: Path, config: Any, state: dict) -> bool:
    """Whether a resumed run would train no further: it wrote its result and its checkpoint
    is at the saved config's last update, or it stopped at a solve it still stops at (a
    config.toml given a larger budget resumes)."""
    from shire_dsl.io.runlog import read_json

    result = read_json(run_dir / rundir.RESULT_FILE)
    if result is None:
        return False
    if int(state.get("update", 0)) >= config.num_updates:
        return True
    from shire_dsl.ppo.solve import stops_at_solve

    return bool(config.stop_on_solve and stops_at_solve(
        config.solve_stop, bool(result.get("solved")), result.get("greedy_solved")))


def _resume(args: argparse.Namespace) -> int:
    from shire_dsl.io.runlog import load_checkpoint

    given = [flag for dest, flag in args.resume_conflicts.items()
             if getattr(args, dest) not in (None, [], False)]
    if given:
        raise UsageError(f"--resume continues with the run's saved config; drop {', '.join(given)}")
    run_dir = Path(args.resume)
    config = read_run(run_dir, flag="--resume", checkpoint=False)
    state = None
    if (run_dir / rundir.CHECKPOINT_FILE).is_file():
        state = load_checkpoint(run_dir / rundir.CHECKPOINT_FILE)  # whole, before the envs
    if state is not None and _finished(run_dir, config, state):
        raise UsageError(f"--resume {run_dir}: the run is finished ({rundir.RESULT_FILE} is "
                         "written and its budget or solve reached), so there is nothing to "
                         f"resume; to train longer, raise total_steps in {rundir.CONFIG_FILE} "
                         f"and resume, or start a new run: shire train --config "
                         f"{run_dir / rundir.CONFIG_FILE} --steps N --out NEW")
    if state is None:
        note(args, f"--resume {run_dir}: no checkpoint yet (the run stopped before its first), "
                   "so it starts from step 0 with its saved config")
    from shire_dsl.ppo.plan import PlanError, load_intuition

    try:
        aux = load_intuition(config.intuition, config.env_kwargs) if config.intuition else None
    except PlanError as exc:
        raise UsageError(str(exc)) from None
    return _train(config, aux, run_dir, resume=True, args=args)


def plan_train(args: argparse.Namespace) -> tuple[Any, Any]:
    """The resolved config and the intuition loss ``shire train ARGS`` runs with
    (``ppo.plan.plan_train``); nothing is trained or written."""
    from shire_dsl.ppo.plan import PlanError, TrainRequest, plan_train

    request = TrainRequest(args.config, args.hyperparams, args.hyperparams_key, args.intuition,
                           _gather_overrides(args))
    try:
        return plan_train(request)
    except PlanError as exc:
        raise UsageError(str(exc)) from None


def _train(config, aux, run_dir: Path, resume: bool, args: argparse.Namespace) -> int:
    from shire_dsl.ppo import Run

    rounding = config.rounding_note()
    if rounding and not resume:
        note(args, rounding)
    existed = run_dir.exists()
    try:  # bad combinations of config and env surface here, before any training
        run = Run(config, aux=aux, run_dir=run_dir, resume=resume, progress=not args.quiet)
    except (ValueError, FileExistsError) as exc:
        raise UsageError(str(exc)) from None
    try:
        run.loggers = _loggers(run, args)
    except BaseException:
        run.ppo.envs.close()
        if not resume:  # nothing trained: leave no run behind that --out would refuse
            _unmake(run, existed)
        raise
    try:
        with _stop_after_update(run):
            out = run.run()
    except KeyboardInterrupt:
        for log in run.loggers:
            log.close(interrupted=True)
        _say_where_it_stopped(run)
        return 130
    except BaseException:
        for log in run.loggers:
            log.close(interrupted=False)
        raise
    for log in run.loggers:
        log.finish(out.result)
    _print_result(run_dir, out.result)
    return 0


def _unmake(run, existed: bool) -> None:
    """Take back what a new run wrote before its first update: its folder if it made it,
    else the logs that mark the folder as holding a run."""
    import shutil

    for log in (run.writer, run.trust_writer, run.guide_writer, run.tb):
        if log is not None:
            log.close()
    if not existed:
        shutil.rmtree(run.run_dir, ignore_errors=True)
        return
    for name in (rundir.METRICS_FILE, rundir.TRUST_FILE, rundir.GUIDE_FILE):
        (run.run_dir / name).unlink(missing_ok=True)


def _loggers(run, args: argparse.Namespace) -> tuple:
    """The run's W&B log with --wandb (its config: the run's, and the intuition's text)."""
    if not args.wandb:
        return ()
    from shire_dsl.io.runlog import WandbLog

    c = run.config
    text = Path(c.intuition).read_text(encoding="utf-8") if c.intuition else None
    try:
        return (WandbLog(run.run_dir, {**c.model_dump(mode="json"), "intuition_text": text},
                         args.wandb_project, group=args.wandb_group, quiet=args.quiet),)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


@contextlib.contextmanager
def _stop_after_update(run) -> Iterator[None]:
    """The first Ctrl-C asks the run to stop once the update in progress is whole (it
    checkpoints there); a second one stops at once. Signals reach the main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def first(signum, frame) -> None:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        run.request_stop()
        text = "\nshire train: stopping after this update, with a checkpoint (Ctrl-C again stops at once)\n"
        try:  # os.write: a signal handler must not re-enter the buffered stream the loop writes
            os.write(sys.stderr.fileno(), text.encode())
        except (AttributeError, OSError, ValueError):  # not a file (a test's capture)
            sys.stderr.write(text)

    previous = signal.signal(signal.SIGINT, first)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _say_where_it_stopped(run) -> None:
    """After a Ctrl-C: the update the checkpoint holds, and the command that continues."""
    from shire_dsl.io.fsio import DamagedFile
    from shire_dsl.io.runlog import load_checkpoint

    d = run.run_dir
    ckpt = d / rundir.CHECKPOINT_FILE
    try:
        state = load_checkpoint(ckpt)
    except (FileNotFoundError, DamagedFile):
        print(f"shire train: stopped before the first checkpoint; start it again with: "
              f"shire train --resume {d} (from step 0)", file=sys.stderr)
        return
    lost = run.ppo.update_idx - int(state["update"])
    print(f"shire train: stopped at update {state['update']} ({state['global_step']:,} steps), "
          f"saved in {ckpt}" + (f" ({lost} later update(s) lost)" if lost > 0 else "")
          + f"; continue with: shire train --resume {d}", file=sys.stderr)


def _print_result(run_dir: Path, r: dict) -> None:
    print(f"run: {run_dir}")
    if r["solved_reward"] is None:
        print("solved: not checked: this env has no Solved State Reward (give --solved-reward R)")
    elif r["solved"]:
        ev = r["solve_eval"]
        print(f"solved: yes, at {r['steps_to_solve']:,} steps ({r['seconds_to_solve']:.1f} s); "
              f"eval {ev['mean']:.2f} +/- {ev['std']:.2f} over {ev['episodes']} episodes "
              f">= {r['solved_reward']:g}")
    else:
        print(f"solved: no (SSR {r['solved_reward']:g}, {r['solve_checks']} checks) "
              f"after {r['total_steps']:,} steps")
    if r.get("greedy_solved") is not None:  # the greedy check: the paper's "solved"
        if r["greedy_solved"]:
            ev, held = r["greedy_solve_eval"], r.get("greedy_held")
            print(f"greedy: solved at {r['greedy_steps_to_solve']:,} steps; "
                  f"{ev['episodes']} greedy episodes {ev['mean']:.2f} >= {r['solved_reward']:g}"
                  + ("" if held is None else f"; held in {held:.0%} of the later checks")
                  + f" ({r['greedy_checks']} checks, {r['greedy_eval_steps']:,} eval steps, "
                  "not counted)")
        else:
            print(f"greedy: not solved in {r['greedy_checks']} checks "
                  f"({r['greedy_eval_steps']:,} eval steps, not counted)")
    if r["final_eval"]:
        fe = r["final_eval"]
        print(f"final eval: {fe['mean']:.2f} +/- {fe['std']:.2f} over {fe['episodes']} episodes")
