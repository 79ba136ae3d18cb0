"""The logit prior inside Stable-Baselines3: the policy acts on f(s) + beta log q~(.|raw s)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

sb3 = pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.logger import KVWriter, Logger  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from shire_dsl.sb3 import IntuitionCallback, IntuitionPolicy  # noqa: E402

INTUITIONS = Path(__file__).resolve().parents[2] / "intuitions"
CARTPOLE = (INTUITIONS / "cartpole_angvel.intuit").read_text()
LANDER = (INTUITIONS / "lunarlander_lander.intuit").read_text()  # soft states

PENDULUM = """
intuition pendulum_pump for "Pendulum-v1" {
  observe theta_dot = obs[2]
  state spin {clockwise, counter} = threshold(theta_dot, 0.0)
  node torque {negative, positive} given spin {
    clockwise: 0.8, 0.2
    counter: 0.2, 0.8
  }
  actions box {
    0: torque
  }
}
"""


def _venv(env_id: str, n: int = 1, seed: int = 0) -> DummyVecEnv:
    venv = DummyVecEnv([lambda: gym.make(env_id) for _ in range(n)])
    venv.seed(seed)
    return venv


class _Records(KVWriter):
    def __init__(self):
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0):
        self.rows.append(dict(key_values))


def _logged(model: PPO) -> list[dict]:
    records = _Records()
    model.set_logger(Logger(None, [records]))
    return records.rows


def _model(env, text: str, guide: str | None, **kwargs) -> PPO:
    return PPO(IntuitionPolicy, env, n_steps=256, batch_size=64, n_epochs=2, seed=0,
               device="cpu", policy_kwargs=dict(intuition=text, guide=guide), **kwargs)


def _cartpole_obs(n: int = 512, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((n, 4)) * [1.0, 1.0, 0.1, 1.0]).astype(np.float32)


def _network_logits(policy: IntuitionPolicy, obs: torch.Tensor) -> torch.Tensor:
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


@pytest.mark.parametrize("beta,floor", [(1.0, 0.1), (2.0, 0.3)])
def test_the_logits_are_the_network_s_plus_the_prior_computed_by_hand(beta, floor):
    model = _model(_venv("CartPole-v1"), CARTPOLE, f"prior beta {beta:g} floor {floor:g}")
    policy = model.policy
    policy.set_training_mode(False)
    raw = _cartpole_obs()
    obs = torch.as_tensor(raw)
    # cartpole_angvel: lean right (theta + 0.5 theta_dot >= 0) -> push right with q 0.9
    right = (raw[:, 2] + 0.5 * raw[:, 3]) >= 0
    q_right = np.where(right, 0.9, 0.1)
    q = np.stack([1 - q_right, q_right], 1)
    prior = beta * np.log((1 - floor) * q + floor / 2)
    with torch.no_grad():
        expected = torch.log_softmax(_network_logits(policy, obs) + torch.as_tensor(prior,
                                     dtype=torch.float32), -1)
        dist = policy.get_distribution(obs).distribution
        actions = torch.as_tensor(np.arange(len(raw)) % 2)
        _, log_prob, _ = policy.evaluate_actions(obs, actions)
        sampled, _, forward_log_prob = policy(obs)
    torch.testing.assert_close(dist.logits, expected, rtol=0, atol=1e-6)
    torch.testing.assert_close(log_prob, expected.gather(1, actions[:, None]).squeeze(1),
                               rtol=0, atol=1e-6)
    torch.testing.assert_close(forward_log_prob, expected.gather(1, sampled[:, None]).squeeze(1),
                               rtol=0, atol=1e-6)
    predicted, _ = model.predict(raw, deterministic=True)
    assert np.array_equal(predicted, expected.argmax(-1).numpy())


@pytest.mark.parametrize("env_id,text", [("CartPole-v1", CARTPOLE), ("Pendulum-v1", PENDULUM),
                                         ("LunarLander-v3", LANDER)])
def test_with_an_all_zero_network_the_greedy_policy_is_the_intuition_s_preferred_action(
        env_id, text):
    model = _model(_venv(env_id), text, "prior beta 1 floor 0.1")
    policy = model.policy
    with torch.no_grad():
        policy.action_net.weight.zero_()
        policy.action_net.bias.zero_()
    space = model.observation_space
    space.seed(0)
    raw = np.stack([space.sample() for _ in range(512)])
    if env_id == "CartPole-v1":
        raw = _cartpole_obs()
    predicted, _ = model.predict(raw, deterministic=True)
    preferred = policy.intuition.preferred_action(torch.as_tensor(raw)).numpy()
    if isinstance(model.action_space, gym.spaces.Discrete):
        assert np.array_equal(predicted, preferred)
        assert len(set(preferred.tolist())) > 1  # the batch covers more than one row
    else:  # the mean is shifted by beta (1 - floor) t along the preferred sign
        assert np.array_equal(np.sign(predicted), preferred)
        np.testing.assert_allclose(np.abs(predicted), 0.9 * 0.6, rtol=1e-6)


class _Checks(IntuitionCallback):
    """After each rollout: what the buffer holds, against the prior of its raw observations."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.rollouts = 0
        self.bound = 0

    def _init_callback(self) -> None:
        super()._init_callback()
        policy = self.model.policy
        bind = policy.bind_bias

        def counting(obs, bias):
            self.bound += 1
            bind(obs, bias)

        policy.bind_bias = counting

    def _on_rollout_end(self) -> None:
        super()._on_rollout_end()
        buffer, policy = self.model.rollout_buffer, self.model.policy
        raw = buffer.raw_obs()
        expected = policy.guide.logit_bias(raw)
        torch.testing.assert_close(buffer.prior_bias, expected, rtol=0, atol=0)
        # the rollout's old log-probabilities were taken with the prior of the raw obs
        dist = policy.rollout_distribution(buffer.obs(), buffer.prior_bias)
        actions = torch.as_tensor(buffer.swap_and_flatten(buffer.actions)).reshape(-1).long()
        old = torch.as_tensor(buffer.swap_and_flatten(buffer.log_probs)).reshape(-1)
        torch.testing.assert_close(dist.log_prob(actions), old, rtol=0, atol=1e-5)
        if self.model.get_vec_normalize_env() is not None:
            assert not torch.allclose(buffer.obs(), raw)  # the policy saw normalised ones
            wrong = policy.guide.logit_bias(buffer.obs())
            assert not torch.equal(wrong, expected)  # so reading them as raw would differ
        self.rollouts += 1


