"""The one place this package touches the intuition-loss API of ``shire_dsl.compiler``.

Everything else in ``shire_dsl.sb3`` calls :func:`intuition_term` and the methods of the
object it returns, so that a change of the compiler's loss API is a change here only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from shire_dsl.guide.mechanism import Guide, Mechanism
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput, PolicyOutput


def policy_output(dist: torch.distributions.Distribution) -> PolicyOutput:
    """The loss's view of SB3's torch distribution (``Categorical`` or ``Normal``), in the graph."""
    if isinstance(dist, torch.distributions.Categorical):
        return CategoricalOutput(dist.logits, dist.probs)  # torch normalises the logits
    if isinstance(dist, torch.distributions.Normal):
        return GaussianOutput(dist.loc, dist.scale)
    raise TypeError(f"IntuitionPolicy supports Discrete and Box actions; SB3 gave a "
                    f"{type(dist).__name__} distribution")


def guide_output(dist: torch.distributions.Distribution) -> torch.Tensor:
    """What a guide's ``observe`` reads of the policy: the logits (Categorical) or the mean."""
    return dist.logits if isinstance(dist, torch.distributions.Categorical) else dist.loc


# The hooks of the Guide interface that SB3's own collect_rollouts and train() leave no room
# for (who acts, the reward, the discount, a second loss term).
_NOT_IN_SB3 = ("take_over", "reward", "discount")


@dataclass(frozen=True)
class PolicyGuide:
    """A policy's guide (``guide/mechanisms.py``) as SB3 runs it: its canonical ``text``,
    whether the hinge pulls (``hinge``: the intuition loss, ``IntuitionTerm``), and the
    :class:`~shire_dsl.guide.mechanism.Guide` of its other mechanisms (None if none), whose
    ``logit_bias`` the policy adds wherever it acts and which the callback starts, observes
    and logs."""

    text: str
    hinge: bool
    guide: Guide | None

    @property
    def biases(self) -> bool:
        return self.guide is not None and self.guide.biases


def policy_guide(text: str | None, intuition: Any) -> PolicyGuide:
    """The guide of ``text`` (None: the intuition file's guide clause, else the default), as
    our trainer resolves it; ValueError for a mechanism SB3 cannot run, naming it."""
    from shire_dsl.guide.mechanisms import build_guide, guide_text, resolve_parts

    canonical = guide_text(text, intuition)
    parts = resolve_parts(canonical)
    hinge = any(kind == "hinge" for kind, _ in parts)
    guide = build_guide([p for p in parts if p[0] != "hinge"], intuition)
    for m in guide.mechanisms if guide is not None else ():
        hooks = [h for h in _NOT_IN_SB3 if getattr(type(m), h) is not getattr(Mechanism, h)]
        hooks += ["a loss term"] if m.loss_step is not None else []
        if hooks:
            raise ValueError(
                f"guide {canonical!r}: {m.kind!r} needs {', '.join(hooks)}, which the SB3 "
                f"adapter does not run (its collect_rollouts and train() are SB3's own); in "
                f"SB3 a guide may use the hinge and the mechanisms that bias the logits")
    return PolicyGuide(canonical, hinge, guide)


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
