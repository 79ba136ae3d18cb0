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

The terms' values are read only by the metrics. :func:`head_grad` (the update without
autograd) leaves them unreduced (:class:`HeadTerms`), and :func:`reduce_terms` takes the
means of a whole update's minibatches in a few operations on their stack, each row's sum
the one the minibatch's own mean would take (the same bits).

tests/ppo/test_head.py checks the value and the gradient against the autograd ops
(:meth:`shire_dsl.ppo.algorithm.PPO` with ``fused_update = false``) to 1e-6 on every loss
form; benchmarks/fused_parity.py checks that whole trainings log the same metrics.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import torch

# (rows, logp, p, scale) -> (the intuition loss, d (scale loss) / d p, d (scale loss) / d logp),
# no graph, one gradient None: an intuition's ``loss_grad``
IntuitionGrad = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
                         tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]]


class IntuitionTerm(Protocol):
    """The intuition's term in the head, made once per run (the compiled intuition's
    :class:`~shire_dsl.guide.loss_grad.DiscreteTerm`):

    - ``factor(scale, n)``, once per update and minibatch size: the coefficient ``scale``
      (0-dim) folded into what every minibatch of ``n`` rows shares;
    - ``grad(rows, logp, p, factor) -> (source, d/d p, d/d logp)`` per minibatch: the
      gradient of ``scale`` times the loss (one of the two None) and what its value is
      made from;
    - ``values(sources, factor)``: the values [M] of a list of minibatches' sources;
    - optionally ``prepare(rows, factor)``, once per update: the rollout's rows with what the
      minibatches of that factor's size share computed (None: nothing to prepare), and
      ``grad_prepared(prepared_rows, logp, p, factor)``, ``grad`` on a minibatch of them.
    """

    def factor(self, scale: torch.Tensor, n: int) -> Any: ...

    def grad(self, rows: torch.Tensor, logp: torch.Tensor, p: torch.Tensor, factor: Any
             ) -> tuple[Any, torch.Tensor | None, torch.Tensor | None]: ...

    def values(self, sources: list[Any], factor: Any) -> torch.Tensor: ...


class GradTerm:
    """An intuition that has only ``loss_grad`` as an :class:`IntuitionTerm` (the factor is
    the coefficient itself; the source is the value)."""

    def __init__(self, loss_grad: IntuitionGrad) -> None:
        self.loss_grad = loss_grad

    def factor(self, scale: torch.Tensor, n: int) -> torch.Tensor:
        return scale

    def grad(self, rows, logp, p, factor):
        return self.loss_grad(rows, logp, p, factor)

    def values(self, sources: list[torch.Tensor], factor: Any) -> torch.Tensor:
        return torch.stack(sources)


@dataclass(frozen=True)
class HeadScalars:
    """The numbers a minibatch of ``n`` samples reads, as 0-dim tensors made once per update
    and minibatch size (an operation given a Python number wraps it in a tensor first, which
    costs as much as a small operation): the coefficients per sample (``coefs[k] / n``, the
    factors the eager loss's means put in its gradient), the clip bounds and zero."""

    pg: torch.Tensor  # coefs[0] / n
    vf: torch.Tensor  # coefs[1] / n
    ent: torch.Tensor | None  # -(coefs[2] / n) where the entropy is differentiated
    intuition: Any  # the intuition term's factor of coefs[3] (None without one)
    n: torch.Tensor  # float(n): a mean is the sum divided by it, as torch.mean computes it
    zero: torch.Tensor
    lo: torch.Tensor  # 1 - clip
    hi: torch.Tensor  # 1 + clip
    value_clip: torch.Tensor | None  # (-value_clip, value_clip) with value clipping
    vf_half: torch.Tensor | None  # vf / 2 with value clipping


