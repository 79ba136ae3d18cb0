"""The loss PPO trains with (rows prepared once per rollout, then the policy's output per
minibatch) equals docs/design.md's loss written the long way: same value, same gradient."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import shire_dsl
from shire_dsl.guide import compile_source
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from tests.compiler.helpers import reference_loss

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "intuitions").glob("*.intuit"))


def _obs(it, n: int = 64) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    env = it.checked.env
    if env.obs_kind == "discrete":
        return torch.randint(0, env.obs_n, (n,), generator=g)
    return torch.randn(n, env.obs_n, generator=g, dtype=torch.float32) * 0.5


def _reference(it, obs, output):
    """The long-way loss of the same policy output, q in float64."""
    q = it.q(obs, torch.float64)
    return reference_loss(it, q, it.policy_probs(output))


def _check(it, obs, dtype=torch.float32, rtol=1e-5, atol=1e-6, grad_rtol=1e-4):
    rows = it.prepare(obs, dtype)
    g = torch.Generator().manual_seed(1)
    n, d = len(obs), it.checked.env.action_n
    if it.checked.env.action_kind == "discrete":
        leaves = (torch.randn(n, d, generator=g, dtype=dtype).mul(3).requires_grad_(),)
        log_probs = torch.log_softmax(leaves[0], -1)
        output = CategoricalOutput(log_probs, log_probs.exp())
    else:
        loc = torch.randn(n, d, generator=g, dtype=dtype).requires_grad_()
        log_std = (torch.rand(d, generator=g, dtype=dtype) - 0.5).requires_grad_()
        leaves = (loc, log_std)
        output = GaussianOutput(loc, log_std.exp())  # scale [D], as PPO passes it
    got = it.loss(rows, output)
    ref = _reference(it, obs, output)
    assert got.dtype == dtype
    torch.testing.assert_close(got, ref.to(dtype), rtol=rtol, atol=atol, msg=it.name)
    g_got = torch.autograd.grad(got, leaves, retain_graph=True)
    g_ref = torch.autograd.grad(ref, leaves)
    for a, b in zip(g_got, g_ref, strict=True):
        torch.testing.assert_close(a, b.to(a.dtype), rtol=grad_rtol, atol=atol, msg=it.name)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_rows_loss_equals_reference_on_shipped_intuitions(path: Path):
    it = shire_dsl.load(path)
    _check(it, _obs(it))


VARIANTS = {
    "margin_below_one": "loss hinge margin 0.4 weight push 2.0",
    "margin_above_one": "loss hinge margin 1.5",
    "cross_entropy": "loss cross_entropy weight push 3.0",
}


@pytest.mark.parametrize("loss", list(VARIANTS.values()), ids=list(VARIANTS))
def test_rows_loss_equals_reference_for_every_loss_form(loss: str):
    it = compile_source(f'''intuition v for "LunarLander-v3" {{
  observe vy = obs[3], angle = obs[4]
  state falling {{slow, fast}} = threshold(vy, -0.3)
  state tilt {{right, upright, left}} = bins(angle, [-0.2, 0.2])
  node push {{idle, fire}} given falling, tilt {{
    (fast, upright): 0.2, 0.8
    default: 0.7, 0.3
  }}
  node turn {{none, cw, ccw}} given tilt {{
    right: 0.1, 0.1, 0.8
    left: 0.1, 0.8, 0.1
    default: 0.6, 0.2, 0.2
  }}
  actions discrete {{
    0: push=idle, turn=none
    1: turn=ccw
    2: push=fire
    3: turn=cw
  }}
  {loss}
}}''')
    _check(it, _obs(it))


def test_rows_loss_equals_reference_with_soft_states():
    it = compile_source('''intuition s for "Swimmer-v5" {
  observe j1 = obs[1], j2 = obs[2]
  state b1 {negative, positive} = threshold(j1, 0.0) softness 0.1
  state b2 {negative, positive} = threshold(j2, 0.0) softness 0.1
  node t1 {negative, positive} given b2 { negative: 0.2, 0.8  positive: 0.8, 0.2 }
  node t2 {negative, positive} given b1 { negative: 0.8, 0.2  positive: 0.2, 0.8 }
  actions box { 0: t1  1: t2 }
  loss hinge margin 0.5
}''')
    _check(it, _obs(it))


EXTRA_NETS = {
    # two env actions on one configuration: the cross-entropy needs p(c), not pi(a)
    "ce_shared_configuration": '''intuition ce2 for "CartPole-v1" {
  observe theta = obs[2]
  state lean {left, right} = threshold(theta, 0.0)
  node push {left, right} given lean { left: 0.9, 0.1  right: 0.3, 0.7 }
  actions discrete { 0: push=left  1: push=left }
  loss cross_entropy
}''',
    "box_cross_entropy": '''intuition bce for "Swimmer-v5" {
  observe j1 = obs[1], j2 = obs[2]
  state b1 {negative, positive} = threshold(j1, 0.0)
  node t2 {negative, positive} given b1 { negative: 0.8, 0.2  positive: 0.3, 0.7 }
  actions box { 0: free  1: t2 }
  loss cross_entropy
}''',
    "box_margin_above_one": '''intuition bm for "Swimmer-v5" {
  observe j1 = obs[1], j2 = obs[2]
  state b1 {negative, positive} = threshold(j1, 0.0)
  state b2 {negative, positive} = threshold(j2, 0.0)
  node t1 {negative, positive} given b2 { negative: 0.2, 0.8  positive: 0.5, 0.5 }
  node t2 {negative, positive} given b1 { negative: 0.9, 0.1  positive: 0.2, 0.8 }
  actions box { 0: t1  1: t2 }
  loss hinge margin 2.0 weight t1 0.5, t2 3.0
}''',
}


@pytest.mark.parametrize("name", list(EXTRA_NETS), ids=list(EXTRA_NETS))
def test_rows_loss_equals_reference_for_box_and_shared_configurations(name: str):
    it = compile_source(EXTRA_NETS[name], f"{name}.intuit")
    _check(it, _obs(it))


def _all_intuitions():
    return [shire_dsl.load(p) for p in SHIPPED] + [
        compile_source(text, f"{name}.intuit") for name, text in EXTRA_NETS.items()]


def test_float64_rows_match_the_reference_closely():
    """In float64 the rows are exact up to rounding: value and gradient to 1e-10."""
    for it in _all_intuitions():
        _check(it, _obs(it, 128), torch.float64, rtol=1e-10, atol=1e-12, grad_rtol=1e-10)


def test_agreement_is_the_share_of_confident_rows_the_policy_follows():
    for it in _all_intuitions():
        obs = _obs(it, 256)
        g = torch.Generator().manual_seed(3)
        out = torch.randn(256, it.ir.n_actions, generator=g) * 2
        rows = it.prepare(obs)
        q = it.q(obs, torch.float64)
        if it.ir.is_box_action:
            output = GaussianOutput(out, torch.ones(it.ir.n_actions))
            signs = it.preferred_action(obs)
            guided = torch.tensor([d is not None for d in it.checked.action_map.dims])
            confident = (signs[:, guided] != 0).all(-1)
            follows = (torch.sign(out[:, guided]) == signs[:, guided]).all(-1)
        else:
            output = CategoricalOutput.from_logits(out)
            qa = q @ it.constants(torch.device("cpu"), torch.float64).config_to_action
            top = qa.max(-1).values
            n = it.ir.n_actions
            confident = top / qa.sum(-1) > 1 / n + 0.1 * (1 - 1 / n)
            follows = qa.gather(-1, out.argmax(-1, keepdim=True)).squeeze(-1) >= top - 1e-6
        want = follows[confident].float().mean()
        assert float(it.agreement(rows, output)) == pytest.approx(float(want), nan_ok=True), it.name


def test_the_other_action_kind_is_a_clear_error():
    cartpole = shire_dsl.load(ROOT / "intuitions" / "cartpole.intuit")
    swimmer = shire_dsl.load(ROOT / "intuitions" / "swimmer.intuit")
    with pytest.raises(TypeError, match="CategoricalOutput"):
        cartpole.loss(torch.zeros(2, 4), GaussianOutput(torch.zeros(2, 2), torch.ones(2)))
    with pytest.raises(TypeError, match="GaussianOutput"):
        swimmer.loss(torch.zeros(2, 6), CategoricalOutput.from_logits(torch.zeros(2, 2)))
