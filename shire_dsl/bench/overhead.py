"""Overhead per sample of the intuition loss: our compiled kernel against a per-sample
pgmpy query loop (the way the authors' released code computes it), in one run.

For each shipped intuition (or the files given), observations come from rollouts
of a random policy in the real environment (seeded). The policy is a real one: a 64-64
tanh MLP giving a Categorical (Discrete actions) or a Normal (Box actions).

ours     ``loss(prepare(obs), dist)`` forward and backward at batch sizes 64, 256 and
         2048: encoding, the table lookup of the rows, the policy side and the hinge, and the
         backward pass down to the policy's outputs (in training, ``prepare`` runs once per
         rollout, not per minibatch: this counts it every time). The MLP's own forward and backward are
         PPO's cost (shared with the PPO loss) and are not counted; the ``mlp`` column shows
         their size for scale.
pgmpy    per sample: encode the observation in Python (shire_dsl.compiler.reference, a
         plain-float evaluator) and run one ``VariableElimination.query`` for the joint of the
         action nodes given the abstract states: hard states as evidence, a soft state's
         memberships as pgmpy's virtual evidence (``io.bif.sample_evidence``), so that pgmpy
         answers the kernel's question on soft files too (pgmpy rebuilds its model for each
         virtual-evidence query, and that is counted). The inference object is built once. This
         does not depend on the batch size, so a subset of samples is timed (in five
         chunks; the median chunk) and reported per sample.

The table is printed, then, as the last line,
``overhead_us_per_sample=<ours at 2048, worst intuition> pgmpy_us_per_sample=<pgmpy for that
intuition> ratio=<pgmpy/ours>``. Run: ``python -m shire_dsl.bench.overhead [--threads 1]`` (or
``python benchmarks/overhead.py``, the same from a clone).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from shire_dsl import registry
from shire_dsl.compiler.reference import encode_sample
from shire_dsl.guide import load
from shire_dsl.io.bif import query_row, sample_evidence, to_pgmpy


def rollout_observations(env_id: str, n: int, seed: int) -> np.ndarray:
    import gymnasium as gym

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    while len(out) < n:
        out.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.asarray(out)


class Policy(torch.nn.Module):
    def __init__(self, intuition, seed: int):
        super().__init__()
        torch.manual_seed(seed)
        env = intuition.checked.env
        self.discrete_obs = env.obs_kind == "discrete"
        self.n_obs = env.obs_n
        self.box = intuition.ir.is_box_action
        n_out = intuition.ir.n_actions
        self.net = torch.nn.Sequential(
            torch.nn.Linear(env.obs_n, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64),
            torch.nn.Tanh(), torch.nn.Linear(64, n_out))
        self.log_std = torch.nn.Parameter(torch.full((n_out,), -0.5))

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        if self.discrete_obs:
            return torch.nn.functional.one_hot(obs.long(), self.n_obs).float()
        return obs.float()

    def dist(self, out: torch.Tensor):
        if self.box:
            return torch.distributions.Normal(out, self.log_std.exp().expand_as(out),
                                              validate_args=False)
        return torch.distributions.Categorical(logits=out, validate_args=False)


def median_time(fn, min_time: float, min_reps: int) -> float:
    """Median seconds per call of ``fn`` (which times itself and returns seconds)."""
    for _ in range(10):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or time.perf_counter() - start < min_time:
        times.append(fn())
    return statistics.median(times)


def time_ours(intuition, policy: Policy, obs: torch.Tensor, args) -> tuple[float, float]:
    feats = policy.features(obs)

    def one() -> float:
        out = policy.net(feats).detach().requires_grad_()  # the policy's output, a leaf
        dist = policy.dist(out)
        t0 = time.perf_counter()
        intuition.loss(intuition.prepare(obs, out.dtype), dist).backward()
        return time.perf_counter() - t0

    def mlp() -> float:
        t0 = time.perf_counter()
        out = policy.net(feats)
        out.sum().backward()
        return time.perf_counter() - t0

    return median_time(one, args.min_time, args.min_reps), median_time(mlp, args.min_time,
                                                                         args.min_reps)


def pgmpy_inference(intuition):
    """pgmpy's ``VariableElimination`` over the intuition's net, built once."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        from pgmpy.inference import VariableElimination
    return VariableElimination(to_pgmpy(intuition.ir))


def pgmpy_q(intuition, inference, row) -> np.ndarray:
    """q(c | s) of one raw observation, as the authors' loop computes it: the Python encoding,
    then one pgmpy query (hard evidence, or virtual evidence for the soft states)."""
    ir = intuition.ir
    sample = encode_sample(intuition.checked, row.tolist() if np.ndim(row) else int(row))
    if sample.indices is not None:
        hard = {s.name: s.states[i] for s, i in zip(ir.states, sample.indices, strict=True)}
        return query_row(ir, inference, hard)
    return query_row(ir, inference, *sample_evidence(ir, sample.memberships))


