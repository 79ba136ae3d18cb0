"""A Categorical policy's minibatch loss in closed form: one autograd node instead of thirty.

For ``Discrete`` actions an update step's loss is ``terms @ coefs`` with terms
``[pg, V, H(, I)]``: the clipped surrogate of the ratio of the log-softmax's log-probability,
the value loss (plain or clipped), the mean entropy, and the intuition loss. Written as
autograd operations that is some thirty small forward operations and as many backward
nodes, each costing microseconds at PPO's minibatch sizes. :class:`DiscreteHead` computes
the terms and the gradient of ``terms @ coefs`` with respect to the logits and the value in
its forward, without a graph, and its backward only scales them.

Every gradient is taken with respect to the normalised log-probabilities ``logp`` (with
``p = exp(logp)``) and then sent once through the log-softmax: ``d logits = d - p sum(d)``.
tests/ppo/test_head.py checks the value and the gradient against the autograd ops
(:meth:`shire_dsl.ppo.algorithm.PPO` with ``fused_update = false``) to 1e-6 on every loss
form; benchmarks/fused_parity.py checks that whole trainings log the same metrics.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

# (rows, logp, p, scale) -> (the intuition loss, d (scale loss) / d logp), no graph
IntuitionGrad = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
                         tuple[torch.Tensor, torch.Tensor]]


@dataclass(frozen=True)
class HeadInputs:
    """What one minibatch's loss reads besides the policy's logits and values."""

    actions: torch.Tensor  # [B] int64
    old_logp: torch.Tensor  # [B]
    neg_adv: torch.Tensor  # [B], minus the normalised advantages
    returns: torch.Tensor  # [B]
    old_values: torch.Tensor | None  # [B] with value clipping, else None
    value_clip: float | None
    clip: float
    coefs: torch.Tensor  # [1, vf, -ent or 0(, lambda)], as the eager update's
    entropy_grad: bool  # False: the entropy is logged, not differentiated
    rows: torch.Tensor | None = None  # the intuition's rows of the minibatch
    intuition: IntuitionGrad | None = None
    intuition_grad: bool = True  # False: its value is added, its gradient is not (detach)


class DiscreteHead(torch.autograd.Function):
    """``(logits [B, n], value [B], HeadInputs) -> (terms @ coefs, terms, logratio)``; only
    the first output is differentiable."""

    @staticmethod
    def forward(ctx, logits: torch.Tensor, value: torch.Tensor, x: HeadInputs):
        total, stacked, logratio, d_logits, d_value = head_and_grad(logits, value, x)
        ctx.save_for_backward(d_logits, d_value)
        ctx.mark_non_differentiable(stacked, logratio)
        return total, stacked, logratio

    @staticmethod
    def backward(ctx, grad, _terms, _logratio):
        d_logits, d_value = ctx.saved_tensors
        return d_logits * grad, d_value * grad, None


def head_and_grad(logits: torch.Tensor, value: torch.Tensor, x: HeadInputs):
    """``(terms @ coefs, terms, logratio, d total / d logits, d total / d value)``, without a
    graph: :class:`DiscreteHead`'s forward, and what :mod:`shire_dsl.ppo.backprop` sends
    on through the networks when no autograd runs at all."""
    logp = torch.log_softmax(logits, -1)
    p = logp.exp()
    where = x.actions.unsqueeze(-1)
    logratio = logp.gather(-1, where).squeeze(-1) - x.old_logp
    ratio = logratio.exp()
    a = x.neg_adv * ratio
    b = x.neg_adv * ratio.clamp(1.0 - x.clip, 1.0 + x.clip)
    n = logits.shape[0]
    plogp = p * logp
    terms = [torch.maximum(a, b).mean(), None, plogp.sum(-1).mean().neg()]
    terms[1], d_value = _value_loss(value, x)
    # The gradient, by the operations autograd runs, in its order (see the module doc).
    # Surrogate: where b is the larger, ratio is clipped and b passes nothing; where the
    # two are equal (inside the clip range) each passes half, which sums to the whole.
    d_act = torch.where(a >= b, x.neg_adv * (x.coefs[0] / n), 0.0).mul_(ratio)
    d_gather = torch.zeros_like(logp).scatter_(-1, where, d_act.unsqueeze(-1))
    d_probs = d_direct = None
    if x.entropy_grad:  # H = -sum p logp: -g logp into p, -g p into logp
        g = (x.coefs[2] / n).neg()
        d_probs, d_direct = g * logp, g * p
    if x.intuition is not None:
        i_loss, i_probs, i_logp = x.intuition(x.rows, logp, p, x.coefs[3])
        terms.append(i_loss)
        if x.intuition_grad:
            d_probs = i_probs if d_probs is None else (d_probs if i_probs is None else i_probs + d_probs)
            d_direct = i_logp if d_direct is None else (d_direct if i_logp is None else i_logp + d_direct)
    # into logp, as autograd sums them: (direct + through p) + through the gather
    through_p = None if d_probs is None else d_probs * p
    d_logp = (d_direct if through_p is None else through_p if d_direct is None
              else d_direct + through_p)
    d_logp = d_gather if d_logp is None else d_logp + d_gather
    # d logits = d - p sum(d) by the kernel LogSoftmaxBackward calls (its exp is not
    # torch.exp's to the last bit)
    d_logits = torch._log_softmax_backward_data(d_logp, logp, -1, logits.dtype)
    stacked = torch.stack(terms)
    return stacked @ x.coefs, stacked, logratio, d_logits, d_value


def _value_loss(value: torch.Tensor, x: HeadInputs) -> tuple[torch.Tensor, torch.Tensor]:
    """The value loss and the gradient of vf times it with respect to the value."""
    g = x.coefs[1] / value.shape[0]
    diff = value - x.returns
    if x.old_values is None:
        return diff.square().mean(), g * (2.0 * diff)
    delta = value - x.old_values
    clipped = x.old_values + delta.clamp(-x.value_clip, x.value_clip)
    diff_clipped = clipped - x.returns
    sq, sq_clipped = diff.square(), diff_clipped.square()
    # max: the larger passes the gradient (each half where they are equal); the clipped one
    # only where the clamp let delta through
    half = torch.where(sq == sq_clipped, g / 2, g)
    through = (delta >= -x.value_clip) & (delta <= x.value_clip)
    d_value = (torch.where(sq >= sq_clipped, half, 0.0) * (2.0 * diff)
               + torch.where((sq <= sq_clipped) & through, half, 0.0) * (2.0 * diff_clipped))
    return torch.maximum(sq, sq_clipped).mean(), d_value


__all__ = ["DiscreteHead", "HeadInputs", "IntuitionGrad", "head_and_grad"]
