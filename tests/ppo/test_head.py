"""The fused Categorical head (ppo/head.py) against the update's autograd operations: the
loss terms and the gradients with respect to the logits and the values agree to 1e-6 on
every loss form (no intuition, and each Discrete intuition form), with and without the
entropy's gradient, value clipping and a detached intuition."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import torch

import shire_dsl
from shire_dsl.guide.loss import LossConstants, LossSpec, autograd_loss_function
from shire_dsl.guide.loss_grad import discrete_value_and_grad
from shire_dsl.ppo import PPO, resolve_config, train
from shire_dsl.ppo.losses import Minibatch, MinibatchLoss
from shire_dsl.ppo.policy import OneHotLinear

# (kind, margin, node sizes, env action -> configuration), one per row_kind (tests/guide)
FORMS = {
    "affine": ("hinge", 1.0, (2, 3), (0, 1, 2, 3, 4, 5)),
    "hinge": ("hinge", 0.6, (2, 3), (0, 1, 2, 3, 4, 5)),
    "hinge_binary": ("hinge", 0.8, (2,), (0, 1)),
    "ce_actions": ("cross_entropy", 1.0, (3,), (2, 0, 1)),
    "ce_configs": ("cross_entropy", 1.0, (2, 2), (0, 1, 1, 3)),
}


class SpecLoss:
    """An intuition loss of one form on a random table: ``loss`` (autograd) and
    ``loss_grad`` (closed form), as the compiled intuition has them."""

    def __init__(self, name: str):
        kind, margin, sizes, configs = FORMS[name]
        self.spec = LossSpec(env_id="test", discrete_actions=True, n_actions=len(configs),
                             node_sizes=sizes, action_configs=configs, box_dims=(), kind=kind,
                             margin=margin, node_weights=tuple(1.0 + 0.5 * k for k in range(len(sizes))))
        gen = torch.Generator().manual_seed(0)
        table = torch.rand(5, self.spec.n_configs, generator=gen, dtype=torch.float64)
        self.k = LossConstants(self.spec, table / table.sum(1, keepdim=True), torch.device("cpu"),
                               torch.float32)
        self.loss = autograd_loss_function(self.spec, lambda d, t: self.k)
        self.loss_grad = discrete_value_and_grad(self.spec, lambda d, t: self.k)

    def rows(self, n: int) -> torch.Tensor:
        evidence = torch.randint(0, 5, (n,), generator=torch.Generator().manual_seed(3))
        return self.k.row_table.index_select(0, evidence)


def _case(name: str | None, value_clip: float | None, detach: bool, n_actions: int = 2):
    cfg = resolve_config("CartPole-v1", overrides=dict(
        value_clip=value_clip, intuition_detach=detach, final_eval_episodes=0))
    aux = SpecLoss(name) if name else None
    n = aux.spec.n_actions if aux else n_actions
    ppo = PPO(cfg)
    loss = MinibatchLoss(cfg, ppo.policy, ppo.flat_grad, True, aux)
    g = torch.Generator().manual_seed(1)
    B = 96
    old_logits = 2 * torch.randn(B, n, generator=g)
    actions = torch.randint(0, n, (B,), generator=g)
    mb = Minibatch(obs=torch.zeros(B, 4), actions=actions,
                   old_logp=torch.log_softmax(old_logits, -1).gather(-1, actions[:, None])[:, 0],
                   neg_adv=torch.randn(B, generator=g), returns=torch.randn(B, generator=g),
                   old_values=torch.randn(B, generator=g) if value_clip else None,
                   rows=aux.rows(B) if aux else None)
    # logits near the old ones, so that some ratios fall inside the clip range and some out
    logits = old_logits + 0.3 * torch.randn(B, n, generator=g)
    value = mb.returns + torch.randn(B, generator=g)
    return loss, mb, logits, value


def _loss_and_grads(fn, mb, logits, value, coefs, entropy_grad):
    leaf_l, leaf_v = logits.clone().requires_grad_(True), value.clone().requires_grad_(True)
    total, terms, logratio = fn(mb, leaf_l, leaf_v, 0.2, coefs, entropy_grad)
    (2.5 * total).backward()  # a scale on the incoming gradient reaches both
    return total.detach(), terms, logratio, leaf_l.grad, leaf_v.grad


@pytest.mark.parametrize("entropy_grad", [True, False])
@pytest.mark.parametrize("value_clip", [None, 0.3])
@pytest.mark.parametrize("name", [None, *FORMS])
def test_fused_head_matches_autograd(name, value_clip, entropy_grad):
    for detach in ([False, True] if name else [False]):
        loss, mb, logits, value = _case(name, value_clip, detach)
        coefs = torch.tensor([1.0, 0.5, -0.01 if entropy_grad else 0.0] + ([0.7] if name else []))
        fused = _loss_and_grads(loss.fused_loss, mb, logits, value, coefs, entropy_grad)
        eager = _loss_and_grads(loss.autograd_loss, mb, logits, value, coefs, entropy_grad)
        for got, want in zip(fused, eager, strict=True):
            torch.testing.assert_close(got, want, rtol=0, atol=1e-6)
        ratio = (mb.old_logp - torch.log_softmax(logits, -1).gather(-1, mb.actions[:, None])[:, 0]).exp()
        assert ((ratio - 1).abs() > 0.2).any() and ((ratio - 1).abs() < 0.2).any()
        assert fused[3].abs().max() > 1e-4


def test_the_intuition_term_alone_matches_its_autograd_gradient():
    """With only the intuition's coefficient, the head's logit gradient is the intuition's."""
    for name in FORMS:
        loss, mb, logits, value = _case(name, None, False)
        coefs = torch.tensor([0.0, 0.0, 0.0, 1.0])
        fused = _loss_and_grads(loss.fused_loss, mb, logits, value, coefs, False)
        eager = _loss_and_grads(loss.autograd_loss, mb, logits, value, coefs, False)
        torch.testing.assert_close(fused[3], eager[3], rtol=0, atol=1e-6)
        assert fused[3].abs().max() > 1e-5, name


