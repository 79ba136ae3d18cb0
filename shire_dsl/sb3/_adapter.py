"""The one place this package touches the intuition-loss API of ``shire_dsl.compiler``.

Everything else in ``shire_dsl.sb3`` calls :func:`intuition_term` and the methods of the
object it returns, so that a change of the compiler's loss API is a change here only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput, PolicyOutput


def policy_output(dist: torch.distributions.Distribution) -> PolicyOutput:
    """The loss's view of SB3's torch distribution (``Categorical`` or ``Normal``), in the graph."""
    if isinstance(dist, torch.distributions.Categorical):
        return CategoricalOutput(dist.logits, dist.probs)  # torch normalises the logits
    if isinstance(dist, torch.distributions.Normal):
        return GaussianOutput(dist.loc, dist.scale)
    raise TypeError(f"IntuitionPolicy supports Discrete and Box actions; SB3 gave a "
                    f"{type(dist).__name__} distribution")


@dataclass(frozen=True)
class IntuitionTerm:
    """One intuition's loss as this package uses it.

    ``prepare(raw_obs)``: per-sample rows [N, K] (the loss's and the agreement's), once per
    rollout. ``loss(rows, dist)``: a differentiable scalar from ``rows[idx]`` and the current
    policy's torch distribution on the same samples. ``agreement(rows, dist)``: a scalar in
    [0, 1] (nan if no row is confident). ``scale_rows(rows, weight)``: each sample's loss
    weighted by ``weight`` [N]. ``new_trust(kind)``: a run's per-evidence-row trust.
    """

    _loss: Any

    @property
    def coef(self) -> float:
        return float(self._loss.coef)

    @property
    def schedule(self) -> tuple[str, float | None, int | None]:
        """The file's λ schedule: (``constant`` | ``linear`` | ``until_reward``, its value,
        until_reward's window of episodes)."""
        return self._loss.schedule, self._loss.schedule_value, self._loss.schedule_window

    def check_observations(self, sample: torch.Tensor) -> None:
        """Raise the compiler's ObservationError if the intuition cannot read ``sample`` [1, ...]."""
        self._loss.encode(sample)

    def prepare(self, raw_obs: torch.Tensor) -> torch.Tensor:
        return self._loss.prepare(raw_obs)

    def loss(self, rows: torch.Tensor, dist: torch.distributions.Distribution) -> torch.Tensor:
        return self._loss.loss(rows, policy_output(dist))

    def agreement(self, rows: torch.Tensor, dist: torch.distributions.Distribution) -> torch.Tensor:
        return self._loss.agreement(rows, policy_output(dist))

    def scale_rows(self, rows: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        return self._loss.scale_rows(rows, weight)

    def new_trust(self, kind: str | None = None) -> TrustTerm | None:
        """This run's per-evidence-row trust (``kind`` None: the intuition file's, else the
        compiler's default); None where it resolves to off."""
        trust = self._loss.new_trust(kind)
        return None if trust is None else TrustTerm(trust)


@dataclass(frozen=True)
class TrustTerm:
    """Per-evidence-row trust for one run (``shire_dsl.guide.trust``): ``step`` once per
    rollout adds the rollout's evidence and returns its rows scaled by trust."""

    _trust: Any

    def step(self, rows: torch.Tensor, raw_obs: torch.Tensor, actions: torch.Tensor,
             advantages: torch.Tensor, dist: torch.distributions.Distribution) -> torch.Tensor:
        return self._trust.step(rows, raw_obs, actions, advantages, policy_output(dist))

    def mean(self) -> float:
        return float(self._trust.mean())

    def values(self) -> torch.Tensor:
        return self._trust.values()

    def state_dict(self) -> dict[str, Any]:
        return self._trust.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._trust.load_state_dict(state)

    def __getattr__(self, name: str) -> Any:
        # trust returns judges the intuition as a policy: its probe and gate pass through
        if name in RETURNS_API:
            return getattr(self._trust, name)
        raise AttributeError(name)


# What the intuition step reads of a trust that measures the intuition (guide/returns.py).
RETURNS_API = ("gate", "measure", "measured", "probe", "report")


def intuition_term(intuition: Any) -> IntuitionTerm:
    """The loss of a compiled intuition (``shire_dsl.load`` / ``compile_source``)."""
    return IntuitionTerm(intuition)
