"""The PPO hot path (per-sample rows from prepare, then loss_from_log_probs /
loss_from_normal) gives the reference loss(obs, dist): same value, same gradient."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import shire_dsl
from shire_dsl.compiler import compile_source

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "intuitions").glob("*.intuit"))


def _obs(it, n: int = 64) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    env = it.checked.env
    if env.obs_kind == "discrete":
        return torch.randint(0, env.obs_n, (n,), generator=g)
    return torch.randn(n, env.obs_n, generator=g, dtype=torch.float32) * 0.5


def _check(it, obs):
    aux = it.as_aux_loss()
    rows = aux.prepare(obs)
    g = torch.Generator().manual_seed(1)
    if it.checked.env.action_kind == "discrete":
        logits = torch.randn(len(obs), it.checked.env.action_n, generator=g).requires_grad_()
        ref = it.loss(obs, torch.distributions.Categorical(logits=logits))
        (g_ref,) = torch.autograd.grad(ref, logits)
        fast = aux.loss_from_log_probs(rows, torch.log_softmax(logits, -1))
        (g_fast,) = torch.autograd.grad(fast, logits)
    else:
        d = it.checked.env.action_n
        loc = torch.randn(len(obs), d, generator=g).requires_grad_()
        log_std = torch.zeros(d).requires_grad_()
        ref = it.loss(obs, torch.distributions.Normal(loc, log_std.exp().expand_as(loc)))
        g_ref = torch.autograd.grad(ref, (loc, log_std))
        fast = aux.loss_from_normal(rows, loc, log_std.exp())
        g_fast = torch.autograd.grad(fast, (loc, log_std))
    torch.testing.assert_close(fast, ref.to(fast.dtype), rtol=1e-5, atol=1e-6)
    for a, b in zip(g_fast if isinstance(g_fast, tuple) else (g_fast,),
                    g_ref if isinstance(g_ref, tuple) else (g_ref,), strict=True):
        torch.testing.assert_close(a, b.to(a.dtype), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_fast_path_equals_reference_on_shipped_intuitions(path: Path):
    it = shire_dsl.load(path)
    _check(it, _obs(it))


VARIANTS = {
    "margin_below_one": "loss hinge margin 0.4 weight push 2.0",
    "margin_above_one": "loss hinge margin 1.5",
    "cross_entropy": "loss cross_entropy weight push 3.0",
}


@pytest.mark.parametrize("loss", list(VARIANTS.values()), ids=list(VARIANTS))
def test_fast_path_equals_reference_for_every_loss_form(loss: str):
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


def test_fast_path_equals_reference_with_soft_states():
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
def test_fast_path_equals_reference_for_box_and_shared_configurations(name: str):
    it = compile_source(EXTRA_NETS[name], f"{name}.intuit")
    _check(it, _obs(it))


def _all_intuitions():
    return [shire_dsl.load(p) for p in SHIPPED] + [
        compile_source(text, f"{name}.intuit") for name, text in EXTRA_NETS.items()]


def test_float64_rows_match_the_reference_closely():
    """In float64 the rows are exact up to rounding: value and gradient to 1e-10."""
    for it in _all_intuitions():
        obs = _obs(it, 128)
        rows = it.kernel.aux_rows(obs, torch.float64)
        assert rows.dtype == torch.float64 and rows.shape == (128, it.kernel.LOSS_COLUMNS)
        g = torch.Generator().manual_seed(2)
        if it.ir.is_box_action:
            loc = torch.randn(128, it.ir.n_actions, generator=g, dtype=torch.float64)
            scale = torch.rand(it.ir.n_actions, generator=g, dtype=torch.float64) + 0.3
            loc.requires_grad_()
            ref = it.loss(obs, torch.distributions.Normal(loc, scale.expand_as(loc)))
            fast = it.kernel.loss_from_normal(rows, loc, scale)
        else:
            loc = torch.randn(128, it.ir.n_actions, generator=g, dtype=torch.float64) * 3
            loc.requires_grad_()
            ref = it.loss(obs, torch.distributions.Categorical(logits=loc))
            log_probs = torch.log_softmax(loc, -1)
            fast = it.kernel.loss_from_log_probs(rows, log_probs, log_probs.exp())
        (g_ref,) = torch.autograd.grad(ref, loc)
        (g_fast,) = torch.autograd.grad(fast, loc)
        torch.testing.assert_close(fast, ref, rtol=1e-10, atol=1e-12, msg=it.name)
        torch.testing.assert_close(g_fast, g_ref, rtol=1e-10, atol=1e-12, msg=it.name)


def test_agreement_from_rows_equals_agreement_from_q():
    for it in _all_intuitions():
        obs = _obs(it, 256)
        g = torch.Generator().manual_seed(3)
        out = torch.randn(256, it.ir.n_actions, generator=g) * 2
        dist = (torch.distributions.Normal(out, torch.ones_like(out)) if it.ir.is_box_action
                else torch.distributions.Categorical(logits=out))
        aux = it.as_aux_loss()
        from_rows = aux.agreement(aux.prepare_agreement(obs), dist)
        from_q = it.agreement(it.prepare(obs), dist)
        assert float(from_rows) == pytest.approx(float(from_q), nan_ok=True), it.name


def test_the_other_action_kind_is_a_clear_error():
    cartpole = shire_dsl.load(ROOT / "intuitions" / "cartpole.intuit").as_aux_loss()
    swimmer = shire_dsl.load(ROOT / "intuitions" / "swimmer.intuit").as_aux_loss()
    with pytest.raises(TypeError, match="loss_from_log_probs"):
        cartpole.loss_from_normal(torch.zeros(2, 2), torch.zeros(2, 2), torch.ones(2))
    with pytest.raises(TypeError, match="loss_from_normal"):
        swimmer.loss_from_log_probs(torch.zeros(2, 6), torch.zeros(2, 2))