def test_fused_update_is_the_default_for_discrete_actions_and_off_for_box():
    assert PPO(resolve_config("CartPole-v1")).loss.fused
    assert not PPO(resolve_config("CartPole-v1", overrides=dict(fused_update=False))).loss.fused
    assert not PPO(resolve_config("Pendulum-v1")).loss.fused


def test_the_networks_backward_runs_without_autograd_only_where_it_can():
    """A Categorical head, on Box or one-hot (Taxi) observations: no autograd in a step. Box
    actions and the autograd path keep autograd."""
    assert PPO(resolve_config("CartPole-v1")).loss.layers is not None
    assert PPO(resolve_config("Taxi-v4")).loss.layers is not None
    assert PPO(resolve_config("CartPole-v1", overrides=dict(fused_update=False))).loss.layers is None
    assert PPO(resolve_config("Pendulum-v1")).loss.layers is None


def test_a_taxi_training_without_autograd_is_the_autograd_training_bit_for_bit():
    """One-hot observations: the first layer's gradient is the embedding's backward."""
    runs = [train(resolve_config("Taxi-v4", overrides=dict(
        total_steps=1024, final_eval_episodes=0, fused_update=f))) for f in (False, True)]
    assert torch.equal(*(torch.nn.utils.parameters_to_vector(r.policy.parameters()) for r in runs))
    for key in ("policy_loss", "value_loss", "entropy", "approx_kl"):
        assert [r[key] for r in runs[0].metrics] == [r[key] for r in runs[1].metrics], key


