"""The actor's and critic's MLPs forward and backward in closed form: a minibatch step without
autograd.

With the Categorical head in closed form (:mod:`shire_dsl.ppo.head`), what autograd still
does in an update step is the two 64-64 tanh MLPs' backward: some dozen nodes, each a few
microseconds of engine bookkeeping around a small matrix product. Here the forward keeps each
layer's input and output, and the backward runs the operations autograd's nodes run
(``AddmmBackward0``: ``grad.t() @ input`` for the weight, ``grad.sum(0)`` for the bias,
``grad @ weight`` for the input; ``TanhBackward0``: ``tanh_backward(grad, output)``), copying
each parameter's gradient into its view of the flat gradient. The result is
autograd's to the last bit (tests/ppo/test_head.py trains both ways and compares the
weights and the metrics), for the networks :func:`shire_dsl.ppo.policy._mlp` builds:
``Linear, Tanh, ..., Linear``, the first layer a :class:`~shire_dsl.ppo.policy.OneHotLinear`
on Discrete observations (a lookup; its weight's gradient is ``EmbeddingBackward0``'s
``embedding_dense_backward``, transposed back). Gaussian heads keep autograd.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from shire_dsl.ppo.policy import OneHotLinear

_tanh_backward = torch.ops.aten.tanh_backward
_embedding_backward = torch.ops.aten.embedding_dense_backward


def closed_form_layers(net: nn.Sequential) -> list[nn.Linear] | None:
    """The Linear layers of a ``Linear, Tanh, ..., Linear`` network (exactly those types,
    the first one possibly :class:`OneHotLinear`; any other subclass may compute something
    else), else None."""
    mods = list(net)
    if len(mods) % 2 == 0:
        return None
    linears = mods[0::2]
    if not all(m.bias is not None and (type(m) is nn.Linear or (i == 0 and type(m) is OneHotLinear))
               for i, m in enumerate(linears)) or type(linears[-1]) is not nn.Linear:
        return None
    if not all(type(m) is nn.Tanh for m in mods[1::2]):
        return None
    return linears  # type: ignore[return-value]


class ClosedFormNet:
    """:func:`forward` and :func:`backward` of one network, its parameters and their
    gradients' views looked up once (a module attribute costs a dictionary walk, and a step
    reads some thirty of them). The parameters must stay the same tensors: the flat buffer's
    views, which ``load_state_dict`` copies into."""

    def __init__(self, layers: list[nn.Linear]) -> None:
        self.layers = layers
        # (the layer's forward, weight, weight grad, bias grad, one-hot input width or 0)
        self.params = [(_forward_of(m), m.weight, m.weight.grad, m.bias.grad,
                        m.in_features if type(m) is OneHotLinear else 0) for m in layers]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """:func:`forward`'s output and activations (the same operations)."""
        acts = [x]
        params = self.params
        for i in range(len(params) - 1):
            x = torch.tanh(params[i][0](x))
            acts.append(x)
        return params[-1][0](x), acts

    def backward(self, acts: list[torch.Tensor], grad: torch.Tensor) -> None:
        """:func:`backward` (the same operations)."""
        params = self.params
        for i in range(len(params) - 1, -1, -1):
            _, weight, w_grad, b_grad, one_hot = params[i]
            inp = acts[i]
            if one_hot:
                w_grad.copy_(_embedding_backward(grad, inp, one_hot, -1, False).t())
            else:
                w_grad.copy_(grad.t().mm(inp))
            b_grad.copy_(grad.sum(0))
            if i:
                grad = _tanh_backward(grad.mm(weight), inp)


def _forward_of(layer: nn.Linear):
    """The layer's own forward: ``F.linear`` on its parameters for an ``nn.Linear`` (what
    ``Linear.forward`` calls), the module's method otherwise (the one-hot lookup)."""
    if type(layer) is nn.Linear:
        weight, bias = layer.weight, layer.bias
        return lambda x: F.linear(x, weight, bias)
    return layer.forward


def forward(layers: list[nn.Linear], x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The network's output (the operations ``nn.Sequential`` runs) and each hidden layer's
    tanh output, for :func:`backward`; ``acts[0]`` is the input. Call both under
    ``torch.no_grad()`` (the caller enters it once per step: a decorator here would cost a
    context per call, which at these sizes is measurable)."""
    acts = [x]
    for layer in layers[:-1]:
        # each layer's own forward (F.linear, or the one-hot lookup), without the module
        # call's hook machinery
        x = torch.tanh(layer.forward(x))
        acts.append(x)
    return layers[-1].forward(x), acts


def backward(layers: list[nn.Linear], acts: list[torch.Tensor], grad: torch.Tensor) -> None:
    """Write d loss / d each parameter into its ``.grad`` (overwritten, not accumulated),
    given ``grad`` = d loss / d the network's output."""
    for i in range(len(layers) - 1, -1, -1):
        layer, inp = layers[i], acts[i]
        # computed, then copied: a product written with out= into the flat gradient's view
        # takes another BLAS path where the view is not aligned, and differs in the last bit
        if type(layer) is OneHotLinear:  # inp: int64 indices; the lookup's weight is W.t()
            layer.weight.grad.copy_(_embedding_backward(grad, inp, layer.in_features, -1, False).t())
        else:
            layer.weight.grad.copy_(grad.t().mm(inp))
        layer.bias.grad.copy_(grad.sum(0))
        if i:
            grad = _tanh_backward(grad.mm(layer.weight), inp)


__all__ = ["ClosedFormNet", "backward", "closed_form_layers", "forward"]
