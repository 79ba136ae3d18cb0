"""Small stand-ins used by the PPO tests: a hand-written auxiliary loss and toy envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces


class CartPoleLeanAux:
    """"Push the cart toward the pole's lean" written by hand against the AuxiliaryLoss
    protocol: q(push right) = 0.8 when the pole angle obs[2] > 0, else 0.2, and the hinge
    loss of docs/design.md on the policy's p(right), scaled by the row's confidence."""

    def __init__(self, coef: float = 1.0, schedule: str = "constant",
                 schedule_value: float | None = None, margin: float = 1.0) -> None:
        self.coef = coef
        self.schedule = schedule
        self.schedule_value = schedule_value
        self.env_id = "CartPole-v1"
        self.margin = margin
        self.prepare_calls = 0

    def prepare(self, raw_obs: torch.Tensor) -> torch.Tensor:
        # Columns: q(left), q(right), signed confidence s = 2 q(right) - 1, and |s|;
        # everything that does not depend on the policy is computed here, once per rollout.
        self.prepare_calls += 1
        right = torch.where(raw_obs[:, 2] > 0, 0.8, 0.2)
        s = 2.0 * right - 1.0
        return torch.stack((1.0 - right, right, s, s.abs()), dim=1)

    def loss(self, prepared: torch.Tensor, dist: torch.distributions.Distribution) -> torch.Tensor:
        # |s| * max(0, margin - y z) with y = sign(s), z = 2 p(right) - 1, written as
        # max(0, margin |s| - s z) since |s| >= 0.
        z = 2.0 * dist.probs[:, 1] - 1.0
        s, conf = prepared[:, 2], prepared[:, 3]
        return torch.clamp(self.margin * conf - s * z, min=0.0).mean()

    def agreement(self, prepared: torch.Tensor, dist: torch.distributions.Distribution) -> torch.Tensor:
        confident = prepared[:, 3] > 0
        if not bool(confident.any()):
            return torch.tensor(float("nan"))
        same = dist.probs.argmax(-1) == prepared[:, :2].argmax(-1)
        return same[confident].float().mean()


class CounterEnv(gym.Env):
    """obs = steps taken in this episode; reward 1 per step; never terminates unless
    ``terminate_at`` is set (the time limit comes from the registration)."""

    def __init__(self, terminate_at: int | None = None) -> None:
        self.observation_space = spaces.Box(0.0, 1e6, (1,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.terminate_at = terminate_at
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        self.t += 1
        terminated = self.terminate_at is not None and self.t >= self.terminate_at
        return np.array([float(self.t)], np.float32), 1.0, terminated, False, {}


HORIZON = 5
TRUNCATING_ENV = "shire-test/CounterTrunc-v0"
TERMINATING_ENV = "shire-test/CounterTerm-v0"


def register_test_envs() -> None:
    if TRUNCATING_ENV not in gym.registry:
        gym.register(TRUNCATING_ENV, entry_point=CounterEnv, max_episode_steps=HORIZON)
        gym.register(TERMINATING_ENV, entry_point=CounterEnv,
                     kwargs={"terminate_at": HORIZON}, max_episode_steps=100)
