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
