"""``shire explain RUN``: a trained policy against its intuition, by abstract state.

``explain_run`` rolls out a trained policy greedily and, for every abstract-state
combination it visits, compares the policy's action distribution with the intuition's:
the paper's claim that a SHIRE policy learns the encoded elementary behaviour, made
measurable. Which intuition a run is scored against is :mod:`.provenance`'s, the text and
chart :mod:`.render`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shire_dsl.explain.guidance import GuideSummary, gate_decision, guide_summary
from shire_dsl.explain.provenance import Provenance, Scoring, own_trust, scoring_intuitions
from shire_dsl.explain.rollout import greedy_episodes
from shire_dsl.guide import preference
from shire_dsl.guide.episode import Episode
from shire_dsl.io import runlog
from shire_dsl.lang import radix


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
    scored_against: str = Provenance.OWN.value  # why this intuition (Scoring.why)
    trust_kind: str | None = None  # the run's trust kind (config), where it is shown
    # trust returns: what the run measured of the intuition and when it let go (result.json)
    measured: dict[str, Any] | None = None
    guide: GuideSummary | None = None  # what the run's guide did (explain/guidance.py)

    @property
    def gate(self) -> dict[str, Any] | None:
        """Under trust returns, what the gate decided for the whole file, else None."""
        return gate_decision(self.measured) if self.measured else None

    @property
    def has_trust(self) -> bool:
        """Whether the run's trust is shown (a trust column, the trust kind)."""
        return any(c.trust is not None for c in self.combos)

    @property
    def agreement(self) -> float:
        conf = sum(c.confident for c in self.combos)
        return sum(c.agree for c in self.combos) / conf if conf else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {
            "run_dir": self.run_dir, "env_id": self.env_id, "intuition": self.intuition_file,
            "scored_against": self.scored_against, "trust_kind": self.trust_kind,
            "intuition_measured": self.measured, "gate": self.gate,
            "guide": None if self.guide is None else self.guide.as_dict(
                [list(c.names) for c in self.combos]),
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
    q = intuition.q(obs).double()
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


def _tabulate(intuition, agent, episodes: list[Episode], combos: list[ComboStats]) -> None:
    """Add every step of ``episodes`` (of ``agent``) to its combination in ``combos``, then
    turn the sums of distributions into means."""
    for ep in episodes:
        x = torch.as_tensor(np.stack(ep.obs))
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
    for c in combos:
        if c.visits:
            c.intuition = c.intuition / c.visits
            c.policy = c.policy / c.visits
            c.greedy = c.greedy / c.visits


def explain_run(run_dir: str | Path, episodes: int = 10, seed: int | None = None,
                intuition_path: str | Path | None = None, scoring: Scoring | None = None,
                env_kwargs: dict[str, Any] | None = None) -> Explanation:
    """Roll out a run's greedy policy and tabulate it by abstract-state combination, on the
    env it trained on (``env_kwargs`` laid over the run's own), from ``seed`` (default: the
    run's final evaluation's seed, ``ppo.evaluate.default_rollout_seed``). The intuition:
    ``scoring``'s (:func:`scoring_intuitions`), else the one it picks for this run,
    ``intuition_path`` overriding."""
    import shire_dsl
    from shire_dsl.ppo import load_agent
    from shire_dsl.ppo.evaluate import default_rollout_seed

    if scoring is None:
        scoring = scoring_intuitions([run_dir], intuition_path)[0]
    path = scoring.path
    agent = load_agent(run_dir, env_kwargs)
    config = agent.config
    intuition = shire_dsl.load(path, env_kwargs=config.env_kwargs)
    if intuition.env_id != config.env_id:
        raise ValueError(f"{path} is for {intuition.env_id}, but the run trained {config.env_id}")
    combos = [ComboStats(n) for n in evidence_names(intuition.checked)]
    if seed is None:
        seed = default_rollout_seed(config.seed)
    rolled = greedy_episodes(agent, episodes, seed)
    _tabulate(intuition, agent, rolled, combos)
    for c, t in zip(combos, own_trust(run_dir, scoring, len(combos)) or (), strict=False):
        c.trust = t
    ex = Explanation(str(run_dir), config.env_id, str(path), episodes,
                     float(np.mean([ep.total for ep in rolled])), action_labels(intuition), combos,
                     sum(len(ep.obs) for ep in rolled), scoring.why)
    own = scoring.why == Provenance.OWN.value
    if own:
        ex.measured = measured_intuition(run_dir)
    if ex.has_trust or ex.measured:
        ex.trust_kind = getattr(config, "intuition_trust", None)
    labels = [intuition.ir.evidence_label(e) for e in range(len(combos))] if own else None
    ex.guide = guide_summary(run_dir, config, labels)
    return ex


def measured_intuition(run_dir: str | Path) -> dict[str, Any] | None:
    """What a ``trust returns`` run measured of its intuition (result.json), or None."""
    result = runlog.read_json(Path(run_dir) / runlog.RESULT_FILE)
    report = (result or {}).get("intuition_trust")
    return report if isinstance(report, dict) and report.get("probe") else None
