"""What a policy hands an auxiliary loss per minibatch: its output, already in the graph.

A small typed value instead of a ``torch.distributions`` object, so that PPO (or the SB3
adapter) builds no distribution per minibatch and the loss needs no ``isinstance`` or
``hasattr`` dispatch: the loss is compiled for one action space and reads the one kind
of output that space has. This module imports only torch, so that ``ppo/`` (which makes
these values) and ``compiler/`` (which reads them) stay independent of each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True, slots=True)
class CategoricalOutput:
    """A Categorical policy over ``Discrete(n)``: ``log_probs [B, n]`` normalised
    (``log_softmax`` of the logits) and ``probs`` their exponentials, both differentiable."""

    log_probs: torch.Tensor
    probs: torch.Tensor

    @staticmethod
    def from_logits(logits: torch.Tensor) -> CategoricalOutput:
        log_probs = torch.log_softmax(logits, -1)
        return CategoricalOutput(log_probs, log_probs.exp())


@dataclass(frozen=True, slots=True)
class GaussianOutput:
    """A diagonal Gaussian policy over ``Box(D)``: ``loc [B, D]`` and ``scale``, the
    standard deviations, ``[D]`` or ``[B, D]``."""

    loc: torch.Tensor
    scale: torch.Tensor


PolicyOutput = CategoricalOutput | GaussianOutput


def from_distribution(dist: torch.distributions.Distribution) -> PolicyOutput:
    """The output of a torch ``Categorical`` or ``Normal`` (``Independent`` unwrapped), for
    callers that hold a distribution (explanations, tests); not for a training loop."""
    while isinstance(dist, torch.distributions.Independent):
        dist = dist.base_dist
    if isinstance(dist, torch.distributions.Categorical):
        return CategoricalOutput.from_logits(dist.logits)
    if isinstance(dist, torch.distributions.Normal):
        return GaussianOutput(dist.loc, dist.scale)
    raise TypeError(f"expected a torch Categorical or Normal distribution, not {type(dist).__name__}")


__all__ = ["CategoricalOutput", "GaussianOutput", "PolicyOutput", "from_distribution"]
