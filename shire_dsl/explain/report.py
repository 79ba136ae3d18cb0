"""Intuitions as policies, and trained policies against their intuitions.

``rollout_intuition`` acts greedily on an intuition alone (the argmax of q mapped to an
env action) next to a uniformly random policy: a sanity check before training with it.
``explain_run`` rolls out a trained policy and, for every abstract-state combination it
visits, compares the policy's action distribution with the intuition's: the paper's
claim that a SHIRE policy learns the encoded elementary behaviour, made measurable.

This module wires the compiler and the PPO package together, like the CLI does.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shire_dsl.guide import preference
from shire_dsl.io import runlog
from shire_dsl.io.fsio import save_figure
from shire_dsl.lang import radix


@dataclass(frozen=True)
class RolloutResult:
    env_id: str
    episodes: int
    seed: int
    intuition_returns: tuple[float, ...]
    random_returns: tuple[float, ...]

    @property
    def intuition_mean(self) -> float:
        return float(np.mean(self.intuition_returns))

    @property
    def random_mean(self) -> float:
        return float(np.mean(self.random_returns))

    def as_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id, "episodes": self.episodes, "seed": self.seed,
            "intuition_mean": self.intuition_mean,
            "intuition_std": float(np.std(self.intuition_returns)),
            "random_mean": self.random_mean, "random_std": float(np.std(self.random_returns)),
        }


def _env_action(intuition, obs: np.ndarray, space) -> Any:
    """The intuition's preferred env action for one observation."""
    from gymnasium import spaces

    x = torch.as_tensor(np.asarray(obs)[None])
    pref = intuition.preferred_action(x)
    if isinstance(space, spaces.Discrete):
        return int(pref[0])
    signs = pref[0].detach().cpu().numpy().astype(np.float64)
    # Full torque in the preferred direction; free dimensions stay at the middle.
    mid, half = (space.high + space.low) / 2, (space.high - space.low) / 2
    return (mid + signs * half).astype(space.dtype)


def _episode(env, act, seed: int, max_steps: int | None) -> float:
    obs, _ = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        obs, reward, term, trunc, _ = env.step(act(obs))
        total += float(reward)
        steps += 1
        done = term or trunc or (max_steps is not None and steps >= max_steps)
    return total


def rollout_intuition(intuition, episodes: int = 10, seed: int = 0,
                      max_steps: int | None = None,
                      env_kwargs: dict[str, Any] | None = None) -> RolloutResult:
    """Mean return of acting greedily on ``intuition`` alone, and of a random policy, on
    the env it was checked against (its file's ``with`` keywords under the caller's),
    ``env_kwargs`` laid over that."""
    import gymnasium as gym

    kwargs = {**intuition.checked.env_kwargs, **dict(env_kwargs or {})}
    env = gym.make(intuition.env_id, **kwargs)
    try:
        ours = [_episode(env, lambda o: _env_action(intuition, o, env.action_space), seed + i,
                         max_steps) for i in range(episodes)]
        env.action_space.seed(seed)
        rand = [_episode(env, lambda o: env.action_space.sample(), seed + i, max_steps)
                for i in range(episodes)]
    finally:
        env.close()
    return RolloutResult(intuition.env_id, episodes, seed, tuple(ours), tuple(rand))


# ---------------------------------------------------------------- explain


# Why a run is scored against the intuition it is: said in explain's header.
OWN = "its own"


@dataclass
class ComboStats:
    """What happened in one abstract-state combination during the rollouts."""

    names: tuple[str, ...]
    visits: int = 0
    intuition: np.ndarray | None = None  # mean intuitive distribution over env actions / P(+)
    policy: np.ndarray | None = None  # mean policy distribution (what sampling would do), same layout
    greedy: np.ndarray | None = None  # what the greedy rollout did: share of each action / of dim > 0
    agree: int = 0  # greedy policy action == the intuition's preferred one
    confident: int = 0
    trust: float | None = None  # the run's final trust in this row (trust.csv), if it had one


