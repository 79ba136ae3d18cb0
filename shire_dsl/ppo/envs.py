"""Vector environments and what PPO needs to know about their spaces."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv


@dataclass(frozen=True)
class SpaceInfo:
    """The shapes PPO builds its buffers and networks from."""

    discrete_obs: bool  # Discrete(n) observations, one-hot encoded for the networks
    obs_dim: int  # n for Discrete(n), else the flattened Box size
    discrete_actions: bool
    act_dim: int  # number of actions for Discrete, else action dimensions
    act_low: np.ndarray | None  # Box bounds (actions are clipped to them)
    act_high: np.ndarray | None

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return () if self.discrete_obs else (self.obs_dim,)

    @property
    def act_shape(self) -> tuple[int, ...]:
        return () if self.discrete_actions else (self.act_dim,)


def space_info(obs_space: gym.Space, act_space: gym.Space) -> SpaceInfo:
    """Describe a single env's spaces; raise ValueError for spaces PPO does not support."""
    if isinstance(obs_space, spaces.Discrete):
        if obs_space.start != 0:
            raise ValueError("Discrete observation spaces must start at 0")
        discrete_obs, obs_dim = True, int(obs_space.n)
    elif isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1:
        discrete_obs, obs_dim = False, int(obs_space.shape[0])
    else:
        raise ValueError(f"unsupported observation space {obs_space}: need Discrete or 1-D Box")
    if isinstance(act_space, spaces.Discrete):
        if act_space.start != 0:
            raise ValueError("Discrete action spaces must start at 0")
        return SpaceInfo(discrete_obs, obs_dim, True, int(act_space.n), None, None)
    if isinstance(act_space, spaces.Box) and len(act_space.shape) == 1:
        low = act_space.low.astype(np.float32)
        high = act_space.high.astype(np.float32)
        return SpaceInfo(discrete_obs, obs_dim, False, int(act_space.shape[0]), low, high)
    raise ValueError(f"unsupported action space {act_space}: need Discrete or 1-D Box")


def _env_fn(env_id: str, env_kwargs: dict[str, Any]):
    def make() -> gym.Env:
        return gym.make(env_id, **env_kwargs)

    return make


def make_vec_env(
    env_id: str,
    num_envs: int,
    kind: str = "sync",
    env_kwargs: dict[str, Any] | None = None,
) -> VectorEnv:
    """``num_envs`` copies of ``env_id`` that autoreset in the SAME step.

    Same-step autoreset puts the observation that ended an episode in
    ``info["final_obs"]`` (mask ``info["_final_obs"]``) and returns the next episode's
    first observation in its place, so every stored transition is a real one and a
    time-limit truncation can bootstrap from the final observation's value. (Gymnasium's
    default NEXT_STEP mode would instead insert a dummy transition after each episode.)
    ``copy=False``: PPO copies each observation into its rollout buffer straight away.
    """
    fns = [_env_fn(env_id, dict(env_kwargs or {})) for _ in range(num_envs)]
    if kind == "async":
        return AsyncVectorEnv(fns, copy=False, autoreset_mode=AutoresetMode.SAME_STEP)
    if kind == "sync":
        return SyncVectorEnv(fns, copy=False, autoreset_mode=AutoresetMode.SAME_STEP)
    raise ValueError(f"vector_env must be 'sync' or 'async', not {kind!r}")


def env_space_info(env_id: str) -> SpaceInfo:
    """Space info of ``env_id`` without keeping the env."""
    env = gym.make(env_id)
    try:
        return space_info(env.observation_space, env.action_space)
    finally:
        env.close()
