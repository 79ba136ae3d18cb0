"""``trust returns``: judge the intuition as a policy, by the return it earns.

The per-row kinds read one-step advantages; where one step matters little (one wrong push
in CartPole is recovered) that signal is noise while the policy is poor. This kind reads
whole-episode returns instead, in three parts:

1. **Before training** (``measure``), on separately seeded envs and with every step
   counted (:mod:`shire_dsl.guide.probe`): the intuition's greedy return R_T, a random
   policy's R_0 on the same seeds, and each well-visited evidence row dropped in turn. Rows
   whose removal raises the return are dropped for the whole run (their trust is 0); the
   teacher without them is measured again and guides if it earns more.
2. **No better than random, no pull**: if the guiding teacher's return is not above R_0 by
   more than ``z`` standard errors (paired episodes), λ is 0 from the first update.
   **Not competent, no pull** (``competence`` c, where the run knows the task's solved
   return S): the teacher guides only if its return less ``z`` standard errors reaches
   R_0 + c (S - R_0). A teacher that does not solve the task pulls the student into its
   own basin, which PPO leaves slowly (measured: benchmarks/results/returns_tuning/).
   The probe stops early once the teacher's mean plus ``z`` se is below that bar.
3. **Guide while the student is worse than the teacher**: the pull is on until the mean
   return of the last training episodes (the ``until_reward`` window) reaches the
   teacher's return; then it is withdrawn for good. No per-step verdict takes a row away
   while the student is still worse than the intuition.
   Optionally (``patience``, a share of the run's step budget) a pull that stops paying is
   halved: when the student's recent return has not improved by ``progress`` of
   |R_T - R_0| for ``patience * budget`` steps, λ's factor halves; below 1/8 the pull ends.

The state (the probe, the gate's factor, the withdrawal) is checkpointed; a resumed run
does not probe again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from shire_dsl.guide.probe import Probe, ProbeSettings, probe

# The pull ends once its factor falls below this (halved by ``patience``).
MIN_FACTOR = 1.0 / 8.0


@dataclass
class GateState:
    """The gate on λ: its factor, the student's best recent return under the pull, and the
    withdrawal (step, reason, the student's return and the policy's entropy then)."""

    factor: float = 1.0
    best: float | None = None
    best_step: int = 0
    withdrawn: dict[str, Any] | None = None
    halvings: list[dict[str, Any]] = field(default_factory=list)


class ReturnsTrust:
    """The ``returns`` kind, with the interface of :class:`~shire_dsl.guide.trust.IntuitionTrust`
    plus ``measure`` (before training) and ``gate`` (λ's factor, per rollout)."""

    def __init__(self, intuition: Any, settings: Any):
        self.intuition = intuition
        self.settings = settings
        ir = intuition.ir
        self.labels = tuple(ir.evidence_label(e) for e in range(ir.n_evidence))
        self.probe: Probe | None = None
        self.state = GateState()
        self.patience_steps: float | None = None
        self.kept = np.ones(len(self.labels))
        self.last_entropy: float | None = None

    # -- before training ---------------------------------------------------------------
    @property
    def measured(self) -> bool:
        return self.probe is not None

    def measure(self, seed: int, budget: int, env_kwargs: dict[str, Any] | None = None,
                solved: float | None = None) -> int:
        """Probe the intuition (episode seeds from ``seed``); return the env steps it took.
        ``solved``: the task's solved return, for the competence test (None: not tested)."""
        s = self.settings
        settings = ProbeSettings(ablate=s.ablate, competence=s.competence, solved=solved)
        self._set_probe(probe(self.intuition, seed, settings, env_kwargs, self.labels), budget)
        p = self.probe
        useful, competent = p.useful(settings.z), p.competent(settings.z)
        if not (useful and competent):
            # a teacher above random that falls short of the bar (the probe may have stopped
            # on that, before "better than random" was clear) is named by the bar
            short = not competent and p.teacher_return > p.random.mean
            self._withdraw(0, "does not solve the task (competence)" if short
                           else "no better than random", None)
        return p.steps

    def _set_probe(self, result: Probe, budget: int) -> None:
        self._keep(result)
        patience = self.settings.patience
        self.patience_steps = None if patience is None else patience * budget

    def _keep(self, result: Probe) -> None:
        """Take the probe's result: every row kept but those it dropped."""
        self.probe = result
        self.kept = np.ones(len(self.labels))
        self.kept[list(result.rows_dropped)] = 0.0

    # -- per rollout -------------------------------------------------------------------
    def gate(self, step: int, recent_return: float | None) -> float:
        """λ's factor at env step ``step``, given the recent training return (None: no
        episode has finished yet)."""
        g = self.state
        if self.probe is None:
            raise RuntimeError("trust returns: measure() the intuition before training")
        if g.withdrawn is not None:
            return 0.0
        if recent_return is None:
            return g.factor
        if recent_return >= self.probe.teacher_return:
            self._withdraw(step, "reached the intuition's return", recent_return)
            return 0.0
        if self.patience_steps is not None:
            self._patience(step, recent_return)
        return 0.0 if g.withdrawn is not None else g.factor

    def _patience(self, step: int, recent: float) -> None:
        g, p = self.state, self.probe
        scale = abs(p.teacher_return - p.random.mean)
        if g.best is None or recent > g.best + self.settings.progress * scale:
            g.best, g.best_step = recent, step
            return
        if step - g.best_step < self.patience_steps:
            return
        g.factor /= 2.0
        g.best_step = step  # the halved pull gets its own patience
        g.halvings.append({"steps": step, "factor": g.factor, "return": recent})
        if g.factor < MIN_FACTOR:
            self._withdraw(step, "stopped paying (patience)", recent)

    def _withdraw(self, step: int, reason: str, recent: float | None) -> None:
        self.state.factor = 0.0
        self.state.withdrawn = {"steps": step, "reason": reason, "return": recent,
                                "entropy": self.last_entropy}

    def step(self, rows: torch.Tensor, raw_obs: Any, actions: torch.Tensor,
             advantages: torch.Tensor, output: Any) -> torch.Tensor:
        """The rollout's rows with the dropped rows' loss columns at zero (and the policy's
        entropy noted, for the withdrawal record)."""
        with torch.no_grad():
            self.last_entropy = _entropy(output)
            if self.kept.all():
                return rows
            evidence = self.intuition.encode(raw_obs, torch.float64)
            kept = torch.from_numpy(self.kept)
            weight = evidence @ kept if evidence.is_floating_point() else kept[evidence]
            return self.intuition.scale_rows(rows, weight.to(rows.device))

    # -- what it says ------------------------------------------------------------------
    def values(self) -> torch.Tensor:
        """Per evidence row: λ's factor where the row is kept, 0 where it was dropped."""
        return torch.from_numpy(self.kept * self.state.factor)

    def mean(self) -> float:
        return float(self.values().mean()) if len(self.labels) else math.nan

    def report(self) -> dict[str, Any]:
        """What result.json records: the probe, the gate and the withdrawal."""
        g = self.state
        return {"probe": None if self.probe is None else self.probe.as_dict(),
                "factor": g.factor, "halvings": list(g.halvings), "withdrawn": g.withdrawn}

    # -- checkpoints -------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        g = self.state
        return {"kind": "returns", "probe": None if self.probe is None else self.probe.as_dict(),
                "patience_steps": self.patience_steps, "factor": g.factor, "best": g.best,
                "best_step": g.best_step, "withdrawn": g.withdrawn, "halvings": list(g.halvings)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("kind") != "returns":
            raise ValueError(f"the checkpoint holds trust {state.get('kind')!r}, not 'returns'")
        if state["probe"] is not None:
            self._keep(Probe.from_dict(state["probe"], self.labels))
        self.patience_steps = state["patience_steps"]
        self.state = GateState(float(state["factor"]), state["best"], int(state["best_step"]),
                               state["withdrawn"], list(state["halvings"]))


def _entropy(output: Any) -> float | None:
    """The rollout policy's mean entropy (nats), or None for an output it cannot read."""
    if isinstance(output, CategoricalOutput):
        return float(-(output.probs * output.log_probs).sum(-1).mean())
    if isinstance(output, GaussianOutput):
        scale = torch.as_tensor(output.scale, dtype=torch.float64)
        per_dim = torch.log(scale) + 0.5 * math.log(2 * math.pi * math.e)
        return float(per_dim.sum(-1).mean()) if per_dim.dim() else float(per_dim)
    return None


__all__ = ["GateState", "ReturnsTrust"]