@dataclass
class Explanation:
    run_dir: str
    env_id: str
    intuition_file: str
    episodes: int
    mean_return: float
    labels: tuple[str, ...]  # columns of the distributions
    combos: list[ComboStats] = field(default_factory=list)
    steps: int = 0
    scored_against: str = OWN  # why this intuition: its own, the other run's, --intuition
    trust_kind: str | None = None  # the run's trust kind (config), where it is shown

    @property
    def agreement(self) -> float:
        conf = sum(c.confident for c in self.combos)
        return sum(c.agree for c in self.combos) / conf if conf else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {
            "run_dir": self.run_dir, "env_id": self.env_id, "intuition": self.intuition_file,
            "scored_against": self.scored_against, "trust_kind": self.trust_kind,
            "episodes": self.episodes, "steps": self.steps, "mean_return": self.mean_return,
            "agreement": None if math.isnan(self.agreement) else self.agreement,
            "labels": list(self.labels),
            "combos": [
                {"states": list(c.names), "visits": c.visits,
                 "share": c.visits / self.steps if self.steps else 0.0,
                 "intuition": None if c.intuition is None else [round(float(v), 6) for v in c.intuition],
                 "policy": None if c.policy is None else [round(float(v), 6) for v in c.policy],
                 "greedy": None if c.greedy is None else [round(float(v), 6) for v in c.greedy],
                 "agreement": c.agree / c.confident if c.confident else None,
                 "trust": c.trust}
                for c in self.combos
            ],
        }


def evidence_names(checked) -> list[tuple[str, ...]]:
    """Names of every evidence combination, in the table's (mixed-radix) order."""
    return [tuple(s.states[d] for s, d in zip(checked.states, combo, strict=True))
            for combo in radix.combos([len(s.states) for s in checked.states])]


def action_labels(intuition) -> tuple[str, ...]:
    checked = intuition.checked
    amap = checked.action_map
    if hasattr(amap, "assignments"):
        labels = []
        for a, assign in enumerate(amap.assignments):
            parts = [f"{n}={intuition.checked.node(n).states[s]}"
                     for n, s in zip(checked.action_nodes, assign, strict=True)]
            labels.append(f"{a}:" + ",".join(parts))
        return tuple(labels)
    return tuple(f"{d}:{n}+" for d, n in enumerate(amap.dims) if n is not None)


def _bound_bits(ir) -> tuple[torch.Tensor, list[int]]:
    """B[c, k] = 1 where configuration c puts bound dimension k's node in its positive
    (second) state; and the bound dimensions, in order (Box action maps)."""
    dims = list(ir.box_dims)  # action node k (configuration order) -> its dimension
    order = sorted(range(len(dims)), key=dims.__getitem__)
    return preference.positive_bits(ir.config_sizes)[:, order], [dims[k] for k in order]


def _distributions(intuition, obs: torch.Tensor, dist) -> tuple[np.ndarray, ...]:
    """Per sample: the intuition's and the policy's distribution (over env actions for
    Discrete, P(positive) per bound dimension for Box), the greedy action in the same
    layout (one-hot; for Box 1 where the mean is positive, 1/2 where it is exactly 0, as
    fit counts it), and agreement / confidence flags with the same definitions as the
    kernel's ``agreement``."""
    q = intuition.intuition(obs).double()
    if isinstance(dist, torch.distributions.Categorical):
        ir = intuition.ir
        qa = preference.action_probs(q, preference.action_matrix(ir.action_configs, ir.n_configs))
        pa = dist.probs.double()
        conf = preference.confident(qa)
        greedy = torch.nn.functional.one_hot(pa.argmax(-1), pa.shape[-1]).double()
        agree = preference.top(qa).gather(-1, pa.argmax(-1, keepdim=True)).squeeze(-1)
        return qa.numpy(), pa.numpy(), greedy.numpy(), agree.numpy(), conf.numpy()
    bits, dims = _bound_bits(intuition.ir)
    p = intuition.policy_probs(dist).double()
    qpos, ppos = q @ bits, p @ bits
    mean = dist.loc[:, dims].double()
    greedy = (torch.sign(mean) + 1) / 2
    want = preference.signs(preference.leaning(q, bits))
    conf = (want != 0).all(-1)
    agree = (torch.sign(mean) == want).all(-1)
    return qpos.numpy(), ppos.numpy(), greedy.numpy(), agree.numpy(), conf.numpy()


