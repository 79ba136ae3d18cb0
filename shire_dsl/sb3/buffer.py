"""A rollout buffer that keeps the raw observations and hands each minibatch its intuition rows
(and, under a logit prior, the prior's bias of its raw observations).

Under ``VecNormalize`` the buffer's observations are normalised, but an intuition reads raw
units. ``VecNormalize.get_original_obs()`` returns the raw version of the observation the
last ``step()``/``reset()`` returned. SB3 adds ``_last_obs`` to the buffer *after* the next
step, so the raw observation for slot ``pos`` is the one read after the previous step (or
at ``reset()``/``link()`` for the first slot): recorded exactly, not un-normalised later.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from stable_baselines3.common.vec_env import VecNormalize


class IntuitionRolloutBuffer(RolloutBuffer):
    """SB3's ``RolloutBuffer`` plus raw observations, per-sample intuition rows and the
    prior's bias of each sample's raw observation (``prior_bias`` [N, n], or None)."""

    def __init__(self, *args: Any, **kwargs: Any):
        self.venv: VecNormalize | None = None
        self.policy: Any = None
        self.intuition_rows: torch.Tensor | None = None
        self.prior_bias: torch.Tensor | None = None
        self._next_raw: np.ndarray | None = None
        super().__init__(*args, **kwargs)

    def link(self, policy: Any, venv: VecNormalize | None) -> None:
        """Hand rows to ``policy``; read raw observations from ``venv`` (None: none normalised)."""
        self.policy, self.venv = policy, venv
        self._next_raw = self._original_obs()

    def _original_obs(self) -> np.ndarray | None:
        if self.venv is None:
            return None
        return np.asarray(self.venv.get_original_obs()).reshape((self.n_envs, *self.obs_shape))

    def reset(self) -> None:
        super().reset()
        self.raw_observations = (np.zeros_like(self.observations)
                                 if getattr(self, "venv", None) is not None else None)
        self.intuition_rows = None
        self.prior_bias = None
        if getattr(self, "venv", None) is not None:
            self._next_raw = self._original_obs()

    def add(self, *args: Any, **kwargs: Any) -> None:
        if self.raw_observations is not None:
            self.raw_observations[self.pos] = self._next_raw
        super().add(*args, **kwargs)
        self._next_raw = self._original_obs()

    def raw_obs(self) -> torch.Tensor:
        """The rollout's raw observations [N, ...], in the order ``get()`` indexes them.

        Called once the rollout is complete and before ``get()`` flattens the buffer.
        """
        assert not self.generator_ready, "raw_obs() is read before get()"
        raw = self.observations if self.raw_observations is None else self.raw_observations
        return torch.as_tensor(self.swap_and_flatten(raw))

    def obs(self) -> torch.Tensor:
        """The rollout's observations as the policy sees them, flattened like ``raw_obs()``."""
        assert not self.generator_ready, "obs() is read before get()"
        return torch.as_tensor(self.swap_and_flatten(self.observations))

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None
                     ) -> RolloutBufferSamples:
        samples = super()._get_samples(batch_inds, env)
        if self.intuition_rows is not None and self.policy is not None:
            idx = torch.as_tensor(batch_inds, device=self.intuition_rows.device)
            self.policy.bind_rows(samples.observations, self.intuition_rows.index_select(0, idx))
        if self.prior_bias is not None and self.policy is not None:
            idx = torch.as_tensor(batch_inds, device=self.prior_bias.device)
            self.policy.bind_bias(samples.observations, self.prior_bias.index_select(0, idx))
        return samples
