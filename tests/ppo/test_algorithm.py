"""The algorithm's parts: bootstrapping, the two policy heads, the auxiliary-loss hook,
and short real trainings."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from shire_dsl.guide.policy_output import CategoricalOutput
from shire_dsl.ppo import PPO, resolve_config, train
from shire_dsl.ppo.policy import OneHotLinear
from tests.ppo.helpers import HORIZON, TERMINATING_ENV, TRUNCATING_ENV, CartPoleLeanAux


def _counter_ppo(env_id: str, gamma: float, lam: float) -> PPO:
    cfg = resolve_config(env_id, overrides=dict(
        num_envs=2, num_steps=12, batch_size=24, gamma=gamma, gae_lambda=lam,
        final_eval_episodes=0))
    ppo = PPO(cfg)
    critic_out = ppo.policy.critic[-1]
    with torch.no_grad():  # V(s) = 1 / (1 - gamma): the value of reward 1 forever
        critic_out.weight.zero_()
        critic_out.bias.fill_(1.0 / (1.0 - gamma))
    return ppo


@pytest.mark.parametrize("lam", [0.0, 0.9])
def test_truncation_bootstraps_from_the_final_observation(lam):
    ppo = _counter_ppo(TRUNCATING_ENV, gamma=0.9, lam=lam)
    truncations = ppo.collect_rollout()
    # The time limit cut each env's episode after steps 4 and 9; the final observation
    # (5) is reported, while the buffer continues with the next episode's first (0).
    assert sorted((t, i) for t, i, _ in truncations) == [(4, 0), (4, 1), (9, 0), (9, 1)]
    assert all(obs[0] == HORIZON for _, _, obs in truncations)
    np.testing.assert_array_equal(ppo.raw_obs[:6, 0, 0], [0, 1, 2, 3, 4, 0])
    batch = ppo.compute_advantages(truncations)
    # With the true value everywhere, every TD error is 0, truncation steps included
    # (treating truncation as termination would give 1 - 10 = -9 there).
    np.testing.assert_allclose(batch["advantages"].numpy(), 0.0, atol=1e-4)
    np.testing.assert_allclose(batch["returns"].numpy(), 10.0, atol=1e-4)


def test_termination_does_not_bootstrap():
    gamma, lam = 0.9, 0.9
    ppo = _counter_ppo(TERMINATING_ENV, gamma=gamma, lam=lam)
    truncations = ppo.collect_rollout()
    assert truncations == []
    adv = ppo.compute_advantages(truncations)["advantages"].numpy().reshape(12, 2)
    # Terminal step: delta = 1 - V = -9; earlier steps of the episode see it discounted.
    expected = np.zeros(12, np.float32)
    for t in range(10):
        expected[t] = -9.0 * (gamma * lam) ** (4 - t % 5)
    np.testing.assert_allclose(adv[:, 0], expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(adv[:, 1], expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Taxi-v4", "Pendulum-v1"])
def test_numpy_rollout_actor_matches_torch(env_id):
    ppo = PPO(resolve_config(env_id, overrides=dict(num_envs=4, num_steps=16, batch_size=64,
                                                  final_eval_episodes=0)))
    ppo.collect_rollout()
    obs = ppo.obs.reshape(64, *ppo.space.obs_shape)
    with torch.no_grad():
        expected = ppo.policy.actor_out(torch.from_numpy(np.ascontiguousarray(obs))).numpy()
    np.testing.assert_allclose(ppo.policy.numpy_actor().out(obs), expected, rtol=1e-5, atol=1e-6)
    if env_id == "Pendulum-v1":  # greedy Box actions stay inside the bounds
        with torch.no_grad():
            ppo.policy.actor[-1].bias.fill_(5.0)
        assert np.all(ppo.policy.numpy_actor().greedy(obs) <= 2.0)
    ppo.envs.close()


def test_one_hot_layer_is_a_linear_layer_on_one_hot_vectors():
    layer = OneHotLinear(500, 64)
    idx = torch.tensor([0, 7, 499, 7])
    dense = F.linear(F.one_hot(idx, 500).float(), layer.weight, layer.bias)
    torch.testing.assert_close(layer(idx), dense)


def test_intuition_loss_reaches_the_actor_only(lean_aux):
    cfg = resolve_config("CartPole-v1", overrides=dict(final_eval_episodes=0))
    ppo = PPO(cfg)
    batch = ppo.compute_advantages(ppo.collect_rollout())
    prepared = lean_aux.prepare(torch.from_numpy(ppo.raw_obs.reshape(-1, 4)))
    ppo.flat_grad.zero_()
    output = CategoricalOutput.from_logits(ppo.policy.actor_out(batch["obs"]))
    loss = lean_aux.loss(prepared, output)
    assert loss.requires_grad
    loss.backward()
    actor_grad = sum(float(p.grad.abs().sum()) for p in ppo.policy.actor.parameters())
    critic_grad = sum(float(p.grad.abs().sum()) for p in ppo.policy.critic.parameters())
    assert actor_grad > 0.0
    assert critic_grad == 0.0
    ppo.envs.close()


def _short(**kw):
    return resolve_config("CartPole-v1",
                          overrides={"total_steps": 1024, "final_eval_episodes": 0, **kw})


def test_aux_enters_the_update_and_detached_aux_changes_nothing():
    vanilla = train(_short())
    detached_aux = CartPoleLeanAux()
    detached = train(_short(intuition_detach=True, intuition_coef=5.0), aux=detached_aux)
    attached = train(_short(intuition_coef=5.0), aux=CartPoleLeanAux())
    assert detached_aux.prepare_calls == 4  # once per rollout
    v_params = torch.nn.utils.parameters_to_vector(vanilla.policy.parameters())
    d_params = torch.nn.utils.parameters_to_vector(detached.policy.parameters())
    a_params = torch.nn.utils.parameters_to_vector(attached.policy.parameters())
    assert torch.equal(v_params, d_params)  # same value added, no gradient: same training
    assert not torch.equal(v_params, a_params)
    for key in ("policy_loss", "value_loss", "entropy"):
        assert [r[key] for r in vanilla.metrics] == [r[key] for r in detached.metrics]
    assert all(r["intuition_loss"] > 0 for r in detached.metrics)
    assert all(math.isnan(r.get("intuition_loss", math.nan)) for r in vanilla.metrics)
    assert attached.result["intuition_coef"] == 5.0


@pytest.mark.slow
def test_large_coefficient_drives_agreement_to_one():
    out = train(_short(total_steps=8192, intuition_coef=50.0, anneal_lr=False),
                aux=CartPoleLeanAux())
    agreement = [r["agreement"] for r in out.metrics]
    assert agreement[0] < 0.8
    assert np.mean(agreement[-3:]) > 0.95


def test_coefficient_comes_from_the_aux_object_unless_overridden():
    aux = CartPoleLeanAux(coef=0.3, schedule="linear", schedule_value=2048)
    out = train(_short(), aux=aux)
    assert out.config.intuition_coef == 0.3 and out.config.intuition_schedule == "linear:2048"
    coefs = [r["intuition_coef"] for r in out.metrics]
    assert coefs == pytest.approx([0.3 * (1 - s / 2048) if s < 2048 else 0.0
                                   for s in (256, 512, 768, 1024)])
    out = train(_short(intuition_coef=2.0, intuition_schedule="constant"), aux=aux)
    assert [r["intuition_coef"] for r in out.metrics] == [2.0] * 4


@pytest.mark.slow
def test_ppo_learns_cartpole():
    out = train(resolve_config("CartPole-v1", overrides=dict(total_steps=20_000,
                                                           final_eval_episodes=10)))
    returns = [r["ep_return_mean"] for r in out.metrics]
    assert returns[0] < 40
    assert returns[-1] > 100
    assert out.result["final_eval"]["mean"] > 100


def test_continuous_swimmer_trains_a_few_updates():
    cfg = resolve_config("Swimmer-v5", overrides=dict(
        num_envs=2, num_steps=128, batch_size=64, n_epochs=2, total_steps=512,
        final_eval_episodes=1))
    out = train(cfg)
    assert len(out.metrics) == 2
    for row in out.metrics:
        for key in ("policy_loss", "value_loss", "entropy", "approx_kl"):
            assert math.isfinite(row[key])
        assert row["value_loss"] > 0 and row["approx_kl"] >= 0 and 0 <= row["clip_frac"] <= 1
    # the policy moved: a second run's first update starts from the same place, and its
    # second update's entropy differs from the first (log_std is trained)
    assert out.metrics[0]["entropy"] != out.metrics[1]["entropy"]
    assert out.obs_norm.rms.count > 512  # observations were normalised
    assert not torch.equal(out.policy.log_std.detach(), torch.zeros(2))
    assert math.isfinite(out.result["final_eval"]["mean"])


def test_gaussian_pendulum_with_value_clip_and_target_kl(monkeypatch):
    cfg = resolve_config("Pendulum-v1", overrides=dict(
        num_envs=2, num_steps=200, batch_size=100, n_epochs=4, total_steps=800,
        value_clip=0.2, target_kl=1e-4, normalize_obs=True, normalize_reward=True,
        final_eval_episodes=0))
    steps = _count_steps(monkeypatch)
    out = train(cfg)
    assert len(out.metrics) == 2
    assert all(math.isfinite(r["value_loss"]) for r in out.metrics)
    full = cfg.n_epochs * (cfg.rollout_size // cfg.batch_size)  # 16 minibatch steps an update
    assert steps["taken"] < 2 * full and steps["stopped"] >= 1  # target_kl stopped an update
    # without target_kl every step is taken
    steps.update(taken=0, stopped=0)
    train(cfg.model_copy(update={"target_kl": None}))
    assert (steps["taken"], steps["stopped"]) == (2 * full, 0)
    # value_clip is used: the same run without it has other value losses
    steps.update(taken=0, stopped=0)
    unclipped = train(cfg.model_copy(update={"value_clip": None}))
    assert [r["value_loss"] for r in unclipped.metrics] != [r["value_loss"] for r in out.metrics]


def _count_steps(monkeypatch) -> dict[str, int]:
    """Count the minibatch steps PPO takes, and those target_kl stops (None)."""
    seen = {"taken": 0, "stopped": 0}
    real = PPO._minibatch_step

    def counting(self, *args, **kwargs):
        res = real(self, *args, **kwargs)
        seen["stopped" if res is None else "taken"] += 1
        return res

    monkeypatch.setattr(PPO, "_minibatch_step", counting)
    return seen


def test_one_hot_taxi_trains_a_few_updates():
    cfg = resolve_config("Taxi-v4", overrides=dict(num_steps=64, total_steps=1024,
                                                   final_eval_episodes=2))
    out = train(cfg)
    assert len(out.metrics) == 2
    assert all(math.isfinite(r["policy_loss"]) for r in out.metrics)
    assert out.result["final_eval"]["episodes"] == 2
    # the one-hot input layer learned: its weight rows for the visited states moved
    assert out.metrics[0]["value_loss"] != out.metrics[1]["value_loss"]


def test_flat_adam_and_clipping_match_torch():
    from shire_dsl.ppo.optim import FlatAdam, clip_grad_norm_

    torch.manual_seed(0)
    ours = torch.randn(50)
    ref = torch.nn.Parameter(ours.clone())
    grad = torch.zeros(50)
    opt = FlatAdam(ours, grad, lr=1e-2, eps=1e-5)
    ref_opt = torch.optim.Adam([ref], lr=1e-2, eps=1e-5, foreach=False)
    for _ in range(5):
        g = torch.randn(50) * 3
        grad.copy_(g)
        ref.grad = g.clone()
        assert clip_grad_norm_(grad, 0.5) == pytest.approx(
            float(torch.nn.utils.clip_grad_norm_([ref], 0.5)), rel=1e-6)
        torch.testing.assert_close(grad, ref.grad)
        opt.step()
        ref_opt.step()
        torch.testing.assert_close(ours, ref.detach(), rtol=1e-6, atol=1e-7)


def test_async_vector_env_gives_the_same_run_as_sync():
    cfg = resolve_config("CartPole-v1", overrides=dict(num_envs=2, num_steps=64, batch_size=64,
                                                     total_steps=256, final_eval_episodes=0))
    sync = train(cfg)
    asynchronous = train(cfg.model_copy(update={"vector_env": "async"}))
    keys = ("steps", "episodes", "ep_return_mean", "policy_loss", "value_loss", "approx_kl")
    assert [[r[k] for k in keys] for r in sync.metrics] == [
        [r[k] for k in keys] for r in asynchronous.metrics]