def _same_file(a: Path, b: Path) -> bool:
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return a.read_bytes() == b.read_bytes()
    except OSError:
        return False


def scoring_intuitions(run_dirs: list[str | Path], override: str | Path | None = None
                       ) -> list[tuple[Path, str]]:
    """For each run, the intuition to score it against and why (for the header).

    Each SHIRE run is scored against the intuition it trained with; a vanilla run against
    the SHIRE run's, or the env's shipped default when every run is vanilla. ``override``
    (``--intuition``) replaces all of them. Two SHIRE runs trained on different intuitions,
    without ``override``, have no common table: ValueError naming both.
    """
    from shire_dsl.ppo.config import load_saved_config
    from shire_dsl.registry import default_intuition

    configs = [load_saved_config(Path(d) / runlog.CONFIG_FILE) for d in run_dirs]
    if override is not None:
        return [(Path(override), OWN if c.intuition and _same_file(Path(c.intuition), Path(override))
                 else "--intuition") for c in configs]
    trained = [(str(d), Path(c.intuition)) for d, c in zip(run_dirs, configs, strict=True)
               if c.intuition]
    for d, path in trained:
        if not path.is_file():
            raise ValueError(f"{d} trained with {path}, which is no longer there; "
                             "pass --intuition FILE")
    if len(trained) == 2 and not _same_file(trained[0][1], trained[1][1]):
        raise ValueError(f"the runs trained on different intuitions ({trained[0][0]}: "
                         f"{trained[0][1]}; {trained[1][0]}: {trained[1][1]}); "
                         "pass --intuition FILE to score both against one")
    if trained:
        d, path = trained[0]
        return [(Path(c.intuition) if c.intuition else path,
                 OWN if c.intuition else f"the one {d} trained with (this run is vanilla)")
                for c in configs]
    env_id = configs[0].env_id
    path = default_intuition(env_id)
    if path is None:
        raise ValueError(f"{run_dirs[0]}: a vanilla run of {env_id}, and no shipped "
                         "intuition for it; pass --intuition FILE")
    return [(path, f"the shipped default for {env_id} (vanilla run)") for _ in configs]


def _tabulate(agent, intuition, combos: list[ComboStats], episodes: int, seed: int
              ) -> tuple[list[float], int]:
    """Roll out ``agent`` greedily and add every step to its combination in ``combos``;
    the episode returns and the step count."""
    import gymnasium as gym

    config = agent.config
    env = gym.make(config.env_id, **dict(config.env_kwargs or {}))  # the env it trained on
    returns, steps = [], 0
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            seen: list[np.ndarray] = []
            total, done = 0.0, False
            while not done:
                seen.append(np.asarray(obs))
                act = agent.act(np.asarray(obs)[None])[0]
                action = int(act) if act.dim() == 0 else act.numpy()
                obs, reward, term, trunc, _ = env.step(action)
                total += float(reward)
                done = term or trunc
            returns.append(total)
            x = torch.as_tensor(np.stack(seen))
            with torch.no_grad():
                dist = agent.distribution(x)
                evidence = intuition.encode(x)
                if evidence.dim() > 1:  # soft memberships: count the most likely combination
                    evidence = evidence.argmax(-1)
                qd, pd, gd, agree, conf = _distributions(intuition, x, dist)
            for i, e in enumerate(evidence.cpu().numpy()):
                c = combos[int(e)]
                c.visits += 1
                c.intuition = qd[i] if c.intuition is None else c.intuition + qd[i]
                c.policy = pd[i] if c.policy is None else c.policy + pd[i]
                c.greedy = gd[i] if c.greedy is None else c.greedy + gd[i]
                c.confident += int(conf[i])
                c.agree += int(agree[i] and conf[i])
            steps += len(seen)
    finally:
        env.close()
    for c in combos:
        if c.visits:
            c.intuition = c.intuition / c.visits
            c.policy = c.policy / c.visits
            c.greedy = c.greedy / c.visits
    return returns, steps


