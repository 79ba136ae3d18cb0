"""Evaluation episodes on their own, separately seeded environments."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shire_dsl.guide.episode import Episode
from shire_dsl.ppo.envs import make_vec_env
from shire_dsl.ppo.normalize import ObsNormalizer
from shire_dsl.ppo.policy import ActorCritic

MAX_EVAL_ENVS = 10
FINAL_EVAL = -1  # the check index of a run's final evaluation (result.json's final_eval)


def eval_seed(seed: int, check_index: int) -> int:
    """Seed of the evaluation envs of a run seeded ``seed``: for solve check ``check_index``
    (0-based), or for its final evaluation (``FINAL_EVAL``), which ``shire eval`` repeats.
    One definition for training and ``shire eval``, so that they agree."""
    if check_index == FINAL_EVAL:
        return seed + 500_000
    return seed + 1_000_000 * (check_index + 1)


def default_rollout_seed(run_seed: int) -> int:
    """Where a command that rolls out a run's policy starts when no --seed is given (eval,
    eval --record, explain, explain --suggest, fit --run): the seed of the run's final
    evaluation, one rule so that they all look at the episodes ``shire eval`` plays."""
    return eval_seed(run_seed, FINAL_EVAL)


class _Recorder:
    """The steps of each env's episode in progress; an episode is kept once it ends (as
    ``guide.episode.Episode``, the record every rollout makes), in the order the returns are
    (env by env)."""

    def __init__(self, n: int):
        self.steps: list[list[tuple]] = [[] for _ in range(n)]
        self.done: list[list[Episode]] = [[] for _ in range(n)]

    def step(self, i: int, obs, act, reward) -> None:
        self.steps[i].append((np.array(obs, copy=True), np.array(act, copy=True), float(reward)))

    def end(self, i: int, terminated: bool, final_obs) -> None:
        obs, act, rew = zip(*self.steps[i], strict=True)
        self.done[i].append(Episode(list(obs), list(act), list(rew), bool(terminated),
                                    np.array(final_obs, copy=True)))
        self.steps[i] = []

    def episodes(self) -> tuple[Episode, ...]:
        return tuple(ep for env_episodes in self.done for ep in env_episodes)


@dataclass(frozen=True)
class EvalResult:
    mean: float
    std: float
    episodes: int
    returns: tuple[float, ...]
    recorded: tuple[Episode, ...] = ()  # the episodes, with record=True
    steps: int = 0  # env steps the envs took (every env, its quota's episodes and beyond)

    def as_dict(self) -> dict:
        return {"mean": self.mean, "std": self.std, "episodes": self.episodes}


def evaluate(
    policy: ActorCritic,
    obs_norm: ObsNormalizer,
    env_id: str,
    episodes: int,
    seed: int,
    deterministic: bool = True,
    num_envs: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    record: bool = False,
) -> EvalResult:
    """Return statistics of ``episodes`` full episodes of ``policy`` (and, with ``record``,
    the episodes themselves: ``shire eval --record`` saves exactly what it evaluates).

    Episodes are spread evenly over the envs in advance (env i runs its own quota), so
    that short episodes are not over-represented, as SB3's ``evaluate_policy`` does.
    The observation normaliser is applied frozen (its statistics are not updated).
    """
    n = min(episodes, num_envs or MAX_EVAL_ENVS)
    quota = np.array([(episodes + i) // n for i in range(n)])
    envs = make_vec_env(env_id, n, env_kwargs=env_kwargs)
    rng = np.random.default_rng(seed)
    actor = policy.numpy_actor()
    discrete_obs = policy.space.discrete_obs
    low, high = policy.space.act_low, policy.space.act_high
    rec = _Recorder(n) if record else None
    try:
        obs, _ = envs.reset(seed=seed)
        done_count = np.zeros(n, np.int64)
        ep_ret = np.zeros(n, np.float64)
        returns: list[list[float]] = [[] for _ in range(n)]
        steps = 0
        while (done_count < quota).any():
            x = obs if discrete_obs else obs_norm(obs.astype(np.float32))
            if deterministic:
                act = actor.greedy(x, obs)
            else:
                act = actor.sample(x, rng, obs)
                if low is not None:
                    act = np.clip(act, low, high)
            before = obs.copy() if rec else obs  # copy=False envs: step() overwrites obs
            obs, reward, term, trunc, info = envs.step(act)
            steps += n
            ep_ret += reward
            for i in range(n) if rec else ():
                if done_count[i] < quota[i]:
                    rec.step(i, before[i], act[i], reward[i])
            for i in np.flatnonzero(term | trunc):
                if done_count[i] < quota[i]:
                    returns[i].append(float(ep_ret[i]))
                    done_count[i] += 1
                    if rec:  # same-step autoreset: the ending observation is in the info
                        rec.end(i, term[i], info["final_obs"][i])
                ep_ret[i] = 0.0
    finally:
        envs.close()
    flat = tuple(r for env_returns in returns for r in env_returns)
    arr = np.asarray(flat)
    return EvalResult(float(arr.mean()), float(arr.std()), len(flat), flat,
                      rec.episodes() if rec else (), steps)
