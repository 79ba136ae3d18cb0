"""Generalised advantage estimation, written once: PPO's update and ``shire explain --suggest``
both call it (SB3 keeps it in one place too, ``RolloutBuffer.compute_returns_and_advantage``)."""

from __future__ import annotations

import numpy as np


def gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, next_value: np.ndarray | float,
        gamma: float, lam: float) -> np.ndarray:
    """GAE(gamma, lam) advantages, a reverse loop over time (the first axis; any axes after
    it are envs, computed at once). ``dones[t]``: the episode ended after step t, so what
    follows is not bootstrapped (a time-limit cut folds its bootstrap into ``rewards[t]``);
    ``next_value``: V of the state after the last step. Computed in ``values``' dtype."""
    real = values.dtype.type
    gamma_, decay = real(gamma), real(gamma * lam)
    adv = np.zeros_like(values)
    running = np.zeros_like(values[0])
    not_done = 1.0 - dones
    for t in range(values.shape[0] - 1, -1, -1):
        delta = rewards[t] + gamma_ * next_value * not_done[t] - values[t]
        running = delta + decay * not_done[t] * running
        adv[t] = running
        next_value = values[t]
    return adv