def explain_run(run_dir: str | Path, episodes: int = 10, seed: int | None = None,
                intuition_path: str | Path | None = None, why: str | None = None,
                env_kwargs: dict[str, Any] | None = None) -> Explanation:
    """Roll out a run's greedy policy and tabulate it by abstract-state combination, on the
    env it trained on (``env_kwargs`` laid over the run's own), from ``seed`` (default: the
    run's final evaluation's seed, ``ppo.evaluate.default_rollout_seed``).

    Without ``intuition_path`` the run is scored as :func:`scoring_intuitions` says."""

    import shire_dsl
    from shire_dsl.ppo import load_agent
    from shire_dsl.ppo.evaluate import default_rollout_seed

    if intuition_path is None:
        intuition_path, why = scoring_intuitions([run_dir])[0]
    elif why is None:
        why = scoring_intuitions([run_dir], intuition_path)[0][1]
    path = intuition_path
    agent = load_agent(run_dir, env_kwargs)
    config = agent.config
    intuition = shire_dsl.load(path, env_kwargs=config.env_kwargs)
    if intuition.env_id != config.env_id:
        raise ValueError(f"{path} is for {intuition.env_id}, but the run trained {config.env_id}")
    combos = [ComboStats(n) for n in evidence_names(intuition.checked)]
    if seed is None:
        seed = default_rollout_seed(config.seed)
    returns, steps = _tabulate(agent, intuition, combos, episodes, seed)
    kind = None
    if why == OWN:  # trust is the run's own, in the rows of the intuition it trained with
        for c, t in zip(combos, final_trust(run_dir, len(combos)) or (), strict=False):
            c.trust = t
        kind = getattr(config, "intuition_trust", None) if _has_trust_values(combos) else None
    return Explanation(str(run_dir), config.env_id, str(path), episodes, float(np.mean(returns)),
                       action_labels(intuition), combos, steps, why, kind)


# How explain names each trust kind's column (trust.csv holds one number per row for all).
TRUST_KIND_NOTES = {
    "advantage": "per row",
    "gated": "per row, significance-gated",
    "critic": "per sample, the row's mean over the last rollout",
}


def _has_trust_values(combos: list[ComboStats]) -> bool:
    return any(c.trust is not None for c in combos)


def final_trust(run_dir: str | Path, n_evidence: int) -> list[float] | None:
    """The last row of a run's trust.csv (its trust per evidence row), None if it has none.
    A packed grid's trust.csv.gz is read as well."""
    import csv

    text = runlog.read_log(run_dir, runlog.TRUST_FILE)
    if text is None:
        return None
    rows = list(csv.reader(io.StringIO(text)))
    if len(rows) < 2 or len(rows[-1]) != 2 + n_evidence:
        return None
    return [float(x) for x in rows[-1][2:]]


# Below this trust, explain says the policy overruled the intuition in that row.
OVERRULED = 0.5


def _fmt_dist(v: np.ndarray | None) -> str:
    return "–" if v is None else " ".join(f"{x:.2f}" for x in v)


def _has_trust(ex: Explanation) -> bool:
    """Whether ``ex`` gets a trust column (header and rows both ask this, per run)."""
    return any(c.trust is not None for c in ex.combos)


