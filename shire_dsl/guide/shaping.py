"""Shaping from the intuition's value (HuRL): r̃ = r + (1 − λ) γ h(s′), and GAE discounts by λγ.

h is the intuition's own discounted Monte Carlo value per evidence row, from ``episodes``
greedy episodes of the intuition before training (their steps are counted). A row those
episodes never reach gets the lowest value seen: a pessimistic h is the safe side (an
optimistic one pulls toward states it overrates). h is 0 at a true terminal and read at the
final observation of a truncated episode. λ rises linearly from ``lambda`` to 1 over ``rise``
env steps, when the task's own reward and discount are restored.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from shire_dsl.guide.mechanism import Mechanism, StartContext

SHAPING_EPISODES = 10
SHAPING_SEED_TAG = 0x5A9E


class Shaping(Mechanism):
    kind = "shaping"

    def __init__(self, intuition: Any, settings: dict[str, float]):
        super().__init__(intuition, settings)
        self.lambda0 = float(settings["lambda"])
        self.rise = float(settings["rise"])
        if not 0 <= self.lambda0 <= 1:
            raise ValueError(f"guide shaping: lambda must be in [0, 1] (got {self.lambda0!r})")
        if not self.rise > 0:
            raise ValueError(f"guide shaping: rise must be > 0 (got {self.rise!r})")
        self.gamma = 0.99
        self.h: np.ndarray | None = None  # [E]
        self.teacher_return: float | None = None
        self._lambda: float | None = None

    def lam(self, step: int) -> float:
        return min(1.0, self.lambda0 + (1.0 - self.lambda0) * step / self.rise)

    def start(self, context: StartContext) -> int:
        import gymnasium as gym

        from shire_dsl.guide.episode import run_episode
        from shire_dsl.guide.probe import Teacher, tagged_seed

        self.gamma = context.gamma
        if self.h is not None:  # resumed
            return 0
        env = gym.make(self.intuition.env_id, **dict(context.env_kwargs))
        E = self.intuition.ir.n_evidence
        total, weight = np.zeros(E), np.zeros(E)
        steps, returns = 0, []
        seed = tagged_seed(SHAPING_SEED_TAG, context.seed)
        try:
            teacher = Teacher(self.intuition, env.action_space)
            for i in range(SHAPING_EPISODES):
                ep = run_episode(env, teacher.act, seed + i)
                steps += len(ep.rewards)
                returns.append(ep.total)
                g, togo = 0.0, np.zeros(len(ep.rewards))
                for t in range(len(ep.rewards) - 1, -1, -1):
                    g = ep.rewards[t] + self.gamma * g
                    togo[t] = g
                m = self._memberships(np.stack(ep.obs))  # [T, E]
                total += togo @ m
                weight += m.sum(0)
        finally:
            env.close()
        seen = weight > 1e-9
        h = np.zeros(E)
        h[seen] = total[seen] / weight[seen]
        h[~seen] = h[seen].min() if seen.any() else 0.0
        self.h = h
        self.teacher_return = float(np.mean(returns))
        return steps

    def _memberships(self, raw: np.ndarray) -> np.ndarray:
        e = self.intuition.encode(torch.as_tensor(raw), torch.float64)
        if e.is_floating_point():
            return e.numpy()
        return np.eye(self.intuition.ir.n_evidence)[e.numpy()]

    def reward(self, reward: np.ndarray, next_raw: np.ndarray, ends: np.ndarray,
               terminated: np.ndarray, step: int) -> np.ndarray | None:
        lam = self._lambda = self.lam(step)
        if lam >= 1.0 or self.h is None:
            return None
        value = self._memberships(np.asarray(next_raw)) @ self.h
        value[terminated] = 0.0
        return ((1.0 - lam) * self.gamma * value).astype(np.float32)

    def discount(self, step: int) -> float:
        return self.lam(step)

    def log(self) -> dict[str, float | None]:
        return {"shaping_lambda": self._lambda}

    def report(self) -> dict[str, Any]:
        return {**super().report(), "teacher_return": self.teacher_return,
                "episodes": SHAPING_EPISODES}

    def state_dict(self) -> dict[str, Any]:
        return {"h": None if self.h is None else self.h.tolist(),
                "teacher_return": self.teacher_return}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("h") is not None:
            self.h = np.asarray(state["h"], dtype=np.float64)
            self.teacher_return = state.get("teacher_return")


__all__ = ["Shaping"]
