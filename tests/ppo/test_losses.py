"""The minibatches and the update's deferred means are the per-minibatch formulas to the
bit: the advantages normalised for a whole epoch at once, and the loss terms reduced on the
stack of an update's minibatches (a one-bit difference grows into another training)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from shire_dsl.ppo import PPO, resolve_config
from shire_dsl.ppo.head import reduce_terms
from shire_dsl.ppo.losses import minibatches


def _batch(B: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    scale = 10 * torch.rand((), generator=g)
    return {"obs": torch.randn(B, 4, generator=g), "actions": torch.randint(0, 2, (B,), generator=g),
            "logprobs": -torch.rand(B, generator=g),
            "advantages": scale * torch.randn(B, generator=g) + torch.randn((), generator=g),
            "returns": torch.randn(B, generator=g), "values": torch.randn(B, generator=g)}


@pytest.mark.parametrize(("B", "size"), [(2048, 64), (256, 32), (300, 100), (250, 100), (64, 1)])
def test_epoch_normalisation_is_each_slices_own(B, size):
    cfg = resolve_config("CartPole-v1", overrides=dict(batch_size=size, n_epochs=2))
    for seed in range(20):
        batch = _batch(B, seed)
        got = list(minibatches(batch, None, cfg, np.random.default_rng(seed)))
        rng = np.random.default_rng(seed)
        want = []
        for _ in range(cfg.n_epochs):
            adv = batch["advantages"].index_select(0, torch.from_numpy(rng.permutation(B)))
            for start in range(0, B, size):
                a = adv[start:start + size]
                want.append(-((a - a.mean()) / (a.std() + 1e-8)) if a.numel() > 1 else -a)
        assert len(got) == len(want)
        for mb, w in zip(got, want, strict=True):
            assert torch.equal(mb.neg_adv, w)


@pytest.mark.parametrize("value_clip", [None, 0.2])
def test_an_updates_terms_reduced_together_are_each_minibatchs_own(value_clip):
    import shire_dsl
    from shire_dsl.ppo.run import intuition_step

    aux = shire_dsl.load(Path(__file__).resolve().parents[2] / "intuitions" / "cartpole.intuit")
    cfg = resolve_config("CartPole-v1", overrides=dict(
        num_steps=256, batch_size=64, n_epochs=3, value_clip=value_clip,
        intuition_trust="advantage", final_eval_episodes=0))
    ppo = PPO(*intuition_step(cfg, aux))
    batch = ppo.compute_advantages(ppo.collect_rollout())
    rows = ppo.intuition_step(batch).rows
    coefs = torch.tensor([1.0, 0.5, 0.0, 0.1])
    prepared = ppo.loss.prepare_rows(rows, coefs, 0.2, False)  # as the update does
    assert isinstance(prepared, tuple)  # the hinge prepared: C, G and its two gradients
    parts = [ppo.loss.closed_form(mb, 0.2, coefs, False)[0]
             for mb in minibatches(batch, prepared, cfg, ppo.rng)]
    together = reduce_terms(parts)
    alone = torch.cat([reduce_terms([t]) for t in parts], 1)
    assert together.shape == (4, len(parts))
    assert torch.equal(together, alone)
    # and each column is the eager means of its minibatch
    for k, t in enumerate(parts):
        pg = torch.maximum(t.a, t.b).mean()
        v = (t.diff.square().mean() if value_clip is None
             else torch.maximum(t.sq, t.sq_clipped).mean())
        ent = (t.p * t.logp).sum(-1).mean().neg()
        c, gz = t.intuition  # the hinge's C and G z
        hinge = (c - gz).clamp_min(0.0).mean()
        assert torch.equal(together[:, k], torch.stack([pg, v, ent, hinge]))