def head_scalars(coefs: torch.Tensor, n: int, entropy_grad: bool,
                 term: IntuitionTerm | None = None, clip: float = 0.2,
                 value_clip: float | None = None) -> HeadScalars:
    def t(v: float) -> torch.Tensor:
        return torch.tensor(v, dtype=coefs.dtype)

    vf = coefs[1] / n
    return HeadScalars(coefs[0] / n, vf, (coefs[2] / n).neg() if entropy_grad else None,
                       None if term is None else term.factor(coefs[3], n), t(float(n)), t(0.0),
                       t(1.0 - clip), t(1.0 + clip),
                       None if value_clip is None else torch.tensor([-value_clip, value_clip],
                                                                    dtype=coefs.dtype),
                       None if value_clip is None else vf / 2)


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
    rows: Any = None  # the intuition's rows of the minibatch (a tuple: prepared)
    intuition: IntuitionTerm | None = None
    intuition_grad: bool = True  # False: its value is added, its gradient is not (detach)
    scalars: HeadScalars | None = None  # None: made here from coefs, clip and value_clip
    # neg_adv * scalars.pg, where the caller keeps it for a minibatch it steps on again
    # (one minibatch per epoch, the Zoo's setting); None: computed here
    pg_weight: torch.Tensor | None = None
    # rows are the term's prepare()d rows for this minibatch size (grad_prepared reads them)
    rows_prepared: bool = False


class DiscreteHead(torch.autograd.Function):
    """``(logits [B, n], value [B], HeadInputs) -> (terms @ coefs, terms, logratio)``; only
    the first output is differentiable."""

    @staticmethod
    def forward(ctx, logits: torch.Tensor, value: torch.Tensor, x: HeadInputs):
        stacked, logratio, d_logits, d_value = head_and_grad(logits, value, x)
        ctx.save_for_backward(d_logits, d_value)
        ctx.mark_non_differentiable(stacked, logratio)
        return stacked @ x.coefs, stacked, logratio

    @staticmethod
    def backward(ctx, grad, _terms, _logratio):
        d_logits, d_value = ctx.saved_tensors
        return d_logits * grad, d_value * grad, None


@dataclass(frozen=True)
class HeadTerms:
    """One minibatch's loss terms before their means: the surrogate's two candidates ``a``
    and ``b`` [B], the probabilities ``p`` and their logarithms ``logp`` [B, n] (the
    entropy), the squared value errors ``sq`` [B] (unclipped: the errors ``diff``, squared
    when reduced) and ``sq_clipped``, and the intuition term's source."""

    a: torch.Tensor
    b: torch.Tensor
    p: torch.Tensor
    logp: torch.Tensor
    diff: torch.Tensor | None  # without value clipping
    sq: torch.Tensor | None  # with value clipping
    sq_clipped: torch.Tensor | None
    intuition: Any  # the intuition term's source (IntuitionTerm.values reads it)
    x: HeadInputs
    s: HeadScalars


def head_and_grad(logits: torch.Tensor, value: torch.Tensor, x: HeadInputs):
    """``(terms, logratio, d total / d logits, d total / d value)`` for ``total = terms @
    coefs``, without a graph: :class:`DiscreteHead`'s forward."""
    parts, logratio, d_logits, d_value = head_grad(logits, value, x)
    return reduce_terms([parts])[:, 0], logratio, d_logits, d_value


def head_grad(logits: torch.Tensor, value: torch.Tensor, x: HeadInputs):
    """``(HeadTerms, logratio, d total / d logits, d total / d value)``: what
    :mod:`shire_dsl.ppo.backprop` sends on through the networks when no autograd runs at
    all, and the terms as :func:`reduce_terms` takes them."""
    n = logits.shape[0]
    s = x.scalars if x.scalars is not None else head_scalars(
        x.coefs, n, x.entropy_grad, x.intuition, x.clip, x.value_clip)
    logp = torch.log_softmax(logits, -1)
    p = logp.exp()
    where = x.actions.unsqueeze(-1)
    logratio = logp.gather(-1, where).squeeze(-1) - x.old_logp
    ratio = logratio.exp()
    a = x.neg_adv * ratio
    b = x.neg_adv * ratio.clamp(s.lo, s.hi)
    diff, sq, sq_clipped, d_value = _value_loss(value, x, s)
    # The gradient, by the operations autograd runs, in its order (see the module doc).
    # Surrogate: where b is the larger, ratio is clipped and b passes nothing; where the
    # two are equal (inside the clip range) each passes half, which sums to the whole.
    pg_weight = x.pg_weight if x.pg_weight is not None else x.neg_adv * s.pg
    d_act = torch.where(a >= b, pg_weight, s.zero).mul_(ratio)
    d_probs = d_direct = source = None
    if x.entropy_grad:  # H = -sum p logp: -g logp into p, -g p into logp
        g = s.ent
        d_probs, d_direct = g * logp, g * p
    if x.intuition is not None:
        grad = x.intuition.grad_prepared if x.rows_prepared else x.intuition.grad
        source, i_probs, i_logp = grad(x.rows, logp, p, s.intuition)
        if x.intuition_grad:
            d_probs = i_probs if d_probs is None else (d_probs if i_probs is None else i_probs + d_probs)
            d_direct = i_logp if d_direct is None else (d_direct if i_logp is None else i_logp + d_direct)
    # into logp, as autograd sums them: (direct + through p) + through the gather, the
    # gather's one entry per row added in place (x + 0 elsewhere is x, but for the sign of
    # a zero, which no later operation turns into a number)
    through_p = None if d_probs is None else d_probs * p
    d_logp = (d_direct if through_p is None else through_p if d_direct is None
              else d_direct + through_p)
    d_logp = (torch.zeros_like(logp).scatter_(-1, where, d_act.unsqueeze(-1)) if d_logp is None
              else d_logp.scatter_add_(-1, where, d_act.unsqueeze(-1)))
    # d logits = d - p sum(d) by the kernel LogSoftmaxBackward calls (its exp is not
    # torch.exp's to the last bit)
    d_logits = torch._log_softmax_backward_data(d_logp, logp, -1, logits.dtype)
    return HeadTerms(a, b, p, logp, diff, sq, sq_clipped, source, x, s), logratio, d_logits, d_value


