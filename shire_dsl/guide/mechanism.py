"""The one interface through which an intuition guides training, and the run's set of them.

A *mechanism* acts on training through any of five hooks, each a no-op by default:

- ``logit_bias(raw_obs)``: added to the policy's logits (Discrete) or its mean (Box)
  wherever the policy acts or is scored: rollouts, old log-probs, the loss, greedy
  evaluation, export. Fixed per observation, so computed once per rollout;
- ``take_over(raw_obs, starts)``: who acts this step: a mask of envs whose action the
  mechanism chooses, and those actions; such steps are counted, and kept out of the
  surrogate, the value loss and the training return;
- ``reward(...)``: a term added to the env reward (before reward normalisation), and
  ``discount(step)``, a factor on gamma for GAE;
- ``loss_step``: the per-rollout loss term (an :class:`~shire_dsl.guide.step.IntuitionStep`:
  rows and λ), or None;
- ``log()``: what it adds to the metrics row of an update; and optionally ``labels`` with
  ``values()``, columns of its own per update (per evidence row, say) that the run writes
  to guide.csv, as a trust's go to trust.csv.

``start(context)`` runs before the first update and returns the env steps it spent (counted
in the run's steps and budget). The trainer (``ppo/``) and the SB3 adapter call :class:`Guide`,
which holds the run's mechanisms and combines their hooks; neither names a mechanism. A new
mechanism is one module with a class and one line in ``mechanism_classes()``
(``guide/mechanisms.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch


@dataclass(frozen=True)
class StartContext:
    """What a mechanism may read before training: the run's seed, budget, env and the
    task's solved return (None if the task has none)."""

    seed: int
    budget: int
    env_id: str
    env_kwargs: dict[str, Any]
    gamma: float
    solved: float | None


class Mechanism:
    """Base class: every hook is a no-op. ``kind`` names the mechanism (``GUIDE_KINDS``' key),
    ``settings`` its resolved settings (for config.toml and result.json)."""

    kind: str = ""

    def __init__(self, intuition: Any, settings: dict[str, float]):
        self.intuition = intuition
        self.settings = dict(settings)

    def start(self, context: StartContext) -> int:
        return 0

    def logit_bias(self, raw_obs: torch.Tensor) -> torch.Tensor | None:
        return None

    def take_over(self, raw_obs: np.ndarray, starts: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray] | None:
        return None

    def reward(self, reward: np.ndarray, next_raw: np.ndarray, ends: np.ndarray,
               terminated: np.ndarray, step: int) -> np.ndarray | None:
        """The term added to ``reward`` [N] for transitions into ``next_raw`` [N, ...]
        (``ends``: the episode ended there, ``next_raw`` then holding its final
        observation; ``terminated``: by termination), or None."""
        return None

    def discount(self, step: int) -> float:
        return 1.0

    @property
    def loss_step(self) -> Any | None:
        return None

    def observe(self, raw_obs: torch.Tensor, policy_out: torch.Tensor, student: torch.Tensor | None
                ) -> None:
        """Once per rollout, after the advantages: the rollout's raw observations, the
        policy's output on them (the bias included) and which samples the student chose."""

    def log(self) -> dict[str, float | None]:
        return {}

    @property
    def labels(self) -> tuple[str, ...]:
        """The guide.csv columns this mechanism fills each update (none by default)."""
        return ()

    def values(self) -> list[float | None]:
        """This update's values of ``labels``, in their order."""
        return []

    def report(self) -> dict[str, Any]:
        """What result.json records of this mechanism."""
        return {"kind": self.kind, **self.settings}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class Guide:
    """The run's mechanisms as one object the trainer calls (see the module docstring)."""

    def __init__(self, mechanisms: list[Mechanism]):
        self.mechanisms = list(mechanisms)
        takers = [m for m in self.mechanisms if type(m).take_over is not Mechanism.take_over]
        if len(takers) > 1:
            raise ValueError("guide: at most one mechanism may act for the student "
                             f"({', '.join(m.kind for m in takers)})")
        steps = [m.loss_step for m in self.mechanisms if m.loss_step is not None]
        if len(steps) > 1:
            raise ValueError("guide: at most one mechanism may add a loss term")
        self.loss_step = steps[0] if steps else None
        self._taker = takers[0] if takers else None
        self._biased = [m for m in self.mechanisms
                        if type(m).logit_bias is not Mechanism.logit_bias]
        self._shapers = [m for m in self.mechanisms if type(m).reward is not Mechanism.reward]

    @property
    def text(self) -> str:
        """The canonical text of the guide (``prior beta 1 floor 0.1 + rollin ...``), as the
        language prints it (``lang.guidance.format_guide``)."""
        from shire_dsl.lang.guidance import format_guide
        from shire_dsl.lang.model import GuidePart, GuideSpec

        return format_guide(GuideSpec(tuple(GuidePart(m.kind, tuple(m.settings.items()))
                                            for m in self.mechanisms)))

    @property
    def biases(self) -> bool:
        return bool(self._biased)

    @property
    def takes_over(self) -> bool:
        return self._taker is not None

    @property
    def shapes(self) -> bool:
        return bool(self._shapers)

    def start(self, context: StartContext) -> int:
        return sum(int(m.start(context)) for m in self.mechanisms)

    def logit_bias(self, raw_obs: torch.Tensor) -> torch.Tensor | None:
        total = None
        for m in self._biased:
            b = m.logit_bias(raw_obs)
            if b is not None:
                total = b if total is None else total + b
        return total

    def take_over(self, raw_obs: np.ndarray, starts: np.ndarray):
        return None if self._taker is None else self._taker.take_over(raw_obs, starts)

    def reward(self, reward: np.ndarray, next_raw: np.ndarray, ends: np.ndarray,
               terminated: np.ndarray, step: int) -> np.ndarray:
        for m in self._shapers:
            term = m.reward(reward, next_raw, ends, terminated, step)
            if term is not None:
                reward = reward + term.astype(reward.dtype, copy=False)
        return reward

    def discount(self, step: int) -> float:
        factor = 1.0
        for m in self.mechanisms:
            factor *= float(m.discount(step))
        return factor

    def observe(self, raw_obs: torch.Tensor, policy_out: torch.Tensor,
                student: torch.Tensor | None) -> None:
        for m in self.mechanisms:
            m.observe(raw_obs, policy_out, student)

    def log(self) -> dict[str, float | None]:
        row: dict[str, float | None] = {}
        for m in self.mechanisms:
            row.update(m.log())
        return row

    @property
    def labels(self) -> tuple[str, ...]:
        """Every mechanism's guide.csv columns, in order."""
        return tuple(label for m in self.mechanisms for label in m.labels)

    def values(self) -> list[float | None]:
        return [v for m in self.mechanisms for v in m.values()]

    def report(self) -> list[dict[str, Any]]:
        return [m.report() for m in self.mechanisms]

    def state_dict(self) -> dict[str, Any]:
        return {m.kind: m.state_dict() for m in self.mechanisms}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for m in self.mechanisms:
            if m.kind in state:
                m.load_state_dict(state[m.kind])


__all__ = ["Guide", "Mechanism", "StartContext"]
