"""The roll-in (JSRL, geometric): the intuition acts greedily for the first steps of some
episodes, then hands over to the student for the rest of the episode.

An episode starts with a roll-in with probability ``share``; the roll-in goes on each step
with probability ``continue``, so its length is geometric (mean 1 / (1 − continue)). The
student starts in the states the intuition leads to; where the intuition is bad, the
episodes it spoils cost only their roll-in steps. The intuition's steps are counted in every
total, and kept out of the surrogate, the value loss and the training return (an episode with
a roll-in is not a student episode: the solve checks read student-only episodes). GAE needs
no cut: a roll-in is a prefix, so the student's advantages sum only the student's own steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from shire_dsl.guide.mechanism import Mechanism, StartContext

ROLLIN_SEED_TAG = 0x901717


class RollIn(Mechanism):
    kind = "rollin"

    def __init__(self, intuition: Any, settings: dict[str, float]):
        super().__init__(intuition, settings)
        self.share = float(settings["share"])
        self.cont = float(settings["continue"])
        if not 0 <= self.share < 1:
            raise ValueError(f"guide rollin: share must be in [0, 1) (got {self.share!r})")
        if not 0 <= self.cont < 1:
            raise ValueError(f"guide rollin: continue must be in [0, 1) (got {self.cont!r})")
        self.discrete = bool(intuition.spec.discrete_actions)
        self.rng = np.random.default_rng(ROLLIN_SEED_TAG)
        self.active: np.ndarray | None = None
        self._steps = self._teacher_steps = 0
        self._rollout_share: float | None = None
        self._half = self._mid = None

    def start(self, context: StartContext) -> int:
        self.rng = np.random.default_rng([ROLLIN_SEED_TAG, context.seed])
        if not self.discrete:
            import gymnasium as gym

            env = gym.make(context.env_id, **dict(context.env_kwargs))
            low, high = env.action_space.low, env.action_space.high
            env.close()
            self._mid, self._half = (high + low) / 2, (high - low) / 2
        return 0

    def take_over(self, raw_obs: np.ndarray, starts: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray] | None:
        n = starts.shape[0]
        if self.active is None:
            self.active = np.zeros(n, bool)
        u = self.rng.random(n)
        self.active = np.where(starts, u < self.share, self.active & (u < self.cont))
        self._steps += n
        if not self.active.any():
            return None
        self._teacher_steps += int(self.active.sum())
        pref = self.intuition.preferred_action(torch.as_tensor(np.asarray(raw_obs))).numpy()
        if not self.discrete:
            pref = (self._mid + pref * self._half).astype(np.float32)
        return self.active.copy(), pref

    def log(self) -> dict[str, float | None]:
        share = self._teacher_steps / self._steps if self._steps else None
        self._steps = self._teacher_steps = 0
        return {"rollin_share": share}

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "rng" in state:
            self.rng.bit_generator.state = state["rng"]
        self.active = None  # a resumed run starts fresh episodes


__all__ = ["RollIn"]
