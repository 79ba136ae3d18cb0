"""PPO with the compiled intuitions shipped in intuitions/ (through shire_dsl.load)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import shire_dsl
from shire_dsl.cli import main
from shire_dsl.guide.policy_output import CategoricalOutput
from shire_dsl.io.runlog import read_metrics
from shire_dsl.ppo import PPO, resolve_config, train
from shire_dsl.registry import DEFAULT_INTUITIONS, intuition_path


def _aux(name: str):
    return shire_dsl.load(intuition_path(name))


def _following(aux, raw: torch.Tensor, n: int, sign: float):
    """A confident policy output on the intuition's preferred actions (sign 1) or away from
    them (sign -1)."""
    from shire_dsl.guide.policy_output import GaussianOutput

    pref = aux.preferred_action(raw)
    if aux.spec.discrete_actions:
        onehot = torch.nn.functional.one_hot(pref, n).float()
        return CategoricalOutput.from_logits(sign * 20.0 * onehot)
    return GaussianOutput(sign * 3.0 * pref.float(), torch.full((n,), 0.1))


def test_every_default_intuition_is_for_its_env_and_satisfies_the_protocol():
    """Each shipped default does what the protocol says on real observations of its env:
    rows once per rollout, a differentiable scalar loss on the policy's output, an
    agreement in [0, 1], and a fresh trust per run (isinstance on the Protocol would only
    prove that three attributes exist)."""
    import gymnasium as gym

    from shire_dsl.guide.policy_output import GaussianOutput

    for env_id, name in DEFAULT_INTUITIONS.items():
        aux = _aux(name)
        assert aux.env_id == env_id
        env = gym.make(env_id)
        obs = np.stack([env.observation_space.sample() for _ in range(64)])
        env.close()
        raw = torch.as_tensor(obs)
        rows = aux.prepare(raw)
        assert rows.shape[0] == 64 and rows.dtype == torch.float32 and not rows.requires_grad
        n = aux.spec.n_actions
        param = torch.zeros(64, n, requires_grad=True)
        if aux.spec.discrete_actions:
            output = CategoricalOutput.from_logits(param)
        else:
            output = GaussianOutput(param, torch.ones(n))
        loss = aux.loss(rows, output)
        assert loss.dim() == 0 and torch.isfinite(loss)
        loss.backward()
        assert param.grad is not None and param.grad.abs().sum() > 0  # it pulls on the policy
        # A policy that does what the intuition prefers loses less than the uniform one, and
        # one that does the opposite more; it agrees on every confident row, the other never.
        follow, against = _following(aux, raw, n, 1.0), _following(aux, raw, n, -1.0)
        with torch.no_grad():
            assert float(aux.loss(rows, follow)) < float(loss) < float(aux.loss(rows, against)), env_id
            agree, disagree = float(aux.agreement(rows, follow)), float(aux.agreement(rows, against))
        assert (agree, disagree) == (1.0, 0.0), env_id
        trust = aux.new_trust("advantage")
        assert trust is not None and trust.values().shape == (aux.ir.n_evidence,)
        assert aux.new_trust("advantage") is not trust  # one per run: the loss holds no state
        assert aux.new_trust("off") is None
        # no argument: the file's trust option (swimmer.intuit says `trust off`), else on
        assert (aux.new_trust() is None) == (aux.checked.loss.trust == "off")


def test_compiled_cartpole_intuition_pulls_on_the_actor_only():
    aux = _aux("cartpole.intuit")
    ppo = PPO(resolve_config("CartPole-v1", overrides=dict(final_eval_episodes=0)))
    batch = ppo.compute_advantages(ppo.collect_rollout())
    prepared = aux.prepare(torch.from_numpy(ppo.raw_obs.reshape(-1, 4)))
    assert prepared.shape[0] == 256
    ppo.flat_grad.zero_()
    out = ppo.policy.actor_out(batch["obs"])
    # the log-probabilities exactly as the update computes them
    _, _, log_probs, probs = ppo.policy.log_prob_entropy(
        out, batch["actions"], entropy_grad=False, want_probs=True)
    loss = aux.loss(prepared, CategoricalOutput(log_probs, probs))
    from_logits = aux.loss(prepared, CategoricalOutput.from_logits(out))
    torch.testing.assert_close(loss, from_logits)
    assert loss.requires_grad and float(loss.detach()) > 0
    loss.backward()
    actor_grad = sum(float(p.grad.abs().sum()) for p in ppo.policy.actor.parameters())
    critic_grad = sum(float(p.grad.abs().sum()) for p in ppo.policy.critic.parameters())
    assert actor_grad > 0.0 and critic_grad == 0.0
    ppo.envs.close()


@pytest.mark.slow
def test_compiled_cartpole_intuition_with_a_large_coefficient_drives_agreement_to_one():
    cfg = resolve_config("CartPole-v1", overrides=dict(
        total_steps=8192, intuition_coef=50.0, anneal_lr=False, final_eval_episodes=0))
    out = train(cfg, aux=_aux("cartpole.intuit"))
    agreement = [r["agreement"] for r in out.metrics]
    assert agreement[0] < 0.8
    assert np.mean(agreement[-3:]) > 0.95
    assert out.config.intuition_schedule == "constant"


@pytest.mark.parametrize(("env_id", "name", "extra"), [
    # Discrete observations: the kernel gets int64 raw observations [N]
    ("Taxi-v4", "taxi.intuit", dict(num_steps=64, total_steps=1024)),
    # Box actions: the kernel gets a Normal(loc [B, D], scale [B, D])
    ("Swimmer-v5", "swimmer.intuit", dict(num_envs=2, num_steps=128, batch_size=64,
                                          total_steps=512)),
])
def test_compiled_intuitions_train_on_one_hot_and_gaussian_paths(env_id, name, extra):
    # a constant pull: the default trust would first spend steps measuring the file
    cfg = resolve_config(env_id, overrides=dict(n_epochs=2, final_eval_episodes=0,
                                                intuition_trust="off", **extra))
    out = train(cfg, aux=_aux(name))
    assert len(out.metrics) == 2
    for row in out.metrics:
        # a policy that starts near uniform is pulled on: the hinge is strictly positive, and
        # the rollouts meet confident rows, so the agreement is a number
        assert math.isfinite(row["intuition_loss"]) and row["intuition_loss"] > 0
        assert 0.0 <= row["agreement"] <= 1.0
        assert row["intuition_coef"] == out.config.intuition_coef > 0


def test_cli_default_intuition_with_overrides_and_resume(tmp_path, capsys):
    run = tmp_path / "run"
    code = main(["train", "--env", "CartPole-v1", "--intuition", "default", "--steps", "1024",
                 "--intuition-coef", "2.5", "--intuition-schedule", "linear:2048",
                 # gated: no probe steps before the first update, so the schedule's
                 # coefficients fall on whole rollouts (trust returns: tests/guide/test_returns.py)
                 "--set", "intuition_trust=gated",
                 "--set", "final_eval_episodes=0", "--out", str(run), "-q"])
    assert code == 0, capsys.readouterr().err
    result = json.loads((run / "result.json").read_text())
    assert result["intuition"].endswith("intuitions/cartpole_angvel.intuit")
    assert result["intuition_coef"] == 2.5 and result["intuition_schedule"] == "linear:2048"
    rows = read_metrics(run / "metrics.csv")
    assert [float(r["intuition_coef"]) for r in rows] == pytest.approx(
        [2.5 * (1 - 256 * u / 2048) for u in range(1, 5)])
    assert all(float(r["intuition_loss"]) > 0 for r in rows)
    # the file's own coefficient is used when no flag overrides it
    code = main(["train", "--intuition", "default", "--env", "CartPole-v1", "--steps", "256",
                 "--set", "final_eval_episodes=0", "--out", str(tmp_path / "b"), "-q"])
    assert code == 0
    file_coef = shire_dsl.load(intuition_path(DEFAULT_INTUITIONS["CartPole-v1"])).coef
    assert json.loads((tmp_path / "b" / "result.json").read_text())["intuition_coef"] == file_coef
    # an intuition for another env is refused
    code = main(["train", "--env", "MountainCar-v0", "--intuition",
                 str(intuition_path("cartpole.intuit")), "-q"])
    assert code == 2 and "is for 'CartPole-v1'" in capsys.readouterr().err
    # resuming a finished run says there is nothing to resume, and changes nothing
    assert main(["train", "--resume", str(run), "-q"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert read_metrics(run / "metrics.csv") == rows


class _ProtocolOnly:
    """The compiled intuition reduced to the three methods of the protocol (no coef,
    schedule or env_id attributes): PPO needs nothing else."""

    def __init__(self, aux) -> None:
        self.aux = aux

    def prepare(self, raw_obs):
        return self.aux.prepare(raw_obs)

    def loss(self, rows, output):
        return self.aux.loss(rows, output)

    def agreement(self, rows, output):
        return self.aux.agreement(rows, output)


@pytest.mark.parametrize(("env_id", "name", "extra"), [
    ("CartPole-v1", "cartpole.intuit", dict(batch_size=64, total_steps=1024)),
    ("Swimmer-v5", "swimmer.intuit", dict(num_envs=2, num_steps=64, batch_size=64,
                                          total_steps=256)),
])
def test_ppo_uses_only_the_protocol(env_id, name, extra):
    # trust off: a loss without new_trust() has no trust, so compare constant pulls
    cfg = resolve_config(env_id, overrides=dict(n_epochs=2, final_eval_episodes=0,
                                                intuition_coef=2.0, intuition_schedule="constant",
                                                intuition_trust="off", **extra))
    full = train(cfg, aux=_aux(name))
    bare = train(cfg, aux=_ProtocolOnly(_aux(name)))
    assert torch.equal(torch.nn.utils.parameters_to_vector(full.policy.parameters()),
                       torch.nn.utils.parameters_to_vector(bare.policy.parameters()))
    for key in ("policy_loss", "value_loss", "intuition_loss", "agreement"):
        assert [r[key] for r in full.metrics] == pytest.approx(
            [r[key] for r in bare.metrics], nan_ok=True), key


def test_detached_compiled_intuition_adds_its_value_and_changes_nothing():
    cfg = resolve_config("CartPole-v1", overrides=dict(total_steps=1024, batch_size=64,
                                                       final_eval_episodes=0))
    vanilla = train(cfg)
    detached = train(cfg.model_copy(update={"intuition_detach": True, "intuition_coef": 5.0}),
                     aux=_aux("cartpole.intuit"))
    assert torch.equal(torch.nn.utils.parameters_to_vector(vanilla.policy.parameters()),
                       torch.nn.utils.parameters_to_vector(detached.policy.parameters()))
    assert [r["policy_loss"] for r in vanilla.metrics] == [r["policy_loss"] for r in detached.metrics]
    assert all(r["intuition_loss"] > 0 for r in detached.metrics)
