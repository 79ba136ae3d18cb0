"""The one GAE recurrence and the one episode loop, on cases worked by hand."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from shire_dsl.guide.episode import run_episode
from shire_dsl.ppo.gae import gae
from tests.ppo.helpers import HORIZON, TERMINATING_ENV, TRUNCATING_ENV


def test_gae_of_an_episode_matches_the_recursion():
    r, v, g, lam = np.array([1.0, 0.0, 2.0]), np.array([0.5, 1.0, 1.5]), 0.9, 0.8
    d = [r[0] + g * v[1] - v[0], r[1] + g * v[2] - v[1], r[2] + g * 3.0 - v[2]]  # truncated: V = 3
    want = [d[0] + g * lam * (d[1] + g * lam * d[2]), d[1] + g * lam * d[2], d[2]]
    assert np.allclose(gae(r, v, np.zeros(3), 3.0, g, lam), want)


def test_gae_does_not_reach_past_an_episode_end_and_keeps_envs_apart():
    g, lam = 0.9, 0.5
    r = np.array([[1.0, 1.0], [2.0, 2.0]], np.float32)
    v = np.array([[0.5, 0.5], [1.0, 1.0]], np.float32)
    dones = np.array([[1.0, 0.0], [0.0, 0.0]], np.float32)  # env 0's episode ends after t = 0
    adv = gae(r, v, dones, np.array([4.0, 4.0], np.float32), g, lam)
    assert adv.dtype == np.float32
    later = 2.0 + g * 4.0 - 1.0
    np.testing.assert_allclose(adv[:, 0], [1.0 - 0.5, later], rtol=1e-6)
    np.testing.assert_allclose(adv[:, 1], [1.0 + g * 1.0 - 0.5 + g * lam * later, later], rtol=1e-6)


def test_an_episode_records_what_it_saw_and_how_it_ended():
    env = gym.make(TERMINATING_ENV)
    ep = run_episode(env, lambda obs: 1, seed=0, to_env=lambda a: 1 - a)
    assert ep.terminated and len(ep.rewards) == HORIZON and ep.total == HORIZON
    assert [float(o[0]) for o in ep.obs] == list(range(HORIZON)) and ep.actions == [1] * HORIZON
    assert float(ep.final_obs[0]) == HORIZON
    cut = run_episode(gym.make(TRUNCATING_ENV), lambda obs: 0, seed=0)
    assert not cut.terminated and len(cut.obs) == HORIZON  # the time limit is no termination
    short = run_episode(env, lambda obs: 0, seed=0, max_steps=2)
    assert not short.terminated and len(short.obs) == 2 and float(short.final_obs[0]) == 2
