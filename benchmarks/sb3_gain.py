"""Steps to solve with Stable-Baselines3's own PPO, vanilla vs PPO + an intuition (shire_dsl.sb3).

Both variants run RL Baselines3 Zoo's tuned PPO hyperparameters for the env (from
examples/sb3_zoo/ppo.yml, the Zoo's hyperparams/ppo.yml entries), the same seeds and the
same budget; they differ only in the policy (``MlpPolicy`` vs ``IntuitionPolicy`` with the
intuition's own coefficient) and the ``IntuitionCallback``. Variants: ``vanilla``, ``shire``
(the paper's constant pull, trust off) and ``shire_trust`` (per-evidence-row trust, the
adapter's default); ``--variants`` picks (default: vanilla and shire).

"Solved" is the project's protocol (the in-house trainer's check, shire_dsl/ppo/solve.py): once the mean
return of the last 100 training episodes reaches the Solved State Reward, 100 deterministic
evaluation episodes (observation normaliser frozen) must also average at least it; a
failed check is retried after 10 more training episodes. Steps to solve is the step count
at the confirming check. An unsolved run counts as its budget (a lower bound) and is marked.

The gain is 100 * (1 - median_shire / median_vanilla), with a 95 % BCa bootstrap interval
(scipy.stats.bootstrap, variants resampled independently; the percentile interval where
BCa degenerates), plus IQMs and the probability of improvement P(shire < vanilla).

Each finished run is appended to ``--runs`` (JSON lines) and skipped when the script is
run again, so a long MountainCar grid can be resumed or reported part way::

    python benchmarks/sb3_gain.py                       # both envs, 5 seeds, sequential
    python benchmarks/sb3_gain.py --envs cartpole --workers 2
    python benchmarks/sb3_gain.py --envs cartpole --variants shire_trust
    python benchmarks/sb3_gain.py --report-only         # tables from the runs file

The last line printed is ``sb3_cartpole_gain_pct=.. sb3_mountaincar_gain_pct=..``, the gain of
``shire`` (nan for an env with no finished pair). Needs ``pip install -e .[sb3]`` (scipy comes with it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

# env key -> (env id, intuition, solved state reward, budget in env steps)
ENVS = {
    "cartpole": ("CartPole-v1", "intuitions/cartpole_angvel.intuit", 500.0, 100_000),
    "mountaincar": ("MountainCar-v0", "intuitions/mountaincar.intuit", -110.0, 1_000_000),
}
# variant -> the IntuitionCallback's trust (None: vanilla). "shire" is the paper's constant
# pull; "shire_trust" adds per-evidence-row trust (the intuition's default, compiler.trust).
VARIANTS = {"vanilla": None, "shire": "off", "shire_trust": "advantage"}
DEFAULT_VARIANTS = ("vanilla", "shire")
ZOO_FILE = REPO / "examples" / "sb3_zoo" / "ppo.yml"
RUNS = REPO / "benchmarks" / "results" / "sb3_gain_runs.jsonl"
EVAL_EPISODES, WINDOW, RECHECK = 100, 100, 10


def zoo_hyperparameters(env_id: str) -> dict:
    """The Zoo entry for ``env_id``: PPO kwargs, n_envs, normalize (policy entries dropped)."""
    import yaml

    params = dict(yaml.safe_load(ZOO_FILE.read_text())[env_id])
    for key in ("policy", "policy_kwargs", "callback", "n_timesteps"):
        params.pop(key, None)
    for key in ("learning_rate", "clip_range"):  # the Zoo's "lin_X": X * progress remaining
        value = params.get(key)
        if isinstance(value, str) and value.startswith("lin_"):
            start = float(value[4:])
            params[key] = _Linear(start)
    return params


class _Linear:
    """A picklable linear schedule (SB3 calls it with the progress remaining, 1 -> 0)."""

    def __init__(self, start: float):
        self.start = start

    def __call__(self, progress_remaining: float) -> float:
        return self.start * progress_remaining


def run_one(env_key: str, variant: str, seed: int) -> dict:
    """Train one run to its solve (or budget); return its record."""
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize, sync_envs_normalization

    env_id, intuition, ssr, budget = ENVS[env_key]
    params = zoo_hyperparameters(env_id)
    n_envs = params.pop("n_envs", 1)
    normalize = params.pop("normalize", False)
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    eval_env = make_vec_env(env_id, n_envs=10, seed=10_000 + seed)
    if normalize:
        env = VecNormalize(env, gamma=params.get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)

    class Solve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.steps, self.checks, self.episodes_at_check = None, 0, -RECHECK
            self.episodes = 0

        def _on_step(self) -> bool:
            self.episodes += int(np.sum(self.locals["dones"]))
            buf = self.model.ep_info_buffer
            if len(buf) < WINDOW or np.mean([e["r"] for e in buf]) < ssr:
                return True
            if self.episodes - self.episodes_at_check < RECHECK:
                return True
            self.checks += 1
            self.episodes_at_check = self.episodes
            if normalize:
                sync_envs_normalization(self.training_env, eval_env)
            mean, _ = evaluate_policy(self.model, eval_env, EVAL_EPISODES, deterministic=True)
            if mean >= ssr:
                self.steps = self.num_timesteps
                return False
            return True

    solve = Solve()
    callbacks: list = [solve]
    kwargs = dict(seed=seed, device="cpu", verbose=0, **params)
    trust = VARIANTS[variant]
    if trust is not None:
        from shire_dsl.sb3 import IntuitionCallback, IntuitionPolicy

        model = PPO(IntuitionPolicy, env, policy_kwargs=dict(intuition=str(REPO / intuition)),
                    **kwargs)
        callbacks.insert(0, IntuitionCallback(trust=trust, agreement=False))
    else:
        model = PPO("MlpPolicy", env, **kwargs)
    t0 = time.perf_counter()
    model.learn(budget, callback=CallbackList(callbacks))
    return dict(env=env_key, variant=variant, trust=trust, seed=seed, solved=solve.steps is not None,
                steps=solve.steps if solve.steps is not None else model.num_timesteps,
                budget=budget, checks=solve.checks, seconds=round(time.perf_counter() - t0, 1))


def _read_runs(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _append(path: Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _iqm(x: np.ndarray) -> float:
    x = np.sort(x)
    n = len(x)
    lo, hi = math.floor(n * 0.25), math.ceil(n * 0.75)
    return float(np.mean(x[lo:hi])) if hi > lo else float(np.mean(x))


def gain_with_interval(vanilla: np.ndarray, shire: np.ndarray,
                       seed: int = 0) -> tuple[float, float, float, str]:
    """Gain in %, 95 % interval (BCa, else percentile), and the method used."""
    from scipy.stats import bootstrap

    def gain(v, s, axis=-1):
        return 100.0 * (1.0 - np.median(s, axis=axis) / np.median(v, axis=axis))

    point = float(gain(vanilla, shire))
    for method in ("BCa", "percentile"):
        try:
            res = bootstrap((vanilla, shire), gain, paired=False, vectorized=True, method=method,
                            n_resamples=10_000, confidence_level=0.95,
                            random_state=np.random.default_rng(seed))
        except Exception:  # a degenerate sample: try the next method
            continue
        lo, hi = res.confidence_interval
        if np.isfinite(lo) and np.isfinite(hi):
            return point, float(lo), float(hi), method
    return point, point, point, "none"


def report(runs: list[dict]) -> dict[str, float]:
    """Print each env's table; return the gain of "shire" per env (nan without a pair)."""
    gains: dict[str, float] = {}
    for env_key, (env_id, intuition, ssr, _) in ENVS.items():
        by = {v: {r["seed"]: r for r in runs if r["env"] == env_key and r["variant"] == v}
              for v in VARIANTS}
        gains[env_key] = float("nan")
        for variant in ("shire", "shire_trust"):
            seeds = sorted(set(by["vanilla"]) & set(by[variant]))
            if not seeds:
                continue
            print(f"\n{env_id} (SSR {ssr:g}): vanilla vs {variant} (trust {VARIANTS[variant]}, "
                  f"{intuition}); seeds with both runs: {seeds}")
            print(f"  {'seed':>4}  {'vanilla steps':>14}  {variant + ' steps':>18}")
            for s in seeds:
                cells = [f"{by[v][s]['steps']:>13,}{'' if by[v][s]['solved'] else '+'}"
                         for v in ("vanilla", variant)]
                print(f"  {s:>4}  {cells[0]:>14}  {cells[1]:>18}")
            v = np.array([by["vanilla"][s]["steps"] for s in seeds], dtype=float)
            sh = np.array([by[variant][s]["steps"] for s in seeds], dtype=float)
            solved = [sum(by[k][s]["solved"] for s in seeds) for k in ("vanilla", variant)]
            print(f"  solved: vanilla {solved[0]}/{len(seeds)}, {variant} {solved[1]}/{len(seeds)}"
                  "  (+: unsolved, counted at its budget)")
            print(f"  median: vanilla {np.median(v):,.0f}, {variant} {np.median(sh):,.0f};  "
                  f"IQM: vanilla {_iqm(v):,.0f}, {variant} {_iqm(sh):,.0f}")
            p_improve = float(np.mean([(a > b) + 0.5 * (a == b) for a in v for b in sh]))
            point, lo, hi, method = gain_with_interval(v, sh)
            print(f"  gain (fewer steps to solve, medians): {point:.1f} %  95 % CI [{lo:.1f}, "
                  f"{hi:.1f}] ({method}, {len(seeds)} seeds);  P({variant} < vanilla) = {p_improve:.2f}")
            if variant == "shire":
                gains[env_key] = point
    return gains


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", default="cartpole,mountaincar", help="comma-separated: cartpole, mountaincar")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only-seeds", metavar="S,S", help="run just these seeds, in this order "
                    "(to split a long grid over processes sharing one --runs file)")
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                    help=f"comma-separated, from {', '.join(VARIANTS)}")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--runs", type=Path, default=RUNS, help="JSON lines of finished runs (resumed)")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args(argv)
    try:
        import stable_baselines3  # noqa: F401
    except ModuleNotFoundError:
        print("sb3_gain.py needs Stable-Baselines3: pip install -e '.[sb3]'", file=sys.stderr)
        return 2
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    unknown = [e for e in envs if e not in ENVS]
    if unknown:
        print(f"unknown env {unknown[0]!r}; choose from {', '.join(ENVS)}", file=sys.stderr)
        return 2
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    if not variants or any(v not in VARIANTS for v in variants):
        print(f"--variants: choose from {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    os.chdir(REPO)
    if not args.report_only:
        done = {(r["env"], r["variant"], r["seed"]) for r in _read_runs(args.runs)}
        seeds = ([int(x) for x in args.only_seeds.split(",")] if args.only_seeds
                 else list(range(args.seeds)))
        todo = [(e, v, s) for e in envs for s in seeds for v in variants if (e, v, s) not in done]
        if args.workers <= 1:
            for job in todo:
                record = run_one(*job)
                _append(args.runs, record)
                print(json.dumps(record), flush=True)
        else:
            with ProcessPoolExecutor(args.workers) as pool:
                futures = [pool.submit(run_one, *job) for job in todo]
                for f in futures:
                    record = f.result()
                    _append(args.runs, record)
                    print(json.dumps(record), flush=True)
    gains = report(_read_runs(args.runs))
    print(" ".join(f"sb3_{k}_gain_pct={gains.get(k, float('nan')):.1f}" for k in ENVS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
