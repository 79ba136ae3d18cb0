"""Where one PPO iteration's time goes: the top costs of a few iterations at a throughput
setting (benchmarks/throughput.py's), under torch.profiler (operators, self CPU time) and
cProfile (Python functions, own time).

Usage::

    python benchmarks/profile_iteration.py                      # Zoo CartPole, plain PPO
    python benchmarks/profile_iteration.py --setting sb3-defaults --intuition

Prints two tables of ``--top`` rows each: the operators torch.profiler saw (self CPU time,
calls, µs per call) and the Python functions cProfile saw (own time, calls), then the
iteration's thread CPU time without a profiler, the best of a few rounds.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
for path in (REPO, REPO / "benchmarks"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import throughput  # noqa: E402

from shire_dsl.ppo import PPO  # noqa: E402
from shire_dsl.ppo.run import intuition_step  # noqa: E402


def build(setting: str, with_intuition: bool) -> PPO:
    torch.set_num_threads(1)
    if not with_intuition:
        return PPO(throughput.our_config(setting, 10**9, 0))
    aux = throughput.cartpole_intuition()[0]
    cfg = throughput.our_config(setting, 10**9, 0, intuition_trust=throughput.TRUST)
    return PPO(*intuition_step(cfg, aux))


def torch_table(ppo: PPO, iterations: int, top: int) -> str:
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(iterations):
            ppo.iterate()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=top)


def python_table(ppo: PPO, iterations: int, top: int) -> str:
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(iterations):
        ppo.iterate()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    text = out.getvalue()
    return text[text.index("ncalls") - 3:] if "ncalls" in text else text


def iteration_us(ppo: PPO, iterations: int, rounds: int = 5) -> float:
    best = float("inf")
    for _ in range(rounds):
        t = time.thread_time()
        for _ in range(iterations):
            ppo.iterate()
        best = min(best, (time.thread_time() - t) / iterations)
    return 1e6 * best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setting", choices=list(throughput.SETTINGS), default="zoo-cartpole")
    ap.add_argument("--intuition", action="store_true",
                    help="with the compiled cartpole.intuit (trust advantage)")
    ap.add_argument("--iterations", type=int, default=None,
                    help="iterations profiled (default: 20 Zoo, 2 at SB3's defaults)")
    ap.add_argument("--top", type=int, default=10)
    args = ap.parse_args(argv)
    n = args.iterations or (20 if args.setting == "zoo-cartpole" else 2)
    ppo = build(args.setting, args.intuition)
    for _ in range(3):  # warm-up: allocator, first-call costs
        ppo.iterate()
    print(f"{args.setting}{' + intuition' if args.intuition else ''}: {n} iterations, "
          f"{ppo.config.n_epochs * -(-ppo.config.rollout_size // ppo.config.batch_size)} "
          f"minibatches each")
    print("\ntorch.profiler, operators by self CPU time:")
    print(torch_table(ppo, n, args.top))
    print("cProfile, Python functions by own time:")
    print(python_table(ppo, n, args.top))
    print(f"iteration: {iteration_us(ppo, n) / 1e3:.2f} ms thread CPU time (best of 5 rounds "
          f"of {n}, no profiler)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
