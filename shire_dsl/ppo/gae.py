"""Generalised advantage estimation, written once: PPO's update and ``shire explain --suggest``
both call it (SB3 keeps it in one place too, ``RolloutBuffer.compute_returns_and_advantage``)."""

from __future__ import annotations

import numpy as np


def gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, next_value: np.ndarray | float,
        gamma: float, lam: float) -> np.ndarray:
    """GAE(gamma, lam) advantages, a reverse loop over time (the first axis; any axes after
    it are envs, computed at once). ``dones[t]``: the episode ended after step t, so what
    follows is not bootstrapped (a time-limit cut folds its bootstrap into ``rewards[t]``);
    ``next_value``: V of the state after the last step. Computed in ``values``' dtype.

    Only the recurrence ``A_t = delta_t + gamma lam (1 - done_t) A_{t+1}`` is a loop: the
    TD errors and the factors are computed for every step at once, by the same operations
    in the same order as a step of the loop computes them (the same numbers), and a single
    env's loop runs on scalars of ``values``' dtype (numpy's per-array cost is most of a
    step's at one element)."""
    real = values.dtype.type
    gamma_, decay = real(gamma), real(gamma * lam)
    not_done = 1.0 - dones
    following = np.asarray(next_value)
    if following.dtype != values.dtype:  # another dtype would promote the last step: as written
        return _gae_loop(rewards, values, not_done, next_value, gamma_, decay)
    # V of each step's successor: the next step's, and next_value after the last
    successor = np.concatenate([values[1:], np.broadcast_to(following, values[:1].shape)])
    delta = rewards + gamma_ * successor * not_done - values
    factor = decay * not_done
    adv = np.empty_like(values)
    if values[0].size == 1:  # one env: the loop on scalars
        d, f, out = delta.reshape(-1), factor.reshape(-1), adv.reshape(-1)
        running = real(0.0)
        for t in range(d.shape[0] - 1, -1, -1):
            running = d[t] + f[t] * running
            out[t] = running
        return adv
    running = np.zeros_like(values[0])
    for t in range(values.shape[0] - 1, -1, -1):
        running = delta[t] + factor[t] * running
        adv[t] = running
    return adv


def _gae_loop(rewards, values, not_done, next_value, gamma_, decay) -> np.ndarray:
    """The recurrence step by step, each step's TD error in its own operations."""
    adv = np.zeros_like(values)
    running = np.zeros_like(values[0])
    for t in range(values.shape[0] - 1, -1, -1):
        delta = rewards[t] + gamma_ * next_value * not_done[t] - values[t]
        running = delta + decay * not_done[t] * running
        adv[t] = running
        next_value = values[t]
    return adv
