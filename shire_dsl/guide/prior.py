"""The logit prior: the policy acts on ``f_θ(s) + β log q̃(·|s)``, never withdrawn.

q̃ = (1 − floor) q_A + floor / n, with q_A the intuition's action-level distribution
(:func:`~shire_dsl.guide.preference.action_probs`). The floor bounds the bias to
``β log(1 / floor)`` logits, so no action is unrecoverable, and the network f_θ learns the
residual: where a row is wrong, the ordinary policy gradient grows f_θ against it (KoGuN,
Distral; ``shared/notes/imperfect-teachers.md``). β stays fixed for the whole run: f_θ holds
only what the prior leaves out, so removing the prior would remove the knowledge.

Box actions: the mean is shifted by ``β (1 − floor) t`` on each action node's dimension,
t = 2 P(positive) − 1 the node's lean (:func:`~shire_dsl.guide.preference.leaning`).

Hard evidence reads one precomputed bias row per evidence row (a gather); soft evidence mixes
q by the memberships first, as ``prepare`` does.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from shire_dsl.guide import preference
from shire_dsl.guide.mechanism import Mechanism


class LogitPrior(Mechanism):
    kind = "prior"

    def __init__(self, intuition: Any, settings: dict[str, float]):
        super().__init__(intuition, settings)
        self.beta = float(settings["beta"])
        self.floor = float(settings["floor"])
        if not (self.beta > 0 and math.isfinite(self.beta)):
            raise ValueError(f"guide prior: beta must be > 0 (got {self.beta!r})")
        if not 0 < self.floor <= 1:
            raise ValueError(f"guide prior: floor must be in (0, 1] (got {self.floor!r})")
        self._k = intuition.constants(torch.device("cpu"), torch.float64)
        self.discrete = bool(intuition.spec.discrete_actions)
        self.n_actions = int(intuition.spec.n_actions)
        self.row_bias = self.bias_of_q(self._k.table).float()  # [E, n]
        self._disagree: list[float] = []

    def bias_of_q(self, q: torch.Tensor) -> torch.Tensor:
        """The bias [B, n] for intuitive distributions q [B, n_configs] (float64)."""
        k = self._k
        if self.discrete:
            qa = preference.action_probs(q, k.config_to_action)
            return self.beta * torch.log((1.0 - self.floor) * qa + self.floor / self.n_actions)
        out = torch.zeros(q.shape[0], self.n_actions, dtype=q.dtype)
        out[:, k.box_dims] = self.beta * (1.0 - self.floor) * preference.leaning(q, k.q_cols)
        return out

    def logit_bias(self, raw_obs: torch.Tensor) -> torch.Tensor:
        e = self.intuition.encode(raw_obs, torch.float64)
        if e.is_floating_point():  # soft evidence: the memberships mix the table's rows
            return self.bias_of_q(e @ self._k.table).float()
        return self.row_bias.index_select(0, e.reshape(-1))

    def observe(self, raw_obs: torch.Tensor, policy_out: torch.Tensor,
                student: torch.Tensor | None) -> None:
        """How often the policy's greedy action is not the prior's own, on the rows where the
        intuition leans clearly: the share the student overrules."""
        if not self.discrete:
            return
        bias = self.logit_bias(raw_obs)
        clear = (bias.max(-1).values - bias.min(-1).values) > 1e-6
        if student is not None:
            clear = clear & student
        if bool(clear.any()):
            differs = policy_out.argmax(-1) != bias.argmax(-1)
            self._disagree.append(float(differs[clear].float().mean()))
        else:
            self._disagree.append(math.nan)

    def log(self) -> dict[str, float | None]:
        return {"prior_overruled": self._disagree[-1] if self._disagree else None}


__all__ = ["LogitPrior"]
