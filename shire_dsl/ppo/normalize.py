"""Running observation and reward normalisation (the semantics of SB3's VecNormalize)."""

from __future__ import annotations

import numpy as np
import torch


class RunningMeanStd:
    """Mean and variance of a stream of batches (parallel Welford), kept in float64."""

    def __init__(self, shape: tuple[int, ...] = (), epsilon: float = 1e-4) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = float(epsilon)

    def update(self, batch: np.ndarray) -> None:
        b_mean = batch.mean(axis=0)
        b_var = batch.var(axis=0)
        b_count = batch.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        # asarray: a batch of scalars (rewards) gives numpy scalars, not 0-d arrays.
        self.mean = np.asarray(self.mean + delta * (b_count / total), np.float64)
        m2 = self.var * self.count + b_var * b_count + delta**2 * (self.count * b_count / total)
        self.var = np.asarray(m2 / total, np.float64)
        self.count = total

    def state_dict(self) -> dict[str, torch.Tensor | float]:
        return {
            "mean": torch.from_numpy(self.mean.copy()),
            "var": torch.from_numpy(self.var.copy()),
            "count": self.count,
        }

    def load_state_dict(self, state: dict) -> None:
        self.mean = state["mean"].numpy().astype(np.float64)
        self.var = state["var"].numpy().astype(np.float64)
        self.count = float(state["count"])


class ObsNormalizer:
    """``clip((obs - mean) / sqrt(var + eps))``; identity when disabled."""

    def __init__(self, shape: tuple[int, ...], enabled: bool, clip: float = 10.0) -> None:
        self.enabled = enabled
        self.clip = clip
        self.rms = RunningMeanStd(shape)
        self._refresh()

    def _refresh(self) -> None:
        # Cached in float32 so that per-step normalisation is two cheap numpy ops.
        self._mean = self.rms.mean.astype(np.float32)
        self._inv_std = (1.0 / np.sqrt(self.rms.var + 1e-8)).astype(np.float32)

    def __call__(self, obs: np.ndarray, update: bool = False) -> np.ndarray:
        if not self.enabled:
            return obs
        if update:
            self.rms.update(obs)
            self._refresh()
        out = (obs - self._mean) * self._inv_std
        return np.clip(out, -self.clip, self.clip, out=out)

    def state_dict(self) -> dict:
        return {"enabled": self.enabled, "clip": self.clip, **self.rms.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.enabled = bool(state["enabled"])
        self.clip = float(state["clip"])
        self.rms.load_state_dict(state)
        self._refresh()


class RewardNormalizer:
    """Scale rewards by the running std of the discounted return (not the reward itself)."""

    def __init__(self, num_envs: int, gamma: float, enabled: bool, clip: float = 10.0) -> None:
        self.enabled = enabled
        self.gamma = gamma
        self.clip = clip
        self.rms = RunningMeanStd(())
        self.returns = np.zeros(num_envs, np.float64)

    def __call__(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        if not self.enabled:
            return reward
        self.returns = self.returns * self.gamma + reward
        self.rms.update(self.returns)
        self.returns[done] = 0.0
        scaled = reward / np.sqrt(self.rms.var + 1e-8)
        return np.clip(scaled, -self.clip, self.clip)

    def reset(self) -> None:
        self.returns[:] = 0.0

    def state_dict(self) -> dict:
        return {"enabled": self.enabled, **self.rms.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.enabled = bool(state["enabled"])
        self.rms.load_state_dict(state)
