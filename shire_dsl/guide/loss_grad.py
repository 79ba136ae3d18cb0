"""The Discrete loss forms' closed-form gradient, for a trainer that writes its own backward
(our PPO's closed-form head, ``ppo/head.py``): :class:`DiscreteTerm` (what does not depend on
the policy paid once per update), ``discrete_value_and_grad`` and the single-node
:class:`FusedDiscreteLoss`; and :func:`loss_function`, which picks the fused form or the plain
autograd ops (:func:`~shire_dsl.guide.loss.autograd_loss_function`), the reference every
number here equals to the last bit."""

from __future__ import annotations

from typing import Any

import torch

from shire_dsl.guide.loss import (
    _LOG_LOG_FLOOR,
    LOG_FLOOR,
    Constants,
    LossFn,
    LossSpec,
    autograd_loss_function,
)


def loss_function(spec: LossSpec, constants: Constants, fused: bool = False) -> LossFn:
    """The per-minibatch loss (rows, output) -> scalar for ``spec``'s form, unchecked.

    ``fused``: a Discrete form as one autograd node (:class:`FusedDiscreteLoss`) whose
    forward also computes the gradient. Not the default: measured in process against the
    plain ops (CartPole, 256 rows, interleaved, thread CPU time) it cost more, not less (a
    Python autograd.Function and the ops of its hand-written gradient outweigh the graph it
    saves at these sizes)."""
    if not (fused and spec.discrete_actions):
        return autograd_loss_function(spec, constants)
    value_and_grad = discrete_value_and_grad(spec, constants)
    reference = autograd_loss_function(spec, constants)

    def fused_loss(rows, out):
        log_probs = out.log_probs
        if not (torch.is_grad_enabled() and log_probs.requires_grad):
            return reference(rows, out)  # no gradient wanted: the value alone
        return FusedDiscreteLoss.apply(log_probs, rows, value_and_grad)
    return fused_loss


class FusedDiscreteLoss(torch.autograd.Function):
    """A Discrete intuition loss as one node: forward computes the value and its gradient
    with respect to the normalised log-probabilities (no graph); backward scales that
    gradient by the incoming one. Checked against the plain ops in tests/guide."""

    @staticmethod
    def forward(ctx, log_probs, rows, value_and_grad):
        log_probs = log_probs.detach()
        probs = log_probs.exp()
        value, d_probs, grad = value_and_grad(rows, log_probs, probs,
                                              torch.ones((), dtype=log_probs.dtype))
        grad = d_probs * probs if grad is None else grad
        ctx.save_for_backward(grad)
        return value

    @staticmethod
    def backward(ctx, grad_output):
        (grad,) = ctx.saved_tensors
        return grad * grad_output, None, None


def discrete_value_and_grad(spec: LossSpec, constants: Constants):
    """(rows, log_probs, probs, scale) -> (loss, d/d probs, d/d log_probs) of ``scale`` (a 0-dim
    tensor) times a Discrete form's loss, without a graph; one of the two gradients is None
    (hinge and cross-entropy over configurations read probs, cross-entropy over actions
    log_probs). For a caller that writes its own backward (FusedDiscreteLoss), which multiplies
    d/d probs by probs (probs = exp(log_probs)). :class:`DiscreteTerm` in one call; the
    operations are the ones autograd runs for :func:`autograd_loss_function`, in its order
    and dtype, so that the gradient is the same to the last bit (a bit's difference grows
    into another training)."""
    term = DiscreteTerm(spec, constants)

    def value_and_grad(rows, logp, p, scale):
        return term(rows, logp, p, term.factor(scale, rows.shape[0]))
    return value_and_grad


