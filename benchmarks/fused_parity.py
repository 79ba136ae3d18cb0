"""Does the fused update learn the same? metrics.csv of the fused update (the default,
``fused_update = true``: ppo/head.py, the step without autograd) against the plain autograd
update, each env with its preset, seeds 0-2, vanilla and with its shipped intuition (trust
advantage, as benchmarks/throughput.py measures it): CartPole-v1, LunarLander-v3
(three action nodes), Taxi-v4 (one-hot observations) and Swimmer-v5 (Box actions: the
Gaussian head, autograd both ways), 8192 steps each.

Each pair of runs is compared column by column: counters (steps, episodes, updates)
exactly, every other number within ``--rtol`` / ``--atol`` (float rounding: the two
compute the same sums in a different order). The run with the fused update is kept as the
default only if every pair agrees.

Usage::

    python benchmarks/fused_parity.py            # prints one line per pair, then the verdict
    python benchmarks/fused_parity.py --envs CartPole-v1 --seeds 1

The last line is ``parity=<yes|no> pairs=<n> max_rel_diff=<..> worst=<column>``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import shire_dsl  # noqa: E402
from shire_dsl.io.runlog import read_metrics  # noqa: E402
from shire_dsl.ppo import Run, resolve_config  # noqa: E402

# env -> (its shipped intuition, steps per run)
ENVS = {"CartPole-v1": ("cartpole.intuit", 8192), "LunarLander-v3": ("lunarlander.intuit", 8192),
        "Taxi-v4": ("taxi.intuit", 8192), "Swimmer-v5": ("swimmer.intuit", 8192)}
EXACT = ("update", "steps", "episodes")
SKIP = ("wall", "sps", "time", "elapsed")  # timings, not learning


def metrics(run_dir: Path, env_id: str, seed: int, steps: int, fused: bool, aux
            ) -> list[dict[str, str]]:
    extra = {"intuition_trust": "advantage"} if aux is not None else {}
    cfg = resolve_config(env_id, overrides=dict(
        total_steps=steps, seed=seed, final_eval_episodes=0, fused_update=fused, **extra))
    Run(cfg, aux=aux, run_dir=run_dir).run()
    return read_metrics(run_dir / "metrics.csv")


def compare(a: list[dict[str, str]], b: list[dict[str, str]], rtol: float, atol: float
            ) -> tuple[bool, float, str]:
    """(every value agrees, the largest relative difference, its column)."""
    ok, worst, where = len(a) == len(b), 0.0, ""
    for ra, rb in zip(a, b, strict=False):
        for key, va in ra.items():
            vb = rb.get(key, "")
            if any(s in key for s in SKIP) or (va == "" and vb == ""):
                continue
            if key in EXACT:
                ok &= va == vb
                continue
            x, y = float(va or "nan"), float(vb or "nan")
            if math.isnan(x) and math.isnan(y):
                continue
            rel = abs(x - y) / max(abs(x), abs(y), 1e-30)
            if rel > worst:
                worst, where = rel, key
            ok &= math.isclose(x, y, rel_tol=rtol, abs_tol=atol)
    return ok, worst, where


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=None, help="steps per run (default: ENVS's)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--envs", nargs="+", choices=list(ENVS), default=list(ENVS))
    p.add_argument("--rtol", type=float, default=1e-3)
    p.add_argument("--atol", type=float, default=1e-6)
    args = p.parse_args(argv)
    verdict, worst, where, pairs = True, 0.0, "", 0
    with tempfile.TemporaryDirectory() as tmp:
        for env_id, seed in ((e, s) for e in args.envs for s in range(args.seeds)):
            file, steps = ENVS[env_id]
            aux = shire_dsl.load(REPO / "intuitions" / file)
            for name, a in (("vanilla", None), ("intuition", aux)):
                runs = [metrics(Path(tmp) / f"{env_id}-{name}-{seed}-{f}", env_id, seed,
                                args.steps or steps, f, a) for f in (False, True)]
                ok, rel, col = compare(*runs, args.rtol, args.atol)
                pairs += 1
                verdict &= ok
                if rel > worst:
                    worst, where = rel, col
                last = runs[1][-1]
                print(f"{env_id} seed {seed} {name:<9}: {'same' if ok else 'DIFFERENT'} over {len(runs[0])} "
                      f"updates (largest relative difference {rel:.2e} in {col or '-'}; "
                      f"final ep_return_mean {last.get('ep_return_mean')})", flush=True)
    print(f"parity={'yes' if verdict else 'no'} pairs={pairs} max_rel_diff={worst:.2e} "
          f"worst={where or '-'}")
    return 0 if verdict else 1


if __name__ == "__main__":
    sys.exit(main())
