"""A trained policy loaded from a run directory, for ``shire eval`` and ``shire explain``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.distributions import Distribution

from shire_dsl.io import runlog
from shire_dsl.ppo.config import PPOConfig
from shire_dsl.ppo.config_sources import load_saved_config
from shire_dsl.ppo.envs import SpaceInfo, env_space_info
from shire_dsl.ppo.evaluate import EvalResult, evaluate
from shire_dsl.ppo.normalize import ObsNormalizer
from shire_dsl.ppo.plan import plan_eval
from shire_dsl.ppo.policy import ActorCritic


@dataclass
class Agent:
    """The saved policy of a run, with the observation normaliser it was trained with."""

    config: PPOConfig
    policy: ActorCritic
    obs_norm: ObsNormalizer
    space: SpaceInfo
    step: int  # environment steps the policy was trained for

    def _inputs(self, raw_obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        if self.space.discrete_obs:
            return torch.as_tensor(np.asarray(raw_obs), dtype=torch.int64).reshape(-1)
        arr = np.asarray(raw_obs, dtype=np.float32).reshape(-1, self.space.obs_dim)
        return torch.from_numpy(np.ascontiguousarray(self.obs_norm(arr)))

    @torch.no_grad()
    def distribution(self, raw_obs: torch.Tensor | np.ndarray) -> Distribution:
        """π(·|s) for a batch of RAW observations (``[B, obs_dim]`` float, or ``[B]`` int
        for Discrete observations): ``Categorical`` or ``Normal(loc, scale)`` ``[B, D]``.
        The saved observation normaliser is applied here."""
        return self.policy.distribution(self._out(raw_obs))

    @torch.no_grad()
    def act(self, raw_obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        """The greedy action for each RAW observation: int64 ``[B]`` or float ``[B, D]``
        (the Gaussian mean, clipped to the action bounds)."""
        return self.policy.greedy(self._out(raw_obs))

    def _out(self, raw_obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        """The actor's output for RAW observations, the guide's bias included."""
        return self.policy.actor_out(self._inputs(raw_obs), self.policy.prior_bias(raw_obs))

    @torch.no_grad()
    def value(self, raw_obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        """V(s) ``[B]`` for RAW observations (in the scale of normalised rewards if the run
        normalised them)."""
        return self.policy.value(self._inputs(raw_obs))

    def evaluate(self, episodes: int | None = None, seed: int | None = None,
                 deterministic: bool | None = None, record: bool = False) -> EvalResult:
        """Run evaluation episodes on freshly seeded envs; each argument left as None is the
        run's final evaluation's (``plan.plan_eval``), so that evaluating the final
        checkpoint repeats result.json's ``final_eval``. ``record``: keep the episodes too
        (``EvalResult.recorded``)."""
        c, e = self.config, plan_eval(self.config, episodes, seed, deterministic)
        return evaluate(self.policy, self.obs_norm, c.env_id, e.episodes, e.seed,
                        deterministic=e.deterministic, env_kwargs=c.env_kwargs, record=record)


def guide_bias(config: PPOConfig, state: dict | None = None):
    """The logit bias the run's policy was trained with (its guide's prior, with the guide's
    checkpointed ``state``: the rows a gate dropped), or None: a run guided by a prior acts
    on its network's output plus the prior, here as in training."""
    if config.guide is None or config.intuition is None or "prior" not in config.guide:
        return None
    from shire_dsl.guide import load
    from shire_dsl.guide.mechanisms import policy_bias

    return policy_bias(config.guide, load(config.intuition, config.env_kwargs or None), state)


def load_agent(run_dir: str | Path, env_kwargs: dict[str, Any] | None = None) -> Agent:
    """Load the latest checkpoint of ``run_dir`` (weights only) with its saved config;
    ``env_kwargs`` are laid over the run's own (the env it is evaluated and exported on)."""
    run_dir = Path(run_dir)
    config = load_saved_config(run_dir / runlog.CONFIG_FILE)
    if env_kwargs:
        config = config.model_copy(update={"env_kwargs": {**config.env_kwargs, **env_kwargs}})
    ckpt_path = run_dir / runlog.CHECKPOINT_FILE
    if not ckpt_path.exists():
        raise FileNotFoundError(f"{run_dir}: no {runlog.CHECKPOINT_FILE} (run not started?)")
    state = runlog.load_checkpoint(ckpt_path)
    space = env_space_info(config.env_id, config.env_kwargs)
    policy = ActorCritic(space, config.hidden_sizes, config.log_std_init)
    try:
        policy.load_state_dict(state["policy"])
    except RuntimeError:  # the sizes differ: env kwargs that change a space
        raise ValueError(f"{run_dir}: the policy does not fit {config.env_id} made with env kwargs "
                         f"{config.env_kwargs} (its spaces differ from the ones it was trained on)") from None
    policy.eval()
    policy.prior = guide_bias(config, state.get("guide"))
    obs_norm = ObsNormalizer(space.obs_shape, config.normalize_obs, config.obs_clip)
    obs_norm.load_state_dict(state["obs_norm"])
    return Agent(config, policy, obs_norm, space, int(state["global_step"]))
