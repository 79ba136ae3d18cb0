"""Training throughput of our PPO vs Stable-Baselines3's PPO on CartPole-v1, and the cost of
the intuition loss. ``--parity``: steps-to-solve over seeds, ours vs SB3.

Both run single-threaded torch on CPU with identical hyperparameters, for the same number
of environment steps, in two settings: SB3's defaults (1 env x 2048 steps, 10 epochs,
minibatch 64) and RL Baselines3 Zoo's tuned CartPole settings (8 envs x 32 steps,
minibatch 256, 20 epochs, gamma 0.98, lambda 0.8, linear lr 1e-3 and clip 0.2). Only
training is timed (models and envs are built first; one untimed warm-up run each).
Runs alternate between implementations; throughputs are medians of ``--repeats`` runs and
the intuition's overhead is the median of as many interleaved on/off pairs.

Usage::

    python benchmarks/throughput.py                # table, then the summary line
    python benchmarks/throughput.py --parity       # steps-to-solve, 5 seeds each
    python benchmarks/throughput.py --json out.json

One line per setting, then as the last line
``ratio_defaults=<..> ratio_zoo=<..> intuition_share_pct=<..>``: our speed over SB3's in each
setting, and the intuition's in-process share of an iteration (thread CPU time, see
``breakdown``) in the worse of the two. The load average before and after is printed, since
the machine's other work slows both implementations, not alike.
SB3 is a benchmark-only dependency (``pip install -e .[bench]``); without it the script says
so and measures ours and the overhead only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from shire_dsl.ppo import PPO, Run, resolve_config  # noqa: E402
from shire_dsl.ppo.head import head_grad  # noqa: E402
from shire_dsl.ppo.losses import minibatches as make_minibatches  # noqa: E402
from shire_dsl.ppo.optim import clip_grad_norm_  # noqa: E402
from shire_dsl.ppo.run import intuition_step  # noqa: E402

ENV = "CartPole-v1"

# name -> (our config keys, SB3 PPO kwargs); the two columns say the same thing.
SETTINGS = {
    "sb3-defaults": (
        dict(num_envs=1, num_steps=2048, batch_size=64, n_epochs=10, gamma=0.99,
             gae_lambda=0.95, learning_rate=3e-4, anneal_lr=False, clip_coef=0.2,
             anneal_clip=False, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5),
        dict(n_envs=1, n_steps=2048, batch_size=64, n_epochs=10, gamma=0.99, gae_lambda=0.95,
             learning_rate=3e-4, clip_range=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5),
    ),
    "zoo-cartpole": (
        dict(num_envs=8, num_steps=32, batch_size=256, n_epochs=20, gamma=0.98,
             gae_lambda=0.8, learning_rate=1e-3, anneal_lr=True, clip_coef=0.2,
             anneal_clip=True, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5),
        dict(n_envs=8, n_steps=32, batch_size=256, n_epochs=20, gamma=0.98, gae_lambda=0.8,
             learning_rate="lin_1e-3", clip_range="lin_0.2", ent_coef=0.0, vf_coef=0.5,
             max_grad_norm=0.5),
    ),
}


def cartpole_intuition() -> tuple[object, str]:
    import shire_dsl

    return (shire_dsl.load(REPO / "intuitions" / "cartpole.intuit"),
            f"compiled intuitions/cartpole.intuit, trust {TRUST}")


def sb3_available() -> bool:
    try:
        import stable_baselines3  # noqa: F401
    except ModuleNotFoundError:
        return False
    return True


SB3_MISSING = ("stable-baselines3 is not installed, so there is nothing to compare against: "
               "pip install 'shire-dsl[bench]' (or pip install stable-baselines3). "
               "Measuring ours and the intuition's overhead only; sb3_sps and ratio are nan.")


# -- SB3 ---------------------------------------------------------------------------------
def _sb3_kwargs(kw: dict) -> dict:
    out = dict(kw)
    for key in ("learning_rate", "clip_range"):
        v = out.get(key)
        if isinstance(v, str) and v.startswith("lin_"):
            base = float(v[4:])
            out[key] = lambda progress, base=base: progress * base
    return out


def make_sb3(setting: str, seed: int, callback_factory=None):
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.env_util import make_vec_env

    kw = _sb3_kwargs(SETTINGS[setting][1])
    env = make_vec_env(ENV, n_envs=kw.pop("n_envs"), seed=seed)
    return SB3PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kw)


def time_sb3(setting: str, steps: int, seed: int) -> float:
    model = make_sb3(setting, seed)
    t = time.perf_counter()
    model.learn(steps)
    return time.perf_counter() - t


# -- ours --------------------------------------------------------------------------------
# Throughput is training alone: no solve checks (their 100 evaluation episodes run only
# once a policy is good, so a run that learns faster, with the intuition, would pay for
# evaluations the other does not) and no final evaluation.
NO_SOLVE_CHECK = 1e12


def our_config(setting: str, steps: int, seed: int, **extra):
    return resolve_config(ENV, overrides=dict(
        SETTINGS[setting][0], total_steps=steps, seed=seed, final_eval_episodes=0,
        solved_reward=NO_SOLVE_CHECK, greedy_every=0, **extra))


# The intuition's runs use `trust advantage` (cartpole.intuit itself says `trust off`): the
# per-row kind with the most once-per-rollout work, and one that keeps pulling, so every
# timed update carries the intuition term. Under the default `returns` this file would get
# no pull (its probe is no better than random), which would time no intuition at all.
TRUST = "advantage"


def time_ours(setting: str, steps: int, seed: int, aux=None, cpu: list | None = None) -> float:
    """Wall seconds of one training run; its process CPU seconds appended to ``cpu``."""
    extra = {"intuition_trust": TRUST} if aux is not None else {}
    run = Run(our_config(setting, steps, seed, **extra), aux=aux)
    t, c = time.perf_counter(), time.process_time()
    run.run()
    if cpu is not None:
        cpu.append(time.process_time() - c)
    return time.perf_counter() - t


# -- where the intuition's time goes ---------------------------------------------------------
def _cpu_us(fn, reps: int, rounds: int = 7) -> float:
    """Thread CPU microseconds per call of ``fn``: the best of ``rounds`` rounds of ``reps``
    calls (the best round is the one least disturbed by the machine's other work)."""
    return _cpu_us_interleaved([fn], reps, rounds)[0]


def _cpu_us_interleaved(fns, reps: int, rounds: int = 7) -> list[float]:
    """``_cpu_us`` for several functions at once, their rounds interleaved (a, b, a, b, ...)
    so that a drift of the machine (its clock, a neighbour's load) during the measurement
    touches each alike; the best round of each."""
    for fn in fns:
        for _ in range(max(3, reps // 10)):
            fn()
    best = [math.inf] * len(fns)
    for r in range(rounds):
        order = range(len(fns)) if r % 2 == 0 else reversed(range(len(fns)))
        for i in order:
            t = time.thread_time()
            for _ in range(reps):
                fns[i]()
            best[i] = min(best[i], (time.thread_time() - t) / reps)
    return [1e6 * b for b in best]


def breakdown(setting: str, aux) -> dict:
    """Where an iteration's time goes, on one real rollout of the setting: the rollout, the
    advantages, the update and its minibatch step piece by piece (forward, head, backward,
    optimiser), and the intuition's cost: the PPO update with and without the intuition term
    (same batch, same starting weights), the loss heads of one update with and without it,
    and the once-per-rollout work (rows, trust, agreement). In-process thread CPU time, so
    far less noisy than the wall-clock pairs; it leaves out what the intuition changes about
    the episodes themselves (how often envs reset)."""
    torch.set_num_threads(1)
    ppo = PPO(*intuition_step(our_config(setting, 10 * 2048, 0, intuition_trust=TRUST), aux))
    c = ppo.config
    ppo.collect_rollout()
    batch = ppo.compute_advantages([])
    raw = torch.from_numpy(ppo.raw_obs.reshape(c.rollout_size, *ppo.space.obs_shape))
    with torch.no_grad():
        rows = aux.prepare(raw)
    start = {k: v.clone() for k, v in ppo.policy.state_dict().items()}
    adam = ppo.optimizer.state_dict()  # and the optimizer's moments: every call starts alike
    output = ppo.policy_output(batch["actor_out"])
    trust = aux.new_trust(TRUST)

    def update(prepared, coef: float):
        def run() -> None:
            load()  # copies into the flat buffers: not the update's
            ppo.update_idx = 0
            ppo.update(batch, prepared, coef)
        return run

    def load() -> None:
        ppo.policy.load_state_dict(start)
        ppo.optimizer.load_state_dict(adam)

    def prepare() -> None:
        with torch.no_grad():
            aux.prepare(raw)

    def trust_step() -> None:
        trust.step(rows, raw, batch["actions"], batch["advantages"], output)

    def agreement() -> None:
        float(aux.agreement(rows, output))

    # The loss heads of one update alone (the policy's outputs fixed, no step), as the update
    # runs them: the rows prepared for the update, its minibatches, each one's head (the
    # closed-form value and gradient where the update runs without autograd, else the head
    # as an autograd node and its backward) and the terms' means at the end. Their
    # difference is what the intuition term itself adds to an update. The whole update's
    # difference also holds how the MLP's own ops cost on the weights the intuition leads to
    # (tanh's backward costs up to 1.6x on some values), which moves either way and is not
    # the intuition's work.
    ent = c.ent_coef > 0.0
    base = [1.0, c.vf_coef, -c.ent_coef if ent else 0.0]
    n = min(c.batch_size, c.rollout_size)
    with torch.no_grad():
        out0, value0 = ppo.policy.actor_out(batch["obs"][:n]), ppo.policy.value(batch["obs"][:n])
    loss = ppo.loss

    def heads(with_rows: bool):
        rng = np.random.default_rng(0)
        closed = loss.layers is not None  # the update's path: the head's gradient, no autograd

        def run() -> None:
            coefs = torch.tensor([*base, 0.1] if with_rows else base)  # an update's own
            r = loss.prepare_rows(rows, coefs, c.clip_coef, ent) if with_rows else None
            parts = []
            for m in make_minibatches(batch, r, c, rng):
                k = m.actions.shape[0]
                if closed:
                    with torch.no_grad():
                        parts.append(head_grad(out0[:k], value0[:k],
                                               loss.head_inputs(m, c.clip_coef, coefs, ent))[0])
                    continue
                out, value = out0[:k].detach().requires_grad_(), value0[:k].detach().requires_grad_()
                total, terms, _ = loss.fused_loss(m, out, value, c.clip_coef, coefs, ent)
                total.backward()
                parts.append(terms)
            loss.terms(parts)
        return run

    # One minibatch step of the plain update, piece by piece (its first minibatch)
    mb = next(make_minibatches(batch, None, c, np.random.default_rng(0)))
    coefs = torch.tensor(base)
    pieces: dict[str, float] = {}
    nets = loss.nets
    if nets is not None:
        actor, critic = nets
        with torch.no_grad():
            acts_out = actor.forward(mb.obs)
            crit_out = critic.forward(mb.obs)
            _, _, d_logits, d_value = head_grad(acts_out[0], crit_out[0].squeeze(-1),
                                                loss.head_inputs(mb, c.clip_coef, coefs, ent))

        def forward() -> None:
            with torch.no_grad():
                actor.forward(mb.obs)
                critic.forward(mb.obs)

        def head() -> None:
            with torch.no_grad():
                head_grad(acts_out[0], crit_out[0].squeeze(-1),
                          loss.head_inputs(mb, c.clip_coef, coefs, ent))

        def backward() -> None:
            with torch.no_grad():
                actor.backward(acts_out[1], d_logits)
                critic.backward(crit_out[1], d_value.unsqueeze(-1))

        def optimizer() -> None:
            clip_grad_norm_(ppo.flat_grad, c.max_grad_norm)
            ppo.optimizer.step()

        # the pieces one after another, as a step runs them: each one's fastest of 300 (the
        # least disturbed by the machine's other work, as the other timings here)
        fns = {"forward": forward, "head": head, "backward": backward, "optimizer": optimizer}
        laps: dict[str, list[float]] = {k: [] for k in fns}
        for _ in range(300):
            for name, fn in fns.items():
                t = time.thread_time_ns()
                fn()
                laps[name].append((time.thread_time_ns() - t) / 1e3)
        pieces = {k: min(v) for k, v in laps.items()}
        load()

    minibatches = c.n_epochs * math.ceil(c.rollout_size / c.batch_size)
    reps = 5 if setting == "sb3-defaults" else 20
    off = update(None, 0.0)
    on = update(rows, 0.1)
    t_load, t_off, t_on = _cpu_us_interleaved([load, off, on], reps, rounds=15)
    t_off, t_on = t_off - t_load, t_on - t_load
    u_off, u_on = _cpu_us_interleaved([heads(False), heads(True)], max(3, 2 * reps), rounds=15)
    h_off, h_on = u_off / minibatches, u_on / minibatches
    t_rollout = _cpu_us(ppo.collect_rollout, max(2, reps // 4))
    t_advantages = _cpu_us(lambda: ppo.compute_advantages([]), reps)
    per_rollout = {"prepare": _cpu_us(prepare, 200), "trust": _cpu_us(trust_step, 200),
                   "agreement": _cpu_us(agreement, 200)}
    iteration = t_rollout + t_off
    extra = (h_on - h_off) * minibatches + sum(per_rollout.values())
    return {
        "minibatches_per_update": minibatches,
        "update_us": t_off, "update_with_intuition_us": t_on,
        "update_diff_pct_of_iteration": 100.0 * (t_on - t_off) / iteration,
        "head_us": h_off, "head_with_intuition_us": h_on,
        "per_minibatch_us": h_on - h_off,
        "per_rollout_us": per_rollout, "rollout_us": t_rollout, "advantages_us": t_advantages,
        "step_us": t_off / minibatches, "step_pieces_us": pieces,
        "intuition_cpu_pct_of_iteration": 100.0 * extra / iteration,
    }


def print_breakdown(results: dict[str, dict]) -> None:
    print("\nwhere the time goes (thread CPU time, one real rollout, best of interleaved rounds):")
    for setting, b in results.items():
        r, sp = b["per_rollout_us"], b["step_pieces_us"]
        step = b["step_us"]
        pieces = "".join(f" {k} {v:.0f} +" for k, v in sp.items())
        rest = step - sum(sp.values())
        print(f"  {setting}: iteration {(b['rollout_us'] + b['update_us']) / 1e3:.2f} ms = rollout "
              f"{b['rollout_us'] / 1e3:.2f} ms + update {b['update_us'] / 1e3:.2f} ms "
              f"(advantages {b['advantages_us'] / 1e3:.2f} ms besides); a minibatch step "
              f"{step:.0f} us =" + (f"{pieces} rest {rest:.0f}" if sp else " (autograd)")
              + f" ({b['minibatches_per_update']} steps an update)")
        print(f"  {setting}: loss head {b['head_us']:.0f} -> {b['head_with_intuition_us']:.0f} us "
              f"per minibatch with the intuition term ({b['per_minibatch_us']:+.1f} us x "
              f"{b['minibatches_per_update']}); whole update {b['update_us'] / 1e3:.2f} -> "
              f"{b['update_with_intuition_us'] / 1e3:.2f} ms "
              f"({b['update_diff_pct_of_iteration']:+.1f} % of an iteration); "
              f"per rollout: rows {r['prepare']:.0f} us, trust {r['trust']:.0f} us, agreement "
              f"{r['agreement']:.0f} us; intuition = "
              f"{b['intuition_cpu_pct_of_iteration']:.1f} % of an iteration")


# -- throughput ----------------------------------------------------------------------------
def throughput(steps: int, repeats: int) -> dict:
    """Per setting, ``repeats`` rounds of (SB3, ours, ours + intuition), the last two in
    alternating order (ABBA) so that a drift of the machine's load favours neither. The
    overhead is the median over rounds of each round's own on/off ratio: the two runs of
    a pair are seconds apart, so a loaded machine shifts both alike."""
    torch.set_num_threads(1)
    load_before = os.getloadavg()
    have_sb3 = sb3_available()
    if not have_sb3:
        print(SB3_MISSING, file=sys.stderr)
    aux, aux_name = cartpole_intuition()
    print(f"intuition: {aux_name}")
    for setting in SETTINGS:  # untimed warm-up: imports, allocator, env registration
        if have_sb3:
            time_sb3(setting, 2048, 0)
        time_ours(setting, 2048, 0)
        time_ours(setting, 2048, 0, aux)
    results: dict[str, dict] = {}
    for setting in SETTINGS:
        times: dict[str, list[float]] = {"sb3": [], "ours": [], "ours+intuition": []}
        cpu: dict[str, list[float]] = {"ours": [], "ours+intuition": []}
        for r in range(repeats):
            if have_sb3:
                times["sb3"].append(time_sb3(setting, steps, r))
            pair = ((None, "ours"), (aux, "ours+intuition"))
            for a, key in (pair if r % 2 == 0 else pair[::-1]):
                times[key].append(time_ours(setting, steps, r, a, cpu[key]))
        med = {k: statistics.median(v) if v else math.nan for k, v in times.items()}
        pairs = [on / off - 1.0 for on, off in zip(times["ours+intuition"], times["ours"], strict=True)]
        overhead = statistics.median(pairs)
        cpu_overhead = statistics.median(
            on / off - 1.0 for on, off in zip(cpu["ours+intuition"], cpu["ours"], strict=True))
        ours_cfg = our_config(setting, steps, 0)
        samples_through_loss = ours_cfg.num_updates * ours_cfg.rollout_size * ours_cfg.n_epochs
        results[setting] = {
            "steps": ours_cfg.num_updates * ours_cfg.rollout_size,
            "sb3_s": med["sb3"], "ours_s": med["ours"], "ours_intuition_s": med["ours+intuition"],
            "sb3_sps": steps / med["sb3"], "ours_sps": steps / med["ours"],
            "ours_intuition_sps": steps / med["ours+intuition"],
            "ratio": med["sb3"] / med["ours"],
            "intuition_overhead_pct": 100.0 * overhead,
            "intuition_overhead_pct_per_pair": [100.0 * x for x in pairs],
            "intuition_cpu_overhead_pct": 100.0 * cpu_overhead,  # process CPU time, same pairs
            "intuition_us_per_sample": 1e6 * overhead * med["ours"] / samples_through_loss,
            "runs": times,
        }
    print()
    head = (f"{'setting':<14} {'steps':>7} {'SB3 sps':>9} {'ours sps':>9} {'ratio':>6} "
            f"{'ours+int sps':>13} {'int. overhead':>14} {'us/sample':>10}")
    print(head)
    print("-" * len(head))
    for setting, r in results.items():
        print(f"{setting:<14} {r['steps']:>7} {r['sb3_sps']:>9.0f} {r['ours_sps']:>9.0f} "
              f"{r['ratio']:>5.2f}x {r['ours_intuition_sps']:>13.0f} "
              f"{r['intuition_overhead_pct']:>13.1f}% {r['intuition_us_per_sample']:>10.2f}")
        print(f"{'':<14} wall overhead per pair: "
              + ", ".join(f"{x:+.1f}%" for x in r["intuition_overhead_pct_per_pair"])
              + f"; CPU-time overhead (median): {r['intuition_cpu_overhead_pct']:+.1f}%")
    parts = {setting: breakdown(setting, aux) for setting in SETTINGS}
    for setting, b in parts.items():
        results[setting]["breakdown"] = b
    print_breakdown(parts)
    print(f"(sps: median of {repeats} runs each; overhead: median of {repeats} interleaved on/off "
          f"pairs; torch threads = {torch.get_num_threads()}; us/sample = added time per sample "
          "passed through the loss, epochs included)")
    for setting, r in results.items():
        print(f"{setting}: ours_sps={r['ours_sps']:.0f} sb3_sps={r['sb3_sps']:.0f} "
              f"ratio={r['ratio']:.2f} intuition_overhead_pct={r['intuition_overhead_pct']:.1f}")
    share = max(b["intuition_cpu_pct_of_iteration"] for b in parts.values())
    load = os.getloadavg()
    print(f"load average (1, 5, 15 min): {load_before[0]:.2f} {load_before[1]:.2f} "
          f"{load_before[2]:.2f} before, {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} after, "
          f"on {os.cpu_count()} CPUs")
    print(f"ratio_defaults={results['sb3-defaults']['ratio']:.2f} "
          f"ratio_zoo={results['zoo-cartpole']['ratio']:.2f} intuition_share_pct={share:.1f}")
    return {"intuition": aux_name, "settings": results, "load_before": load_before,
            "load_after": load, "intuition_share_pct": share}


# -- learning parity -------------------------------------------------------------------------
def sb3_steps_to_solve(setting: str, seed: int, budget: int, ssr: float = 500.0,
                       eval_episodes: int = 100, recheck: int = 10) -> int | None:
    """SB3 under our solved-state protocol: after each update, if the mean of the last 100
    training episodes is >= SSR, evaluate 100 greedy episodes on separate envs."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    class SolvedCheck(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.solved_at: int | None = None
            self.checks = 0
            self.episodes = 0
            self.last_check_episodes = -1

        def _check(self) -> None:
            buf = self.model.ep_info_buffer
            if self.solved_at is not None or not buf:
                return
            if np.mean([e["r"] for e in buf]) < ssr:
                return
            if self.checks and self.episodes - self.last_check_episodes < recheck:
                return
            eval_env = make_vec_env(ENV, n_envs=10, seed=seed + 1_000_000 * (self.checks + 1))
            mean, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=eval_episodes,
                                      deterministic=True)
            eval_env.close()
            self.checks += 1
            self.last_check_episodes = self.episodes
            if mean >= ssr:
                self.solved_at = self.model.num_timesteps

        def _on_rollout_start(self) -> None:  # runs after each update
            self._check()

        def _on_step(self) -> bool:
            self.episodes += int(np.sum(self.locals["dones"]))
            return self.solved_at is None

        def _on_training_end(self) -> None:
            self._check()

    model = make_sb3(setting, seed)
    cb = SolvedCheck()
    model.learn(budget, callback=cb)
    return cb.solved_at


def our_steps_to_solve(setting: str, seed: int, budget: int) -> int | None:
    from shire_dsl.ppo import train

    out = train(our_config(setting, budget, seed, stop_on_solve=True))
    return out.result["steps_to_solve"]


def parity(seeds: int, budget: int, setting: str) -> dict:
    torch.set_num_threads(1)
    rows = []
    for seed in range(seeds):
        t = time.perf_counter()
        ours = our_steps_to_solve(setting, seed, budget)
        t_ours = time.perf_counter() - t
        t = time.perf_counter()
        sb3 = sb3_steps_to_solve(setting, seed, budget)
        t_sb3 = time.perf_counter() - t
        rows.append({"seed": seed, "ours": ours, "sb3": sb3, "ours_s": t_ours, "sb3_s": t_sb3})
        print(f"seed {seed}: ours {ours if ours else 'unsolved':>8} ({t_ours:5.1f} s)   "
              f"sb3 {sb3 if sb3 else 'unsolved':>8} ({t_sb3:5.1f} s)", flush=True)

    def median(key: str) -> float:
        # an unsolved run counts as the budget (a lower bound on its steps-to-solve)
        return statistics.median(r[key] if r[key] is not None else budget for r in rows)

    med_ours, med_sb3 = median("ours"), median("sb3")
    print(f"setting {setting}, {seeds} seeds, budget {budget:,} steps (unsolved counts as budget)")
    print(f"median steps-to-solve: ours={med_ours:.0f} sb3={med_sb3:.0f}")
    print(f"ours_median_steps={med_ours:.0f} sb3_median_steps={med_sb3:.0f} "
          f"ours_no_worse={'yes' if med_ours <= med_sb3 else 'no'}")
    return {"setting": setting, "budget": budget, "runs": rows,
            "ours_median": med_ours, "sb3_median": med_sb3}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=32_768, help="training steps per timed run")
    p.add_argument("--repeats", type=int, default=5, help="interleaved rounds (at least 5)")
    p.add_argument("--parity", action="store_true", help="steps-to-solve instead of throughput")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--budget", type=int, default=100_000, help="--parity: max steps per run")
    p.add_argument("--setting", choices=list(SETTINGS), default="zoo-cartpole",
                   help="--parity: hyperparameters used by both")
    p.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    args = p.parse_args(argv)
    if args.parity and not sb3_available():
        print(SB3_MISSING.split(", so")[0] + ": --parity compares against it. "
              "pip install 'shire-dsl[bench]' (or pip install stable-baselines3).", file=sys.stderr)
        return 2
    if args.repeats < 5:
        p.error("--repeats: at least 5 interleaved pairs")
    if args.parity:
        data = parity(args.seeds, args.budget, args.setting)
    else:
        data = throughput(args.steps, args.repeats)
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
