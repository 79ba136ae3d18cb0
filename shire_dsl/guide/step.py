"""The intuition's once-per-rollout step, written once for our PPO and the SB3 callback.

After a rollout's advantages are known and before its update, in this order:

1. the schedule gives λ(t) (``until_reward`` reads the recent training return);
2. ``prepare`` turns the rollout's raw observations into the loss's rows;
3. the trust (any object with ``step(rows, raw_obs, actions, advantages, output)``, e.g.
   :class:`~shire_dsl.guide.trust.IntuitionTrust`) adds the rollout's evidence and returns
   the rows to train on;
4. the agreement of the rollout's policy with the intuition is measured on the rows;
5. what a logger records comes back in one :class:`StepOut`.

The step does not look inside the trust or the policy's output: ``output`` is whatever the
caller's trust and ``agreement`` read (a :mod:`~shire_dsl.guide.policy_output` value for our
PPO, SB3's torch distribution there), made only when something reads it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from shire_dsl.guide.auxiliary import CoefSchedule


@dataclass(frozen=True)
class Rollout:
    """One rollout as the step reads it, flattened in the buffer's sample order.

    ``output``: a zero-argument function giving the rollout policy's output on the samples
    (called at most once, and only where the trust or the agreement needs it).
    """

    raw_obs: torch.Tensor
    actions: torch.Tensor
    advantages: torch.Tensor
    output: Callable[[], Any]


@dataclass(frozen=True)
class StepOut:
    """What one step gives: λ, the rows to train on (the trust's), and the logged values."""

    coef: float
    rows: torch.Tensor
    agreement: float | None
    trust_mean: float | None
    # trust returns: the guiding intuition's greedy return and a random policy's (its probe)
    intuition_return: float | None = None
    random_return: float | None = None

    def log(self) -> dict[str, float | None]:
        """The step's values under the metrics' column names."""
        return {"intuition_coef": self.coef, "agreement": self.agreement,
                "trust_mean": self.trust_mean, "intuition_return": self.intuition_return,
                "random_return": self.random_return}


class IntuitionStep:
    """Schedule, prepare, trust, agreement, for one training run.

    ``aux``: the intuition (``prepare(raw_obs)`` and ``agreement(rows, output)``);
    ``schedule``: λ(t); ``trust``: None for a constant pull, else the run's trust (its
    ``mean()`` is logged where it has one); ``agreement``: measure and log it.
    """

    def __init__(self, aux: Any, schedule: CoefSchedule, trust: Any | None = None,
                 agreement: bool = True):
        self.aux = aux
        self.schedule = schedule
        self.trust = trust
        self.measure_agreement = agreement

    def coef(self, step: int, recent_return: Callable[[], float | None]) -> float:
        """λ at env step ``step``: the schedule's, times the trust's gate where it has one
        (``trust returns``). Only ``until_reward`` and the gate ask for the recent return."""
        gate = getattr(self.trust, "gate", None)
        needs_return = self.schedule.kind == "until_reward" or gate is not None
        recent = recent_return() if needs_return else None
        coef = self.schedule(step, recent)
        return coef * gate(step, recent) if gate is not None else coef

    def measure(self, seed: int, budget: int, env_kwargs: dict[str, Any] | None = None,
                solved: float | None = None) -> int:
        """Before the first update: let a trust that judges the intuition as a policy
        measure it (``trust returns``; ``solved``: the task's solved return, for its
        competence test); the env steps it took (0 for other kinds)."""
        measure = getattr(self.trust, "measure", None)
        if measure is None or self.trust.measured:
            return 0
        return int(measure(seed, budget, env_kwargs, solved))

    def report(self) -> dict[str, Any] | None:
        """What the trust says about the run for result.json (``trust returns``), or None."""
        report = getattr(self.trust, "report", None)
        return report() if callable(report) else None

    def __call__(self, rollout: Rollout, step: int,
                 recent_return: Callable[[], float | None]) -> StepOut:
        coef = self.coef(step, recent_return)
        trust = self.trust
        with torch.no_grad():
            rows = self.aux.prepare(rollout.raw_obs)
            output = (rollout.output()
                      if trust is not None or self.measure_agreement else None)
            trained = rows
            if trust is not None:  # this rollout's evidence, then its rows
                trained = trust.step(rows, rollout.raw_obs, rollout.actions,
                                     rollout.advantages, output)
            # the agreement reads the rows' agreement columns, which trust leaves alone
            agreement = (float(self.aux.agreement(rows, output))
                         if self.measure_agreement else None)
        probe = getattr(trust, "probe", None)
        return StepOut(coef, trained, agreement, self.trust_mean(),
                       None if probe is None else probe.teacher_return,
                       None if probe is None else probe.random.mean)

    def trust_mean(self) -> float | None:
        mean = getattr(self.trust, "mean", None)
        value = mean() if callable(mean) else None
        return None if value is None else float(value)

    # -- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The run state the step holds: the schedule's latch and the trust's evidence."""
        state = getattr(self.trust, "state_dict", None)
        return {"schedule_latched_off": bool(self.schedule.latched_off),
                "trust": state() if callable(state) else None}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.schedule.latched_off = bool(state.get("schedule_latched_off", False))
        if self.trust is not None and state.get("trust") is not None:
            self.trust.load_state_dict(state["trust"])


__all__ = ["IntuitionStep", "Rollout", "StepOut"]