def time_pgmpy(intuition, obs: np.ndarray, n: int) -> tuple[float, float]:
    """(seconds per sample, largest |q_pgmpy - q_ours| over the timed samples)."""
    inference = pgmpy_inference(intuition)
    rows = obs[:n]
    results = []
    chunk_times = []  # per-sample seconds of each chunk: the median resists load bursts
    chunk = max(1, len(rows) // 5)
    for start in range(0, len(rows), chunk):
        t0 = time.perf_counter()
        for row in rows[start:start + chunk]:
            results.append(pgmpy_q(intuition, inference, row))
        chunk_times.append((time.perf_counter() - t0) / len(rows[start:start + chunk]))
    per_sample = statistics.median(chunk_times)
    ours = intuition.q(torch.as_tensor(rows), torch.float64).numpy()
    return per_sample, float(np.abs(np.stack(results) - ours).max())


def _rows_of(path: Path, batch_sizes: list[int], args: argparse.Namespace):
    """Time one intuition at each batch size; print and yield (batch, ours, pgmpy) µs/sample."""
    it = load(path)
    raw = rollout_observations(it.env_id, max(batch_sizes), args.seed)
    pgmpy_s, max_err = time_pgmpy(it, raw, args.pgmpy_samples)
    assert max_err < 1e-9, f"{path}: pgmpy and the kernel disagree by {max_err}"
    policy = Policy(it, args.seed)
    for b in batch_sizes:
        obs = torch.as_tensor(raw[:b])
        obs = obs.long() if it.checked.env.obs_kind == "discrete" else obs.float()
        ours_s, mlp_s = time_ours(it, policy, obs, args)
        ours_us, pgmpy_us = ours_s / b * 1e6, pgmpy_s * 1e6
        print(f"{path.stem:<28} {it.env_id:<15} {b:>6} {ours_s * 1e6:>13.1f} {ours_us:>15.4f} "
              f"{mlp_s / b * 1e6:>14.4f} {pgmpy_us:>16.1f} {pgmpy_us / ours_us:>8.0f}", flush=True)
        yield b, ours_us, pgmpy_us


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="*", help="intuition files (default: the shipped ones)")
    parser.add_argument("--batch-sizes", default="64,256,2048")
    parser.add_argument("--pgmpy-samples", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    parser.add_argument("--min-time", type=float, default=0.5, help="seconds timed per cell")
    parser.add_argument("--min-reps", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE",
                        help="also write µs/sample at the largest batch, per intuition file, as JSON "
                             "(what `shire bench` turns into table2.md)")
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    batch_sizes = [int(b) for b in args.batch_sizes.split(",")]
    paths = [Path(p) for p in args.paths] or [registry.intuition_path(n) for n in registry.shipped()]
    print(f"# overhead per sample, torch {torch.__version__}, {args.threads} thread(s), "
          f"{platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"# ours: loss(prepare(obs), dist) forward+backward (median of >= {args.min_reps} calls); "
          f"pgmpy: Python encode + one VariableElimination query per sample "
          f"({args.pgmpy_samples} samples)")
    header = (f"{'intuition':<28} {'env':<15} {'batch':>6} {'ours us/call':>13} "
              f"{'ours us/sample':>15} {'mlp us/sample':>14} {'pgmpy us/sample':>16} "
              f"{'ratio':>8}")
    print(header)
    print("-" * len(header))
    worst: tuple[float, float, str] | None = None
    ratios: list[tuple[float, str]] = []
    record: dict[str, dict[str, float]] = {"ours_us_per_sample": {}, "pgmpy_us_per_sample": {}}
    for path in paths:
        for b, ours_us, pgmpy_us in _rows_of(path, batch_sizes, args):
            if b == max(batch_sizes):
                if worst is None or ours_us > worst[0]:
                    worst = (ours_us, pgmpy_us, path.stem)
                ratios.append((pgmpy_us / ours_us, path.stem))
                record["ours_us_per_sample"][path.name] = ours_us
                record["pgmpy_us_per_sample"][path.name] = pgmpy_us
    assert worst is not None
    ours_us, pgmpy_us, name = worst
    low, low_name = min(ratios)
    print(f"# batch {max(batch_sizes)}: slowest kernel {name}; smallest ratio {low:.0f} ({low_name})")
    print(f"overhead_us_per_sample={ours_us:.4f} pgmpy_us_per_sample={pgmpy_us:.1f} "
          f"ratio={pgmpy_us / ours_us:.0f}")
    if args.json:
        record["batch"] = max(batch_sizes)
        Path(args.json).write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
