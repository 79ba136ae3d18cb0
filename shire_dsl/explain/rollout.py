"""The explain side's rollouts: an intuition acting alone, and a run's policy sampled.

``rollout_intuition`` acts greedily on an intuition alone (the argmax of q mapped to an
env action) next to a uniformly random policy: a sanity check before training with it
(``shire rollout``). ``greedy_episodes`` runs a trained policy greedily (``shire
explain``'s table); ``collect`` samples its actions and scores each step by GAE with the
run's own value function (``--suggest``). Every episode is ``guide.episode.run_episode``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shire_dsl.guide import probe
from shire_dsl.guide.episode import Episode, run_episode
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from shire_dsl.ppo.gae import gae


@dataclass(frozen=True)
class RolloutResult:
    env_id: str
    episodes: int
    seed: int
    intuition_returns: tuple[float, ...]
    random_returns: tuple[float, ...]
    solved_reward: float | None = None  # the task's solved return, where known

    def verdict(self) -> dict[str, Any]:
        """What ``trust returns`` (the default trust, its default competence bar) would make
        of these episodes: whether the teacher is clearly better than random, the bar, and
        whether it would guide. The probe's own tests (guide/probe.py), on these episodes."""
        from shire_dsl.guide.trust import TrustSettings

        p = probe.Probe(self.seed, probe.Returns(self.intuition_returns, 0),
                        probe.Returns(self.random_returns, 0),
                        competence=TrustSettings().competence, solved=self.solved_reward)
        useful, competent = p.useful(), p.competent()
        return {"better_than_random": useful, "solved_reward": self.solved_reward,
                "competence_bar": p.bar, "competent": competent,
                "would_guide": useful and competent}

    @property
    def intuition_mean(self) -> float:
        return float(np.mean(self.intuition_returns))

    @property
    def random_mean(self) -> float:
        return float(np.mean(self.random_returns))

    def as_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id, "episodes": self.episodes, "seed": self.seed,
            "intuition_mean": self.intuition_mean,
            "intuition_std": float(np.std(self.intuition_returns)),
            "random_mean": self.random_mean, "random_std": float(np.std(self.random_returns)),
            **self.verdict(),
        }


def rollout_intuition(intuition, episodes: int = 10, seed: int = 0,
                      max_steps: int | None = None,
                      env_kwargs: dict[str, Any] | None = None) -> RolloutResult:
    """Mean return of acting greedily on ``intuition`` alone, and of a random policy, on
    the env it was checked against (its file's ``with`` keywords under the caller's),
    ``env_kwargs`` laid over that: the teacher that ``trust returns`` measures before
    training (guide/probe.py)."""
    import gymnasium as gym

    kwargs = {**intuition.checked.env_kwargs, **dict(env_kwargs or {})}
    env = gym.make(intuition.env_id, **kwargs)
    try:
        teacher = probe.Teacher(intuition, env.action_space)
        ours = [run_episode(env, teacher.act, seed + i, max_steps).total for i in range(episodes)]
        rand = probe.RandomPolicy(env.action_space, seed)
        theirs = [run_episode(env, rand.act, seed + i, max_steps).total for i in range(episodes)]
    finally:
        env.close()
    from shire_dsl.ppo.config import solved_reward_of

    return RolloutResult(intuition.env_id, episodes, seed, tuple(ours), tuple(theirs),
                         solved_reward_of(intuition.env_id))


def _greedy(agent, obs: np.ndarray) -> Any:
    act = agent.act(np.asarray(obs)[None])[0]
    return int(act) if act.dim() == 0 else act.numpy()


def greedy_episodes(agent: Any, episodes: int, seed: int) -> list[Episode]:
    """``episodes`` episodes of ``agent``'s greedy policy on the env it trained on, episode k
    on env seed ``seed + k``."""
    import gymnasium as gym

    config = agent.config
    env = gym.make(config.env_id, **dict(config.env_kwargs or {}))
    try:
        return [run_episode(env, lambda o: _greedy(agent, o), seed + k) for k in range(episodes)]
    finally:
        env.close()


@dataclass
class Rollout:
    """Samples of the run's stochastic policy: raw observations, the actions taken (as the
    trainer stores them: Box actions before clipping), GAE advantages, each sample's
    episode, and the policy's output on every observation."""

    obs: np.ndarray
    actions: np.ndarray
    advantages: np.ndarray
    episode: np.ndarray
    output: CategoricalOutput | GaussianOutput
    returns: list[float] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(self.advantages.shape[0])


def _sample_action(agent: Any, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action of the stochastic policy, drawn with ``rng`` (numpy, so it is seeded)."""
    dist = agent.distribution(np.asarray(obs)[None])
    if isinstance(dist, torch.distributions.Categorical):
        p = dist.probs[0].double().numpy()
        return np.asarray(rng.choice(p.shape[0], p=p / p.sum()))
    loc, scale = dist.loc[0].double().numpy(), dist.scale[0].double().numpy()
    return loc + scale * rng.standard_normal(loc.shape)


def _reward_scale(run_dir: Path, config: Any) -> tuple[float, float]:
    """What the trainer divided rewards by (the saved return std), and its clip."""
    if not config.normalize_reward:
        return 1.0, math.inf
    from shire_dsl.io import runlog

    state = runlog.load_checkpoint(run_dir / runlog.CHECKPOINT_FILE)["reward_norm"]
    return math.sqrt(float(np.asarray(state["var"])) + 1e-8), float(config.reward_clip)


def _scored_episode(env: Any, agent: Any, rng: np.random.Generator, seed: int, scale: tuple[float, float]
             ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, float]:
    """Observations, actions, GAE advantages and the return of one episode."""
    c = agent.config
    box = not agent.space.discrete_actions
    ep = run_episode(env, lambda obs: _sample_action(agent, obs, rng), seed,
                     to_env=lambda a: np.clip(a, agent.space.act_low, agent.space.act_high) if box
                     else int(a))
    r = np.clip(np.asarray(ep.rewards) / scale[0], -scale[1], scale[1])
    values = agent.value(np.stack(ep.obs)).double().numpy()
    last = 0.0 if ep.terminated else float(agent.value(ep.final_obs[None])[0])
    return ep.obs, ep.actions, gae(r, values, np.zeros_like(values), last, c.gamma, c.gae_lambda), ep.total


def collect(run_dir: str | Path, agent: Any, episodes: int, seed: int) -> Rollout:
    """Roll out ``agent`` (the run's, ``load_agent(run_dir)``) for ``episodes`` episodes,
    episode k on env seed ``seed + k``, actions drawn from a generator seeded by ``seed``."""
    import gymnasium as gym

    config = agent.config
    env = gym.make(config.env_id, **dict(config.env_kwargs or {}))
    rng = np.random.default_rng(seed)
    scale = _reward_scale(Path(run_dir), config)
    obs, acts, adv, ep, returns = [], [], [], [], []
    try:
        for k in range(episodes):
            o, a, g, total = _scored_episode(env, agent, rng, seed + k, scale)
            obs += o
            acts += a
            adv.append(g)
            ep.append(np.full(len(o), k))
            returns.append(total)
    finally:
        env.close()
    x = np.stack(obs)
    from shire_dsl.guide.policy_output import from_distribution

    return Rollout(x, np.stack(acts), np.concatenate(adv), np.concatenate(ep),
                   from_distribution(agent.distribution(x)), returns)
