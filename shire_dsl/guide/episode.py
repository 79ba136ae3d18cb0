"""One episode of one env under any way of acting: the loop ``shire rollout``, ``shire explain``
(its table and ``--suggest``) and trust returns' probe share. ``Episode`` is also what
``ppo.evaluate`` records of its vector envs (``shire eval --record``, ``shire fit --run``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Episode:
    """What one episode saw: the observation before each step, the action chosen there,
    the rewards, whether it ended by termination (else a time limit or ``max_steps``),
    and the observation after its last step."""

    obs: list[np.ndarray]
    actions: list[Any]
    rewards: list[float]
    terminated: bool
    final_obs: np.ndarray

    @property
    def total(self) -> float:
        return float(sum(self.rewards))


def run_episode(env: Any, act: Callable[[np.ndarray], Any], seed: int,
                max_steps: int | None = None,
                to_env: Callable[[Any], Any] | None = None) -> Episode:
    """Reset ``env`` with ``seed`` and step it until the episode ends (or ``max_steps``):
    ``act(obs)`` chooses each action (recorded as it returns it), ``to_env(action)`` is
    what ``env.step`` is given (a clipped or converted copy; the action itself if None)."""
    obs, _ = env.reset(seed=seed)
    seen, actions, rewards = [], [], []
    while True:
        seen.append(np.array(obs, copy=True))  # an env may reuse its observation buffer
        action = act(obs)
        actions.append(action)
        obs, reward, term, trunc, _ = env.step(action if to_env is None else to_env(action))
        rewards.append(float(reward))
        if term or trunc or (max_steps is not None and len(rewards) >= max_steps):
            return Episode(seen, actions, rewards, bool(term), np.array(obs, copy=True))
