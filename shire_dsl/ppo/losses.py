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
from shire_dsl.ppo.head import (
    DiscreteHead,
    GradTerm,
    HeadInputs,
    HeadScalars,
    HeadTerms,
    IntuitionTerm,
    head_grad,
    head_scalars,
    reduce_terms,
)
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
    rows: torch.Tensor | tuple[torch.Tensor, ...] | None  # a tuple: the term's prepared rows
    bias: torch.Tensor | None = None


def minibatches(batch: dict[str, torch.Tensor], rows: torch.Tensor | tuple[torch.Tensor, ...] | None,
                c: PPOConfig, rng: np.random.Generator) -> Iterator[Minibatch]:
    """``n_epochs`` passes over the batch in ``batch_size`` minibatches, each epoch in a new
    order drawn from ``rng``; the advantages normalised per minibatch (``norm_adv``).
    ``rows``: the intuition's, one tensor or several (each sliced alike)."""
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
    keys = ("obs", "actions", "logprobs", "returns") + (
        ("values",) if value_clip else ()) + (("bias",) if "bias" in batch else ())
    size = c.batch_size
    for _epoch in range(c.n_epochs):
        perm = torch.from_numpy(rng.permutation(B))
        # one gather per tensor and epoch; the minibatches are then its views (one split)
        s = {k: batch[k].index_select(0, perm).split(size) for k in keys}
        adv = b_adv.index_select(0, perm)
        if B % size == 0 and c.norm_adv and size > 1:
            # every minibatch's normalisation as one op on [B / size, size]: each row's mean
            # and std are the slice's own, to the bit (tests/ppo/test_losses.py)
            a = adv.view(-1, size)
            neg = (-((a - a.mean(1, keepdim=True)) / (a.std(1, keepdim=True) + 1e-8))).unbind(0)
        else:
            neg = [neg_normalized(x) for x in adv.split(size)]
        s_rows = None if rows is None else (
            rows.index_select(0, perm).split(size) if isinstance(rows, torch.Tensor)
            else list(zip(*(r.index_select(0, perm).split(size) for r in rows), strict=True)))
        for i in range(len(neg)):
            yield Minibatch(s["obs"][i], s["actions"][i], s["logprobs"][i], neg[i],
                            s["returns"][i], s["values"][i] if value_clip else None,
                            None if s_rows is None else s_rows[i],
                            s["bias"][i] if "bias" in s else None)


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


def intuition_term(aux: Any) -> IntuitionTerm | None:
    """The intuition's term in the closed-form head: its ``head_term()`` (the compiled
    intuition's, prepared once per run), else its ``loss_grad`` as one, else None (the
    autograd path)."""
    if hasattr(aux, "head_term"):
        return aux.head_term()
    return GradTerm(aux.loss_grad) if hasattr(aux, "loss_grad") else None