def render(explanations: list[Explanation]) -> str:
    """A text table; two explanations (vanilla and SHIRE) go side by side."""
    first = explanations[0]
    lines = []
    for ex in explanations:
        agr = "n/a" if math.isnan(ex.agreement) else f"{ex.agreement:.1%}"
        lines.append(f"{ex.run_dir}: {ex.env_id}, {ex.episodes} episodes, {ex.steps} steps, "
                     f"mean return {ex.mean_return:.1f}, agreement on confident rows {agr}; "
                     f"scored against {ex.intuition_file}: {ex.scored_against}"
                     + (f"; trust {ex.trust_kind} ({TRUST_KIND_NOTES.get(ex.trust_kind, '')})"
                        if ex.trust_kind else ""))
    lines.append(f"intuition {first.intuition_file}; distributions over: {'  '.join(first.labels)}; "
                 "policy: its probabilities (what sampling would do); greedy: what the greedy "
                 "rollout did (the share of its steps)")
    state_w = max([len("abstract states")] + [len(", ".join(c.names)) for c in first.combos])
    head = f"{'abstract states':<{state_w}}  {'intuition':<{6 * len(first.labels)}}"
    for i, ex in enumerate(explanations):
        tag = f"[{i + 1}] " if len(explanations) > 1 else ""
        head += (f"  {tag + 'visits':>12}  {tag + 'policy':<{6 * len(first.labels)}}"
                 f"  {tag + 'greedy':<{6 * len(first.labels)}}")
        if _has_trust(ex):
            head += f"  {tag + 'trust':>9}"
    lines.append(head)
    for k, combo in enumerate(first.combos):
        cols = [ex.combos[k] for ex in explanations]
        if not any(c.visits for c in cols):
            continue
        intu = next((c.intuition for c in cols if c.intuition is not None), None)
        line = f"{', '.join(combo.names):<{state_w}}  {_fmt_dist(intu):<{6 * len(first.labels)}}"
        for ex, c in zip(explanations, cols, strict=True):
            share = f"{c.visits} ({c.visits / ex.steps:.0%})" if ex.steps else "0"
            line += (f"  {share:>12}  {_fmt_dist(c.policy):<{6 * len(first.labels)}}"
                     f"  {_fmt_dist(c.greedy):<{6 * len(first.labels)}}")
            if _has_trust(ex):
                line += f"  {'–' if c.trust is None else f'{c.trust:.2f}':>9}"
                if c.trust is not None and c.trust < OVERRULED:
                    line += "  (the policy overruled the intuition here)"
        lines.append(line)
    return "\n".join(lines)


def plot(explanations: list[Explanation], out: Path) -> Path:
    """Bar chart: per visited combination, the probability of the intuition's preferred
    action under the intuition and under each policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = explanations[0]
    idx = [k for k, c in enumerate(first.combos)
           if any(ex.combos[k].visits for ex in explanations)]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(idx) + 2), 4))
    width = 0.8 / (1 + len(explanations))
    xs = np.arange(len(idx))
    intu_vals, pols = [], [[] for _ in explanations]
    for k in idx:
        intu = next(ex.combos[k].intuition for ex in explanations if ex.combos[k].intuition is not None)
        j = int(np.argmax(intu))
        intu_vals.append(intu[j])
        for e, ex in enumerate(explanations):
            pol = ex.combos[k].policy
            pols[e].append(float(pol[j]) if pol is not None else 0.0)
    ax.bar(xs, intu_vals, width, label="intuition", color="#888888")
    for e, ex in enumerate(explanations):
        ax.bar(xs + (e + 1) * width, pols[e], width, label=f"policy: {Path(ex.run_dir).name}")
    ax.set_xticks(xs + width * len(explanations) / 2)
    ax.set_xticklabels([", ".join(first.combos[k].names) for k in idx], rotation=30, ha="right",
                       fontsize=8)
    ax.set_ylabel("P(intuition's preferred action)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title(f"{first.env_id}: policy vs intuition by abstract state")
    fig.tight_layout()
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out
