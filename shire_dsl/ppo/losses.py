"""PPO's minibatches, their loss (+ the intuition term) and its gradient, by one of three paths.

The value loss is ``mse(V, R)`` times ``vf_coef`` (Stable-Baselines3's scale, so the same
``vf_coef`` means the same thing there and here); optional value clipping is CleanRL's
``max(unclipped, clipped)``. The three paths:

- **closed form** (Categorical head, tanh MLPs; the default where it applies): the networks'
  forward keeps what their backward needs (:mod:`~shire_dsl.ppo.backprop`), the head gives
  the gradient at the logits and the value (:func:`~shire_dsl.ppo.head.head_and_grad`), and
  the backward writes every parameter's gradient. No autograd; autograd's numbers to the
  last bit;
- **fused head** (Categorical head, other networks): the head as one autograd node
  (:class:`~shire_dsl.ppo.head.DiscreteHead`), the networks through autograd;
- **autograd** (Gaussian heads, ``fused_update = false``, an intuition loss without a
  closed-form gradient): the loss as plain autograd operations, the reference the other two
  are tested against (tests/ppo/test_head.py, benchmarks/fused_parity.py).

:meth:`MinibatchLoss.gradient` writes the gradient into the policy's flat gradient; the
update (:mod:`shire_dsl.ppo.algorithm`) clips it and steps the optimiser.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from shire_dsl.ppo import backprop
from shire_dsl.ppo.config import PPOConfig
from shire_dsl.ppo.head import DiscreteHead, HeadInputs, head_and_grad
from shire_dsl.ppo.policy import ActorCritic


@dataclass(frozen=True)
class Minibatch:
    """One minibatch's slice of the batch (``rows``: the intuition's, when it pulls;
    ``bias``: the guide's on the logits, when it has one)."""

    obs: torch.Tensor
    actions: torch.Tensor
    old_logp: torch.Tensor
    neg_adv: torch.Tensor  # minus the (normalised) advantages: the surrogate is a loss
    returns: torch.Tensor
    old_values: torch.Tensor | None  # only with value clipping
    rows: torch.Tensor | None
    bias: torch.Tensor | None = None


def minibatches(batch: dict[str, torch.Tensor], rows: torch.Tensor | None, c: PPOConfig,
                rng: np.random.Generator) -> Iterator[Minibatch]:
    """``n_epochs`` passes over the batch in ``batch_size`` minibatches, each epoch in a new
    order drawn from ``rng``; the advantages normalised per minibatch (``norm_adv``)."""
    b_adv = batch["advantages"]
    B = b_adv.shape[0]
    value_clip = c.value_clip is not None

    def neg_normalized(adv: torch.Tensor) -> torch.Tensor:
        if c.norm_adv and adv.numel() > 1:  # per-minibatch advantage normalisation
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        return -adv

    if c.batch_size >= B:  # one minibatch: order is irrelevant, skip the gathers
        whole = Minibatch(batch["obs"], batch["actions"], batch["logprobs"],
                          neg_normalized(b_adv), batch["returns"],
                          batch["values"] if value_clip else None, rows, batch.get("bias"))
        for _epoch in range(c.n_epochs):
            yield whole
        return
    keys = ("obs", "actions", "logprobs", "advantages", "returns") + (
        ("values",) if value_clip else ()) + (("bias",) if "bias" in batch else ())
    for _epoch in range(c.n_epochs):
        perm = torch.from_numpy(rng.permutation(B))
        # one gather per tensor and epoch; each minibatch is then a slice (a view)
        s = {k: batch[k].index_select(0, perm) for k in keys}
        s_rows = None if rows is None else rows.index_select(0, perm)
        for start in range(0, B, c.batch_size):
            mb = slice(start, start + c.batch_size)
            yield Minibatch(s["obs"][mb], s["actions"][mb], s["logprobs"][mb],
                            neg_normalized(s["advantages"][mb]), s["returns"][mb],
                            s["values"][mb] if value_clip else None,
                            None if s_rows is None else s_rows[mb],
                            s["bias"][mb] if "bias" in s else None)


def closed_form_layers(policy: ActorCritic) -> tuple[list[nn.Linear], list[nn.Linear]] | None:
    """The actor's and critic's layers when :mod:`~shire_dsl.ppo.backprop` can run their
    backward and they hold every parameter, else None (autograd)."""
    actor, critic = (backprop.closed_form_layers(net) for net in (policy.actor, policy.critic))
    if actor is None or critic is None:
        return None
    covered = {id(p) for layer in actor + critic for p in (layer.weight, layer.bias)}
    return (actor, critic) if covered == {id(p) for p in policy.parameters()} else None


def stop_at_kl(logratio: torch.Tensor, target_kl: float | None) -> bool:
    """Whether the minibatch's approximate KL passes 1.5 x target_kl (stop the update)."""
    if target_kl is None:
        return False
    with torch.no_grad():
        approx_kl = ((logratio.exp() - 1.0) - logratio).mean().item()
    return approx_kl > 1.5 * target_kl