@pytest.mark.parametrize("normalize,steps", [
    (False, 512), (True, 512), pytest.param(False, 2048, marks=pytest.mark.slow),
    pytest.param(True, 2048, marks=pytest.mark.slow)])
def test_a_short_training_with_the_prior_runs_and_scores_with_the_raw_observations_prior(
        normalize, steps):
    env = _venv("CartPole-v1", n=2)
    if normalize:
        env = VecNormalize(env, norm_reward=False)
    model = _model(env, CARTPOLE, "prior beta 1 floor 0.1")
    checks = _Checks()
    rows = _logged(model)
    model.learn(steps, callback=checks, log_interval=1)
    assert checks.rollouts == steps // (256 * 2)
    # every minibatch of every epoch had its bias: 512 samples / 64 x 2 epochs per rollout
    assert checks.bound == checks.rollouts * (512 // 64) * 2
    overruled = [r["train/prior_overruled"] for r in rows if "train/prior_overruled" in r]
    assert len(overruled) == checks.rollouts and all(0 <= v <= 1 for v in overruled)
    assert model.policy.intuition_coef == 0.0  # a prior alone: no hinge, no pull
    assert checks.trust is None


def test_save_and_load_keep_the_guide_and_a_normalised_policy_asks_for_its_env(tmp_path):
    env = VecNormalize(_venv("CartPole-v1"), norm_reward=False)
    model = _model(env, CARTPOLE, "prior beta 1.5 floor 0.2")
    model.learn(256, callback=IntuitionCallback())
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    policy = loaded.policy
    assert policy.policy_guide.text == "prior beta 1.5 floor 0.2"
    assert policy.biased and policy.normalized_obs
    obs = env.reset()
    with pytest.raises(RuntimeError, match="read_raw_from"):
        loaded.predict(obs, deterministic=True)
    policy.read_raw_from(env)
    got, _ = loaded.predict(obs, deterministic=True)
    want, _ = model.predict(obs, deterministic=True)
    assert np.array_equal(got, want)
    raw = torch.as_tensor(env.get_original_obs())
    logits = _network_logits(policy, torch.as_tensor(obs)) + policy.guide.logit_bias(raw)
    assert np.array_equal(got, logits.argmax(-1).numpy())


@pytest.mark.parametrize("guide,kind", [("rollin", "rollin"), ("prior + shaping", "shaping")])
def test_mechanisms_sb3_cannot_run_are_refused_by_name(guide, kind):
    with pytest.raises(ValueError, match=rf"'{kind}' needs .*SB3"):
        _model(_venv("CartPole-v1"), CARTPOLE, guide)


def test_training_with_the_prior_but_without_the_callback_is_an_error():
    model = _model(_venv("CartPole-v1"), CARTPOLE, "prior")
    with pytest.raises(RuntimeError, match="IntuitionCallback"):
        model.learn(256)


def test_the_hinge_and_the_prior_together_pull_and_bias():
    model = _model(_venv("CartPole-v1"), CARTPOLE, "hinge + prior beta 1 floor 0.1")
    policy = model.policy
    assert policy.biased and policy.policy_guide.hinge
    assert policy.intuition_coef == pytest.approx(policy.term.coef) and policy.intuition_coef > 0
    rows = _logged(model)
    model.learn(512, callback=IntuitionCallback(trust="off"), log_interval=1)
    losses = [r["train/intuition_loss"] for r in rows if "train/intuition_loss" in r]
    assert losses and all(math.isfinite(v) and v > 0 for v in losses)
    assert all("train/prior_overruled" in r for r in rows)