def reduce_terms(parts: list[HeadTerms]) -> torch.Tensor:
    """The terms ``[pg, V, H(, I)]`` of each minibatch as columns [K, M]: each a mean, as
    the eager loss takes it (``torch.mean`` is its sum over the minibatch divided by n).
    Minibatches of one size are reduced on their stack, row by row (a row's sum is the
    minibatch's own); others one by one."""
    if len(parts) > 1 and len({t.a.shape[0] for t in parts}) > 1:
        return torch.cat([reduce_terms([t]) for t in parts], 1)
    first = parts[0]
    s, one = first.s, len(parts) == 1
    def stack(name: str) -> torch.Tensor:
        return getattr(first, name).unsqueeze(0) if one else torch.stack(
            [getattr(t, name) for t in parts])

    pg = torch.maximum(stack("a"), stack("b")).sum(1) / s.n
    entropy = (stack("p") * stack("logp")).sum(-1).sum(1).div(s.n).neg()
    if first.diff is not None:
        v = stack("diff").square().sum(1) / s.n
    else:
        v = torch.maximum(stack("sq"), stack("sq_clipped")).sum(1) / s.n
    terms = [pg, v, entropy]
    if first.intuition is not None:
        terms.append(first.x.intuition.values([t.intuition for t in parts], s.intuition))
    return torch.stack(terms)


def _value_loss(value: torch.Tensor, x: HeadInputs, s: HeadScalars):
    """``(diff, sq, sq_clipped, d_value)``: the value errors (unclipped: ``diff``, else the
    squared errors and their clipped form, which the loss is the mean of) and the gradient
    of vf times the value loss (``s.vf`` = vf / n) with respect to the value. ``2 diff`` is
    written ``diff + diff`` (the same number: doubling is exact)."""
    g = s.vf
    diff = value - x.returns
    if x.old_values is None:
        return diff, None, None, g * (diff + diff)
    lo, hi = s.value_clip.unbind()
    delta = value - x.old_values
    clipped = x.old_values + delta.clamp(lo, hi)
    diff_clipped = clipped - x.returns
    sq, sq_clipped = diff.square(), diff_clipped.square()
    # max: the larger passes the gradient (each half where they are equal); the clipped one
    # only where the clamp let delta through
    half = torch.where(sq == sq_clipped, s.vf_half, g)
    through = (delta >= lo) & (delta <= hi)
    d_value = (torch.where(sq >= sq_clipped, half, s.zero) * (diff + diff)
               + torch.where((sq <= sq_clipped) & through, half, s.zero) * (diff_clipped + diff_clipped))
    return None, sq, sq_clipped, d_value


__all__ = ["DiscreteHead", "GradTerm", "HeadInputs", "HeadScalars", "HeadTerms", "IntuitionGrad",
           "IntuitionTerm", "head_and_grad", "head_grad", "head_scalars", "reduce_terms"]
