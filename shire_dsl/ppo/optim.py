"""Adam and gradient-norm clipping on one flat parameter vector.

``torch.optim.Adam.step`` spends ~100 µs per call in Python bookkeeping (hooks, grouping
tensors by device, step tensors), more than the arithmetic for a 64-64 MLP; PPO calls it
once per minibatch. With every parameter in one flat tensor (see
``ActorCritic.flatten_parameters``) the whole update is seven in-place ops, computed with
torch's own single-tensor Adam formula (``torch.optim.adam._single_tensor_adam``), into
buffers allocated once. The flat parameter and gradient are plain tensors (the modules'
parameters are views of them), so nothing here is recorded by autograd and no
``torch.no_grad()`` is entered per step.
"""

from __future__ import annotations

import math

import torch


class FlatAdam:
    """Adam (Kingma & Ba, with PyTorch's bias-correction form) for one flat parameter."""

    def __init__(self, param: torch.Tensor, grad: torch.Tensor, lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.param, self.grad = param, grad
        self.lr = lr
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.steps = 0
        if param.requires_grad or grad.requires_grad:
            raise ValueError("FlatAdam: the flat parameter and gradient are plain tensors")
        self.exp_avg = torch.zeros_like(param)
        self.exp_avg_sq = torch.zeros_like(param)
        self._denom = torch.empty_like(param)

    def step(self) -> None:
        self.steps += 1
        b1, b2, g = self.beta1, self.beta2, self.grad
        self.exp_avg.lerp_(g, 1.0 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(g, g, value=1.0 - b2)
        step_size = self.lr / (1.0 - b1**self.steps)
        bias_correction2_sqrt = math.sqrt(1.0 - b2**self.steps)
        # (sqrt(v) / bc2) + eps, as torch's formula, written into one buffer
        denom = torch.sqrt(self.exp_avg_sq, out=self._denom).div_(bias_correction2_sqrt)
        self.param.addcdiv_(self.exp_avg, denom.add_(self.eps), value=-step_size)

    def state_dict(self) -> dict:
        return {
            "steps": self.steps, "lr": self.lr, "betas": (self.beta1, self.beta2),
            "eps": self.eps, "exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["exp_avg"].shape != self.param.shape:
            raise ValueError("optimizer state does not match the network's parameters")
        self.steps = int(state["steps"])
        self.lr = float(state["lr"])
        self.beta1, self.beta2 = (float(b) for b in state["betas"])
        self.eps = float(state["eps"])
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])


def clip_grad_norm_(grad: torch.Tensor, max_norm: float) -> float:
    """Scale ``grad`` (a plain tensor, as FlatAdam's) in place to norm <= max_norm
    (``torch.nn.utils.clip_grad_norm_``'s rule: factor ``max_norm / (norm + 1e-6)`` when
    below 1). Returns the norm before."""
    norm = float(torch.linalg.vector_norm(grad))
    scale = max_norm / (norm + 1e-6)
    if scale < 1.0:
        grad.mul_(scale)
    return norm