class MinibatchLoss:
    """The loss of one minibatch and its gradient for ``policy`` (whose flat gradient is
    ``flat_grad``); ``aux``: the intuition loss (``loss``, and ``head_term`` or ``loss_grad``
    for the closed form), or None.

    What a minibatch shares with the others of its update is computed once: the
    coefficients per sample (:class:`~shire_dsl.ppo.head.HeadScalars`, per minibatch size),
    the intuition term's rows with what does not read the policy (:meth:`prepare_rows`,
    once per update), and, for a minibatch stepped on again (the Zoo's one minibatch per
    epoch), its whole :class:`~shire_dsl.ppo.head.HeadInputs`.
    """

    def __init__(self, config: PPOConfig, policy: ActorCritic, flat_grad: torch.Tensor,
                 discrete_actions: bool, aux: Any | None = None) -> None:
        self.config, self.policy, self.flat_grad = config, policy, flat_grad
        self.discrete_actions = discrete_actions
        self.aux = aux
        self.term = intuition_term(aux) if aux is not None and discrete_actions else None
        self.fused = config.fused_update and discrete_actions  # the head is Categorical's
        # ... and the networks' backward too (tanh MLPs): no autograd in a step
        self.layers = closed_form_layers(policy) if self.fused else None
        # the update's coefficients (held, so that the key is not a freed tensor's id), and
        # their per-sample forms by minibatch size
        self._coefs: tuple[torch.Tensor, float, bool] | None = None
        self._scalars: dict[tuple[int, bool], HeadScalars] = {}
        self._last: tuple[Minibatch, HeadInputs] | None = None
        self._prepared_n: int | None = None  # the minibatch size the update's rows are prepared for

    @property
    def layers(self) -> tuple[list[nn.Linear], list[nn.Linear]] | None:
        """The actor's and critic's layers where the step runs without autograd, else None;
        set it to None to send the networks' backward through autograd."""
        return None if self._nets is None else (self._nets[0].layers, self._nets[1].layers)

    @layers.setter
    def layers(self, layers: tuple[list[nn.Linear], list[nn.Linear]] | None) -> None:
        self._nets = None if layers is None else tuple(backprop.ClosedFormNet(n) for n in layers)

    @property
    def nets(self) -> tuple[backprop.ClosedFormNet, backprop.ClosedFormNet] | None:
        """The actor's and critic's :class:`~shire_dsl.ppo.backprop.ClosedFormNet`, or None."""
        return self._nets

    def gradient(self, mb: Minibatch, clip: float, coefs: torch.Tensor, entropy_grad: bool
                 ) -> tuple[torch.Tensor | HeadTerms, torch.Tensor] | None:
        """Write d (terms @ coefs) / d θ into the flat gradient; the loss terms (as
        :meth:`terms` reads them) and the log-ratios (None: the minibatch passes target KL,
        and nothing is written)."""
        # an auxiliary loss without a closed-form gradient takes the autograd path
        fused = self.fused and (mb.rows is None or self.term is not None)
        if fused and self._nets is not None:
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
                    ) -> tuple[HeadTerms, torch.Tensor] | None:
        """:meth:`gradient` without autograd: the networks' forward keeps what their
        backward needs, the head gives the gradient at the logits and the value, and
        :func:`~shire_dsl.ppo.backprop.backward` writes every parameter's gradient (all of
        them: no zeroing). Autograd's numbers to the last bit."""
        actor, critic = self._nets
        inputs = self.head_inputs(mb, clip, coefs, entropy_grad)
        # inference mode: no autograd bookkeeping at all (a few per cent of a small op); what
        # it makes is read only by plain operations (the metrics), and the gradient is
        # copied into the flat gradient, an ordinary tensor
        with torch.inference_mode():
            out, actor_acts = actor.forward(mb.obs)
            if mb.bias is not None:  # a constant on the logits: the same gradient at them
                out = out + mb.bias
            value, critic_acts = critic.forward(mb.obs)
            parts, logratio, d_logits, d_value = head_grad(out, value.squeeze(-1), inputs)
            if stop_at_kl(logratio, self.config.target_kl):
                return None
            actor.backward(actor_acts, d_logits)
            critic.backward(critic_acts, d_value.unsqueeze(-1))
        return parts, logratio

    @staticmethod
    def terms(losses: list[torch.Tensor | HeadTerms]) -> torch.Tensor:
        """The loss terms ``[pg, V, H(, I)]`` of an update's minibatches as columns [K, M]
        (the closed form's means taken here, on their stack)."""
        if isinstance(losses[0], HeadTerms):
            with torch.no_grad():
                return reduce_terms(losses)
        return torch.stack(losses, dim=1)

    def _begin(self, coefs: torch.Tensor, clip: float, entropy_grad: bool) -> bool:
        """Start a new update's caches if these are not its coefficients; whether it did."""
        key = self._coefs
        if key is not None and key[0] is coefs and key[1] == clip and key[2] == entropy_grad:
            return False
        self._coefs, self._scalars, self._last = (coefs, clip, entropy_grad), {}, None
        self._prepared_n = None
        return True

    def _head_scalars(self, n: int, intuition: bool) -> HeadScalars:
        scalars = self._scalars.get((n, intuition))
        if scalars is None:
            coefs, clip, entropy_grad = self._coefs
            scalars = self._scalars[n, intuition] = head_scalars(
                coefs, n, entropy_grad, self.term if intuition else None, clip,
                self.config.value_clip)
        return scalars

    def prepare_rows(self, rows: torch.Tensor, coefs: torch.Tensor, clip: float,
                     entropy_grad: bool) -> torch.Tensor:
        """Once per update, before its minibatches: the rollout's intuition rows as this
        update's head reads them (the term's ``prepare`` for ``batch_size`` minibatches,
        where the head runs in closed form and the term prepares something), else
        ``rows``."""
        self._begin(coefs, clip, entropy_grad)
        prepare = getattr(self.term, "prepare", None)
        if not self.fused or prepare is None:
            return rows
        n = min(self.config.batch_size, rows.shape[0])
        with torch.no_grad():
            prepared = prepare(rows, self._head_scalars(n, True).intuition)
        if prepared is None:
            return rows
        self._prepared_n = n
        return prepared

    def head_inputs(self, mb: Minibatch, clip: float, coefs: torch.Tensor,
                    entropy_grad: bool) -> HeadInputs:
        """What the head reads of ``mb`` besides the policy's output; the same object again
        for the minibatch of the previous call under the same coefficients."""
        if not self._begin(coefs, clip, entropy_grad) and self._last is not None \
                and self._last[0] is mb:
            return self._last[1]
        n = mb.actions.shape[0]
        intuition = mb.rows is not None
        with torch.no_grad():
            scalars = self._head_scalars(n, intuition)
            c = self.config
            inputs = HeadInputs(mb.actions, mb.old_logp, mb.neg_adv, mb.returns, mb.old_values,
                                c.value_clip, clip, coefs, entropy_grad, mb.rows,
                                self.term if intuition else None, not c.intuition_detach,
                                scalars, mb.neg_adv * scalars.pg,
                                rows_prepared=intuition and n == self._prepared_n)
        self._last = (mb, inputs)
        return inputs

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