class DiscreteTerm:
    """A Discrete form's loss and its gradient, without a graph, for a trainer that writes its
    own backward (our PPO's closed-form head, ``ppo/head.py``).

    What does not depend on the policy is paid once:

    - ``factor(scale, n)``, once per update and minibatch size: the form's constants on the
      coefficient's device and dtype and the coefficient ``scale`` divided out over a
      minibatch of ``n`` rows (the mean's factor);
    - ``prepare(rows, factor)``, once per update: the rollout's rows with the hinge's two
      possible gradients per sample made (the active side's and the clipped side's), so that
      a minibatch only chooses between them.

    Per minibatch, ``grad`` (or ``grad_prepared`` on prepared rows) runs only what reads the
    policy: the gradient of ``scale`` times the loss with respect to ``p`` or to ``logp`` (the
    other None) and the loss's source; ``values`` takes the losses of a list of minibatches'
    sources at once (the metrics read them, per update). Every number is the one autograd
    computes for :func:`autograd_loss_function`, to the last bit.

    The hinge: ``h = C - G z`` with ``z = p @ S``; it pulls where ``h > 0``, which is
    ``C > G z`` (the sign of a rounded difference is the exact one's), so ``h`` itself is
    made only for the value.
    """

    def __init__(self, spec: LossSpec, constants: Constants):
        self.kind, self.n = spec.row_kind, spec.loss_columns
        self.constants = constants

    def factor(self, scale: torch.Tensor, n: int) -> tuple[torch.Tensor, Any, torch.Tensor, torch.Tensor]:
        """(the per-element factor of ``scale``, the form's constant matrix and its
        transpose, 0 and the element count as 0-dim tensors: a mean is torch.mean's sum /
        count)."""
        k = self.constants(scale.device, scale.dtype)
        zero = torch.zeros((), dtype=scale.dtype, device=scale.device)
        if self.kind == "hinge":  # d relu(h) / d h = 1 where h > 0: times -scale / h.numel()
            numel = n * (self.n // 2)
            return ((scale / numel).neg(), (k.score_cols, k.score_cols.T), zero,
                    torch.tensor(float(numel), dtype=scale.dtype, device=scale.device))
        m = k.action_to_config if self.kind == "ce_configs" else None
        return (scale / (n * self.n), None if m is None else (m, m.T), zero,
                torch.tensor(float(n * self.n), dtype=scale.dtype, device=scale.device))

    def __call__(self, rows: torch.Tensor, logp: torch.Tensor, p: torch.Tensor, factor: Any
                 ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """(the loss, d/d p, d/d logp) of one minibatch."""
        source, d_probs, d_logp = self.grad(rows, logp, p, factor)
        return self.values([source], factor)[0], d_probs, d_logp

    def grad(self, rows: torch.Tensor, logp: torch.Tensor, p: torch.Tensor,
             factor: tuple[torch.Tensor, Any, torch.Tensor, torch.Tensor]
             ) -> tuple[Any, torch.Tensor | None, torch.Tensor | None]:
        """(the loss's source, d/d p, d/d logp) of one minibatch of the rollout's rows."""
        f, mats, zero, _ = factor
        kind, n = self.kind, self.n
        if kind == "hinge":  # mean(relu(C - G z)), z = p @ S
            m, m_t = mats
            j = n // 2
            c, g = rows[:2] if isinstance(rows, tuple) else (rows[:, :j], rows[:, j:n])
            gz = g * (p @ m)
            dz = torch.where(c > gz, f, zero).mul_(g)
            return (c, gz), dz @ m_t, None
        r = rows[:, :n]
        if kind == "affine":  # mean(R p)
            return r * p, r * f, None
        if kind == "ce_actions":  # mean(R max(logp, log floor))
            return (r * logp.clamp_min(_LOG_LOG_FLOOR), None,
                    torch.where(logp >= _LOG_LOG_FLOOR, r * f, zero))
        m, m_t = mats  # ce_configs: mean(R log max(p A, floor))
        pc = p @ m
        floored = pc.clamp_min(LOG_FLOOR)
        dpc = torch.where(pc >= LOG_FLOOR, (r * f) / floored, zero)
        return r * torch.log(floored), dpc @ m_t, None

    def prepare(self, rows: torch.Tensor, factor: tuple[torch.Tensor, Any, torch.Tensor, torch.Tensor]
                ) -> tuple[torch.Tensor, ...] | None:
        """Once per update, the rollout's rows [N, ...] for minibatches of the factor's size
        (None: this form prepares nothing), as separate tensors (a minibatch then slices
        nothing). The hinge's gradient at z is ``f G`` where the hinge pulls and ``0 G``
        elsewhere (:meth:`grad`'s ``where(C > G z, f, 0) G``); with one column (a two-state
        node) its gradient at p is that times ``S^T``, one product each (the matrix product
        of a column and a row, to the bit). ``(C, G, f G S^T, 0 G S^T)``, or ``(C, G, f G,
        0 G)`` with several columns; :meth:`grad` reads ``C`` and ``G`` of them too."""
        if self.kind != "hinge":
            return None
        f, (_, m_t), zero, _ = factor
        j = self.n // 2
        c, g = rows[:, :j].contiguous(), rows[:, j:self.n].contiguous()
        active, idle = g * f, g * zero
        if j == 1:
            active, idle = active * m_t, idle * m_t
        return c, g, active, idle

    def grad_prepared(self, rows: torch.Tensor, logp: torch.Tensor, p: torch.Tensor,
                      factor: tuple[torch.Tensor, Any, torch.Tensor, torch.Tensor]
                      ) -> tuple[Any, torch.Tensor | None, torch.Tensor | None]:
        """:meth:`grad` on a minibatch of :meth:`prepare`'s rows: per minibatch only z, which
        side of the hinge each sample is on, and its gradient."""
        _, (m, m_t), _, _ = factor
        c, g, active, idle = rows
        gz = g * (p @ m)
        dz = torch.where(c > gz, active, idle)
        return (c, gz), (dz if self.n == 2 else dz @ m_t), None

    def values(self, sources: list[Any], factor: tuple[torch.Tensor, Any, torch.Tensor, torch.Tensor]
               ) -> torch.Tensor:
        """The loss [M] of each of ``sources`` (:meth:`grad`'s, one per minibatch of one size):
        the mean of the source (the hinge's: of ``relu(C - G z)``), each row of their stack
        summed as its own minibatch's sum, divided by the count."""
        _, _, zero, numel = factor
        if self.kind == "hinge":
            c = torch.stack([s[0] for s in sources])
            stacked = (c - torch.stack([s[1] for s in sources])).clamp_min(zero)
        else:
            stacked = torch.stack(sources)
        return stacked.flatten(1).sum(1) / numel


__all__ = ["DiscreteTerm", "FusedDiscreteLoss", "discrete_value_and_grad", "loss_function"]
