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

``ablate 1`` gates the prior per row: before training, the intuition acts greedily on its own
envs (the probe's seeds, :func:`~shire_dsl.guide.probe.probe`), then with each well-visited
row dropped in turn; every row whose removal raises the return by more than two standard
errors is made uniform (no bias) if the file without them earns more. The probe's steps
count in the run's steps and budget.

What it logs: ``prior_overruled`` per update (metrics.csv), and per evidence row (guide.csv,
``labels``/``values``) the student's samples in the row (hard evidence by index, soft by
membership weight) and the share of them whose greedy choice is not the row's own: how often
the student overruled that row, which ``shire explain`` reads early and late.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from shire_dsl.guide import preference
from shire_dsl.guide.mechanism import Mechanism, StartContext

# The row gate's fewest episodes per measurement: with 2, a paired difference on two lucky
# seeds decided (a wrong CartPole row's removal read as no change on returns 13, 500 against
# 9, 500).
GATE_EPISODES = 5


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
        self.ablate = bool(settings.get("ablate", 0.0))
        self._k = intuition.constants(torch.device("cpu"), torch.float64)
        self.discrete = bool(intuition.spec.discrete_actions)
        self.n_actions = int(intuition.spec.n_actions)
        self.dropped: tuple[int, ...] = ()
        self.probe_report: dict[str, Any] | None = None
        self._set_table(self._k.table)
        names = [intuition.ir.evidence_label(e) for e in range(intuition.ir.n_evidence)]
        self._labels = (*(f"prior_overruled[{n}]" for n in names),
                        *(f"prior_visits[{n}]" for n in names))
        self._overruled: float | None = None
        self._rows: tuple[torch.Tensor, torch.Tensor] | None = None  # visits, overrules [E]

    def _set_table(self, table: torch.Tensor) -> None:
        self.table = table  # [E, n_configs]: the intuition's, with the dropped rows uniform
        self.row_bias = self.bias_of_q(table).float()  # [E, n]
        # per row, what the prior alone chooses: an action (Discrete), signs [E, n] (Box)
        if self.discrete:
            self._pref = self.row_bias.argmax(-1)
            self._leans = (self.row_bias.max(-1).values - self.row_bias.min(-1).values) > 1e-6
        else:
            self._pref = torch.sign(self.row_bias)
            self._leans = (self._pref != 0).any(-1)

    def drop_rows(self, rows: tuple[int, ...]) -> None:
        """Make ``rows`` uniform: the prior has no opinion there."""
        self.dropped = tuple(sorted(set(int(e) for e in rows)))
        table = self._k.table.clone()
        if self.dropped:
            table[list(self.dropped)] = 1.0 / table.shape[1]
        self._set_table(table)

    def start(self, context: StartContext) -> int:
        """With ``ablate 1``: the row-ablation probe (its env steps, counted)."""
        if not self.ablate or self.probe_report is not None:
            return 0
        from shire_dsl.guide.probe import ProbeSettings, probe, probe_seed

        ir = self.intuition.ir
        labels = tuple(ir.evidence_label(e) for e in range(ir.n_evidence))
        p = probe(self.intuition, probe_seed(context.seed),
                  ProbeSettings(ablate=True, ablate_always=True, min_episodes=GATE_EPISODES),
                  context.env_kwargs, labels)
        self.drop_rows(p.rows_dropped)
        self.probe_report = p.as_dict()
        return p.steps

    def report(self) -> dict[str, Any]:
        out = super().report()
        if self.ablate:
            ir = self.intuition.ir
            out.update(rows_dropped=[ir.evidence_label(e) for e in self.dropped],
                       probe=self.probe_report)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"dropped": list(self.dropped), "probe": self.probe_report}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("probe") is not None:
            self.probe_report = state["probe"]
            self.drop_rows(tuple(state.get("dropped", ())))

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
        return self._bias_of(self.intuition.encode(raw_obs, torch.float64))

    def _bias_of(self, e: torch.Tensor) -> torch.Tensor:
        """The bias of encoded evidence ``e`` (indices, or soft memberships)."""
        if e.is_floating_point():  # soft evidence: the memberships mix the table's rows
            return self.bias_of_q(e @ self.table).float()
        return self.row_bias.index_select(0, e.reshape(-1))

    def _overrules(self, policy_out: torch.Tensor, rows: torch.Tensor | None) -> torch.Tensor:
        """Whether the policy's greedy choice differs from a row's own: per sample at its row
        ``rows`` [B], or at every row [B, E] (``rows`` None)."""
        pref = self._pref if rows is None else self._pref[rows]
        if self.discrete:
            greedy = policy_out.argmax(-1)
            return greedy[:, None] != pref[None] if rows is None else greedy != pref
        sign = torch.sign(policy_out.float())
        if rows is None:
            sign, pref = sign[:, None], pref[None]
        return ((pref != 0) & (sign != pref)).any(-1)

    def observe(self, raw_obs: torch.Tensor, policy_out: torch.Tensor,
                student: torch.Tensor | None) -> None:
        """How often the policy's greedy action is not the prior's own, on the student's
        samples: over the samples where the prior leans clearly (``prior_overruled``,
        Discrete), and per evidence row (``values``)."""
        policy_out = policy_out.detach()
        chose = (torch.ones(policy_out.shape[0], dtype=torch.float64) if student is None
                 else student.to(torch.float64))
        e = self.intuition.encode(raw_obs, torch.float64)
        E = self.row_bias.shape[0]
        if e.is_floating_point():  # soft: each sample counts in every row by its membership
            weight = e * chose[:, None]
            visits = weight.sum(0)
            over = (weight * self._overrules(policy_out, None)).sum(0)
        else:
            e = e.reshape(-1)
            visits = torch.zeros(E, dtype=torch.float64).index_add_(0, e, chose)
            over = torch.zeros(E, dtype=torch.float64).index_add_(
                0, e, chose * self._overrules(policy_out, e))
        self._rows = visits, over
        if not self.discrete:
            return
        bias = self._bias_of(e)  # the evidence encoded once for both counts
        clear = (bias.max(-1).values - bias.min(-1).values) > 1e-6
        if student is not None:
            clear = clear & student
        self._overruled = math.nan
        if bool(clear.any()):
            differs = policy_out.argmax(-1) != bias.argmax(-1)
            self._overruled = float(differs[clear].float().mean())

    def log(self) -> dict[str, float | None]:
        return {"prior_overruled": self._overruled}

    @property
    def labels(self) -> tuple[str, ...]:
        return self._labels

    def values(self) -> list[float | None]:
        """This rollout's share overruled per evidence row (None where the student made no
        sample there, or the row leans nowhere), then the student's samples per row."""
        if self._rows is None:
            return [None] * len(self._labels)
        visits, over = self._rows
        share = [float(o / v) if v > 1e-9 and bool(lean) else None
                 for v, o, lean in zip(visits.tolist(), over.tolist(), self._leans.tolist(),
                                       strict=True)]
        return [*share, *visits.tolist()]


__all__ = ["LogitPrior"]