@pytest.mark.parametrize("out_dim", [1, 3])
@pytest.mark.parametrize("hidden", [(64, 64), (16,), (32, 8, 24)])
def test_closed_form_backward_is_autograds_to_the_last_bit(hidden, out_dim):
    from torch import nn

    from shire_dsl.ppo import backprop

    torch.manual_seed(0)
    widths = (5, *hidden)
    mods: list[nn.Module] = []
    for a, b in itertools.pairwise(widths):
        mods += [nn.Linear(a, b), nn.Tanh()]
    net = nn.Sequential(*mods, nn.Linear(widths[-1], out_dim))
    grads = torch.zeros(3 + sum(p.numel() for p in net.parameters()))
    offset = 3  # gradients in views of one flat buffer, unaligned, as PPO's are (flattened)
    for p in net.parameters():  # biases away from zero, weights of PPO's scale
        nn.init.normal_(p, std=0.7)
        p.grad = grads[offset:offset + p.numel()].view_as(p)
        offset += p.numel()
    x, g = torch.randn(256, 5), torch.randn(256, out_dim)
    net(x).backward(g)
    want = [p.grad.clone() for p in net.parameters()]
    layers = backprop.closed_form_layers(net)
    for p in net.parameters():
        p.grad.fill_(float("nan"))  # every entry is written, none accumulated
    with torch.no_grad():
        out, acts = backprop.forward(layers, x)
        assert torch.equal(out, net(x))
        backprop.backward(layers, acts, g)
    for p, w in zip(net.parameters(), want, strict=True):
        assert torch.equal(p.grad, w)
    assert backprop.closed_form_layers(nn.Sequential(nn.Linear(2, 2), nn.ReLU(), nn.Linear(2, 1))) is None
    assert backprop.closed_form_layers(nn.Sequential(OneHotLinear(3, 2))) is None
    assert backprop.closed_form_layers(nn.Sequential(nn.Linear(2, 2), nn.Tanh())) is None


@pytest.mark.parametrize("extra", [dict(), dict(ent_coef=0.01, value_clip=0.2, batch_size=100),
                                   dict(target_kl=0.002, intuition_detach=True)])
def test_a_training_with_the_fused_head_is_the_autograd_training_bit_for_bit(extra):
    """The closed form runs autograd's operations in autograd's order: the same weights and
    metrics to the last bit (a one-bit difference grows into another training)."""
    aux = shire_dsl.load(Path(__file__).resolve().parents[2] / "intuitions" / "cartpole.intuit")
    runs = [train(resolve_config("CartPole-v1", overrides=dict(
        total_steps=1024, final_eval_episodes=0, intuition_trust="advantage", fused_update=f,
        **extra)), aux=aux) for f in (False, True)]
    assert torch.equal(*(torch.nn.utils.parameters_to_vector(r.policy.parameters()) for r in runs))
    for key in ("policy_loss", "value_loss", "entropy", "intuition_loss", "approx_kl", "clip_frac"):
        assert [r[key] for r in runs[0].metrics] == [r[key] for r in runs[1].metrics], key


INTUITIONS = Path(__file__).resolve().parents[2] / "intuitions"


@pytest.mark.parametrize(("env_id", "file"), [
    ("CartPole-v1", "cartpole.intuit"),  # one two-state node: the prepared rows' one-column form
    ("LunarLander-v3", "lunarlander.intuit"),  # three nodes, weighted
    ("Taxi-v4", "taxi.intuit"),  # one-hot observations
    ("Swimmer-v5", "swimmer.intuit"),  # Box actions: the Gaussian head, autograd either way
])
def test_an_update_with_the_intuition_is_the_autograd_update(env_id, file):
    """One rollout's update with the intuition's pull (its rows prepared once for the update,
    the hinge's value and gradient in the closed-form head) against the same update as plain
    autograd ops: the weights and the logged terms agree to 1e-6 in float32."""
    from shire_dsl.ppo.run import intuition_step

    aux = shire_dsl.load(INTUITIONS / file)
    out = []
    for fused in (True, False):
        cfg = resolve_config(env_id, overrides=dict(
            num_envs=2, num_steps=96, batch_size=64, n_epochs=3, intuition_trust="off",
            intuition_coef=0.5, intuition_schedule="constant", final_eval_episodes=0,
            fused_update=fused, normalize_obs=False, normalize_reward=False))
        ppo = PPO(*intuition_step(cfg, aux))
        batch = ppo.compute_advantages(ppo.collect_rollout())
        pull = ppo.intuition_step(batch)
        assert pull.coef == 0.5
        row = ppo.update(batch, pull.rows, pull.coef)
        out.append((ppo.flat_param.clone(), row, ppo.loss.nets is not None))
    (closed, row_c, no_autograd), (eager, row_e, _) = out
    assert no_autograd == (env_id != "Swimmer-v5")
    torch.testing.assert_close(closed, eager, rtol=0, atol=1e-6)
    for key in ("policy_loss", "value_loss", "entropy", "intuition_loss", "approx_kl"):
        assert row_c[key] == pytest.approx(row_e[key], rel=1e-6, abs=1e-6), key
    assert row_c["intuition_loss"] > 0  # the term pulled
