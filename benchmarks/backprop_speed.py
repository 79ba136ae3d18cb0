"""What the update without autograd (ppo/backprop.py) buys in whole runs: our PPO on
CartPole-v1 in throughput.py's two settings, with the closed-form step (the default) and
with the networks' backward left to autograd (the head still fused), in interleaved pairs.

    python benchmarks/backprop_speed.py [--pairs 5]

Prints, per setting, the wall-time ratio autograd / closed form of each pair and their
median; the last line is ``speedup_defaults=<..> speedup_zoo=<..>``. The learning is the same
to the last bit (benchmarks/fused_parity.py; tests/ppo/test_head.py).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import throughput  # noqa: E402

from shire_dsl.ppo import Run  # noqa: E402

STEPS = {"sb3-defaults": 16384, "zoo-cartpole": 32768}


def timed(setting: str, closed: bool, seed: int, steps: int) -> float:
    run = Run(throughput.our_config(setting, steps, seed))
    if not closed:
        run.ppo.loss.layers = None  # the networks' backward through autograd
    t = time.perf_counter()
    run.run()
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=5)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    medians = {}
    for setting, steps in STEPS.items():
        timed(setting, True, 0, 2048)  # untimed warm-up of both
        timed(setting, False, 0, 2048)
        ratios = []
        for r in range(args.pairs):
            order = (True, False) if r % 2 == 0 else (False, True)
            t = {closed: timed(setting, closed, r, steps) for closed in order}
            ratios.append(t[False] / t[True])
        medians[setting] = statistics.median(ratios)
        print(f"{setting} ({steps} steps): autograd / closed form per pair "
              + " ".join(f"{x:.3f}" for x in ratios) + f"; median {medians[setting]:.3f}")
    print(f"speedup_defaults={medians['sb3-defaults']:.2f} speedup_zoo={medians['zoo-cartpole']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