class MinibatchLoss:
    """The loss of one minibatch and its gradient for ``policy`` (whose flat gradient is
    ``flat_grad``); ``aux``: the intuition loss (``loss``, and ``loss_grad`` for the closed
    form), or None."""

    def __init__(self, config: PPOConfig, policy: ActorCritic, flat_grad: torch.Tensor,
                 discrete_actions: bool, aux: Any | None = None) -> None:
        self.config, self.policy, self.flat_grad = config, policy, flat_grad
        self.discrete_actions = discrete_actions
        self.aux = aux
        self.fused = config.fused_update and discrete_actions  # the head is Categorical's
        # ... and the networks' backward too (tanh MLPs): no autograd in a step
        self.layers = closed_form_layers(policy) if self.fused else None

    def gradient(self, mb: Minibatch, clip: float, coefs: torch.Tensor, entropy_grad: bool
                 ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Write d (terms @ coefs) / d θ into the flat gradient; the loss terms and the
        log-ratios (None: the minibatch passes target KL, and nothing is written)."""
        # an auxiliary loss without a closed-form gradient takes the autograd path
        fused = self.fused and (mb.rows is None or hasattr(self.aux, "loss_grad"))
        if fused and self.layers is not None:
            return self.closed_form(mb, clip, coefs, entropy_grad)
        out, value = self.policy.actor_out(mb.obs, mb.bias), self.policy.value(mb.obs)
        loss = self.fused_loss if fused else self.autograd_loss
        total, stacked, logratio = loss(mb, out, value, clip, coefs, entropy_grad)
        if stop_at_kl(logratio, self.config.target_kl):
            return None
        self.flat_grad.zero_()
        total.backward()
        return stacked, logratio

    def closed_form(self, mb: Minibatch, clip: float, coefs: torch.Tensor, entropy_grad: bool
                    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """:meth:`gradient` without autograd: the networks' forward keeps what their
        backward needs, the head gives the gradient at the logits and the value, and
        :func:`~shire_dsl.ppo.backprop.backward` writes every parameter's gradient (all of
        them: no zeroing). Autograd's numbers to the last bit."""
        actor, critic = self.layers
        with torch.no_grad():
            out, actor_acts = backprop.forward(actor, mb.obs)
            if mb.bias is not None:  # a constant on the logits: the same gradient at them
                out = out + mb.bias
            value, critic_acts = backprop.forward(critic, mb.obs)
            _, stacked, logratio, d_logits, d_value = head_and_grad(
                out, value.squeeze(-1), self.head_inputs(mb, clip, coefs, entropy_grad))
            if stop_at_kl(logratio, self.config.target_kl):
                return None
            backprop.backward(actor, actor_acts, d_logits)
            backprop.backward(critic, critic_acts, d_value.unsqueeze(-1))
        return stacked, logratio

    def head_inputs(self, mb: Minibatch, clip: float, coefs: torch.Tensor,
                    entropy_grad: bool) -> HeadInputs:
        c = self.config
        return HeadInputs(mb.actions, mb.old_logp, mb.neg_adv, mb.returns, mb.old_values,
                          c.value_clip, clip, coefs, entropy_grad, mb.rows,
                          None if mb.rows is None else self.aux.loss_grad,
                          not c.intuition_detach)

    def fused_loss(self, mb: Minibatch, out: torch.Tensor, value: torch.Tensor, clip: float,
                   coefs: torch.Tensor, entropy_grad: bool):
        """The loss of the policy's ``out`` and ``value`` as one
        :class:`~shire_dsl.ppo.head.DiscreteHead` (closed-form gradient)."""
        return DiscreteHead.apply(out, value, self.head_inputs(mb, clip, coefs, entropy_grad))

    def autograd_loss(self, mb: Minibatch, out: torch.Tensor, value: torch.Tensor, clip: float,
                      coefs: torch.Tensor, entropy_grad: bool):
        """The loss as plain autograd operations: (terms @ coefs, terms, log-ratios)."""
        c, policy = self.config, self.policy
        new_logp, entropy, log_probs, probs = policy.log_prob_entropy(
            out, mb.actions, entropy_grad, want_probs=mb.rows is not None)
        logratio = new_logp - mb.old_logp
        ratio = logratio.exp()
        # the clipped surrogate, as a loss: max(-A r, -A clip(r, 1 - eps, 1 + eps))
        pg_loss = torch.max(mb.neg_adv * ratio,
                            mb.neg_adv * ratio.clamp(1.0 - clip, 1.0 + clip)).mean()
        if mb.old_values is not None:
            v_clipped = mb.old_values + (value - mb.old_values).clamp(-c.value_clip, c.value_clip)
            v_loss = torch.max((value - mb.returns).square(),
                               (v_clipped - mb.returns).square()).mean()
        else:
            v_loss = (value - mb.returns).square().mean()
        terms = [pg_loss, v_loss, entropy.mean()]
        if mb.rows is not None:  # the intuition loss, on the current policy's outputs
            output = (CategoricalOutput(log_probs, probs) if self.discrete_actions
                      else GaussianOutput(out, policy.log_std.exp()))
            with torch.set_grad_enabled(not c.intuition_detach):  # detach: same value, no gradient
                terms.append(self.aux.loss(mb.rows, output))
        stacked = torch.stack(terms)
        return stacked @ coefs, stacked.detach(), logratio.detach()


__all__ = ["Minibatch", "MinibatchLoss", "closed_form_layers", "minibatches", "stop_at_kl"]
