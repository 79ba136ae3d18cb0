"""The fused Discrete intuition losses against the same losses as plain autograd ops: the
value and the hand-written gradient agree to 1e-6 for every Discrete form."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
import torch

from shire_dsl.guide import load
from shire_dsl.guide.loss import LossConstants, LossSpec, autograd_loss_function
from shire_dsl.guide.loss_grad import loss_function
from shire_dsl.guide.policy_output import CategoricalOutput

INTUITIONS = Path(__file__).resolve().parents[2] / "intuitions"

# (kind, margin, node sizes, env action -> configuration): one case per row_kind, and
# multi-state nodes (one-vs-rest hinge columns)
CASES = {
    "affine": ("hinge", 1.0, (2, 3), (0, 1, 2, 3, 4, 5)),
    "hinge": ("hinge", 0.6, (2, 3), (0, 1, 2, 3, 4, 5)),
    "hinge_binary": ("hinge", 0.8, (2,), (0, 1)),
    "ce_actions": ("cross_entropy", 1.0, (3,), (2, 0, 1)),
    "ce_configs": ("cross_entropy", 1.0, (2, 2), (0, 1, 1, 3)),  # two actions, one config
}


def _spec(name: str) -> LossSpec:
    kind, margin, sizes, configs = CASES[name]
    return LossSpec(env_id="test", discrete_actions=True, n_actions=len(configs),
                    node_sizes=sizes, action_configs=configs, box_dims=(), kind=kind,
                    margin=margin, node_weights=tuple(1.0 + 0.5 * k for k in range(len(sizes))))


def _value_and_grad(loss, rows, logits):
    logits = logits.clone().requires_grad_(True)
    log_probs = torch.log_softmax(logits, -1)
    value = loss(rows, CategoricalOutput(log_probs, log_probs.exp()))
    (3.0 * value).backward()  # a coefficient, as PPO's loss applies one
    return value.detach(), logits.grad


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", sorted(CASES))
def test_fused_loss_and_gradient_match_autograd(name, dtype):
    spec = _spec(name)
    assert spec.row_kind == name.split("_binary")[0]
    gen = torch.Generator().manual_seed(0)
    table = torch.rand(7, spec.n_configs, generator=gen, dtype=torch.float64)
    table /= table.sum(1, keepdim=True)
    cache: dict = {}

    def constants(device, dt):
        return cache.setdefault((device, dt), LossConstants(spec, table, device, dt))

    k = constants(torch.device("cpu"), dtype)
    evidence = torch.randint(0, 7, (300,), generator=gen)
    weight = torch.rand(300, 1, generator=gen, dtype=dtype)  # trust scales the loss columns
    rows = k.row_table.index_select(0, evidence).clone()
    rows[:, :spec.loss_columns] *= weight
    logits = 3 * torch.randn(300, spec.n_actions, generator=gen, dtype=dtype)
    fused, reference = loss_function(spec, constants, True), autograd_loss_function(spec, constants)
    v_fused, g_fused = _value_and_grad(fused, rows, logits)
    v_ref, g_ref = _value_and_grad(reference, rows, logits)
    torch.testing.assert_close(v_fused, v_ref, rtol=0, atol=1e-6)
    torch.testing.assert_close(g_fused, g_ref, rtol=0, atol=1e-6)
    assert g_ref.abs().max() > 1e-4  # the case pulls at all


@pytest.mark.parametrize("path", ["cartpole.intuit", "lunarlander.intuit", "taxi.intuit"])
def test_shipped_intuitions_fused_gradient_matches_autograd(path):
    aux = load(INTUITIONS / path)
    space = gym.make(aux.env_id).observation_space
    space.seed(0)
    raw = torch.as_tensor([space.sample() for _ in range(256)])
    rows = aux.prepare(raw, torch.float64)
    logits = torch.randn(256, aux.spec.n_actions, dtype=torch.float64,
                         generator=torch.Generator().manual_seed(1))
    reference = autograd_loss_function(aux.spec, aux.constants)
    fused = loss_function(aux.spec, aux.constants, fused=True)
    v_fused, g_fused = _value_and_grad(fused, rows, logits)
    v_ref, g_ref = _value_and_grad(reference, rows, logits)
    torch.testing.assert_close(v_fused, v_ref, rtol=0, atol=1e-6)
    torch.testing.assert_close(g_fused, g_ref, rtol=0, atol=1e-6)


def test_without_gradient_the_value_is_the_same():
    spec = _spec("hinge")
    table = torch.full((1, spec.n_configs), 1.0 / spec.n_configs, dtype=torch.float64)
    k = LossConstants(spec, table, torch.device("cpu"), torch.float32)
    rows = k.row_table.expand(4, -1)
    log_probs = torch.log_softmax(torch.randn(4, spec.n_actions), -1)
    fused = loss_function(spec, lambda d, t: k, fused=True)
    with torch.no_grad():
        value = fused(rows, CategoricalOutput(log_probs, log_probs.exp()))
    assert not value.requires_grad
    assert torch.equal(value, autograd_loss_function(spec, lambda d, t: k)(
        rows, CategoricalOutput(log_probs, log_probs.exp())))
