"""Separate actor and critic MLPs (64-64 tanh, orthogonal init) with a categorical or
diagonal-Gaussian head.

``Discrete(n)`` observations are one-hot encoded; the first layer applied to a one-hot
vector is a column of its weight matrix, so it is computed as that lookup
(``F.embedding``), which is exactly ``one_hot(obs) @ W.T`` without building the vector.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Categorical, Distribution, Normal

from shire_dsl.ppo.envs import SpaceInfo

LOG_2PI = math.log(2 * math.pi)


class OneHotLinear(nn.Linear):
    """``nn.Linear`` applied to ``one_hot(index)``; takes int64 indices ``[B]``."""

    def forward(self, index: torch.Tensor) -> torch.Tensor:
        return F.embedding(index, self.weight.t()) + self.bias


def _mlp(space: SpaceInfo, hidden: tuple[int, ...], out_dim: int, out_gain: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = space.obs_dim
    for i, h in enumerate(hidden):
        linear = OneHotLinear(width, h) if (i == 0 and space.discrete_obs) else nn.Linear(width, h)
        layers += [linear, nn.Tanh()]
        width = h
    layers.append(nn.Linear(width, out_dim))
    for module in layers:
        if isinstance(module, nn.Linear):
            gain = out_gain if module is layers[-1] else math.sqrt(2)
            nn.init.orthogonal_(module.weight, gain)
            nn.init.zeros_(module.bias)
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """π(a|s) and V(s) as two networks that share nothing."""

    def __init__(self, space: SpaceInfo, hidden: tuple[int, ...] = (64, 64),
                 log_std_init: float = 0.0) -> None:
        super().__init__()
        self.space = space
        self.actor = _mlp(space, hidden, space.act_dim, out_gain=0.01)
        self.critic = _mlp(space, hidden, 1, out_gain=1.0)
        if not space.discrete_actions:
            # State-independent log standard deviation, one per action dimension.
            self.log_std = nn.Parameter(torch.full((space.act_dim,), float(log_std_init)))
        # A guide's bias on the logits (or the mean) of RAW observations: fixed, not learnt
        # (guide/prior.py); None: the network alone.
        self.prior: Callable[[torch.Tensor], torch.Tensor | None] | None = None

    # -- torch side (updates, evaluation, the public Agent) ---------------------------
    def actor_out(self, obs: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
        """Logits ``[B, n]`` (Discrete) or the Gaussian mean ``[B, D]`` (Box): the network's,
        plus ``bias`` (:meth:`prior_bias` of the raw observations) where given."""
        out = self.actor(obs)
        return out if bias is None else out + bias

    def prior_bias(self, raw_obs: torch.Tensor | np.ndarray) -> torch.Tensor | None:
        """The guide's bias for RAW observations, or None without one."""
        if self.prior is None:
            return None
        return self.prior(torch.as_tensor(np.asarray(raw_obs)))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)

    def distribution(self, out: torch.Tensor) -> Distribution:
        """The torch distribution for an ``actor_out``: what an auxiliary loss receives."""
        if self.space.discrete_actions:
            return Categorical(logits=out, validate_args=False)
        return Normal(out, self.log_std.exp().expand_as(out), validate_args=False)

    def log_prob_entropy(
        self,
        out: torch.Tensor,
        actions: torch.Tensor,
        entropy_grad: bool = True,
        want_probs: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """log π(a|s) ``[B]``, the entropy ``[B]``, and for ``Discrete`` actions the
        normalised log-probabilities of every action ``[B, n]`` and, if asked (or needed
        for the entropy), their exponentials π(·|s) in the graph (both None for ``Box``).

        Written out rather than through Distribution methods, which cost more than the
        arithmetic at these batch sizes (tests/ppo/test_runs.py checks it against torch's
        ``Categorical`` and ``Normal``); an auxiliary loss takes the log-probabilities and
        probabilities as a ``CategoricalOutput``, so it adds no second softmax.
        ``entropy_grad=False`` computes the entropy outside the graph (for logging).
        """
        if self.space.discrete_actions:
            logp = torch.log_softmax(out, dim=-1)
            log_prob = logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
            probs = logp.exp() if (entropy_grad or want_probs) else None
            if entropy_grad:
                entropy = -(probs * logp).sum(-1)
            else:
                with torch.no_grad():
                    lp = logp.detach()
                    p = lp.exp() if probs is None else probs.detach()
                    entropy = -(p * lp).sum(-1)
            return log_prob, entropy, logp, probs
        log_std = self.log_std
        z = (actions - out) * torch.exp(-log_std)
        log_prob = (-0.5 * z.square() - log_std - 0.5 * LOG_2PI).sum(-1)
        entropy = (0.5 + 0.5 * LOG_2PI + log_std).sum().expand(out.shape[0])
        if not entropy_grad:
            entropy = entropy.detach()
        return log_prob, entropy, None, None

    def greedy(self, out: torch.Tensor) -> torch.Tensor:
        """The most likely action (argmax, or the mean clipped to the action bounds)."""
        if self.space.discrete_actions:
            return out.argmax(-1)
        low = torch.as_tensor(self.space.act_low)
        high = torch.as_tensor(self.space.act_high)
        return torch.clamp(out, low, high)

    def flatten_parameters(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Move every parameter (and its gradient) into one contiguous buffer.

        The modules keep their parameters, now views into one flat tensor, and autograd
        accumulates into views of one flat gradient (in place, as it does whenever a
        ``.grad`` exists). The optimiser and gradient clipping then work on one tensor
        each instead of one per layer. Returns ``(flat_param, flat_grad)``.
        """
        params = list(self.parameters())
        total = sum(p.numel() for p in params)
        flat = torch.empty(total)
        grad = torch.zeros(total)
        offset = 0
        for p in params:
            n = p.numel()
            flat[offset : offset + n].copy_(p.detach().reshape(-1))
            p.data = flat[offset : offset + n].view_as(p)
            p.grad = grad[offset : offset + n].view_as(p)
            offset += n
        return flat, grad

    # -- numpy side (rollouts) ---------------------------------------------------------
    def numpy_actor(self) -> NumpyActor:
        """The actor as numpy arrays, for stepping environments (see NumpyActor)."""
        return NumpyActor(self)


class NumpyActor:
    """The current actor evaluated with numpy, for collecting a rollout.

    The policy does not change during a rollout, and at the batch sizes of env stepping
    (1-16 rows) torch's per-op dispatch costs several times the arithmetic; numpy on the
    same float32 weights is ~2-3x cheaper per step (measured again at 8 rows, the Zoo's
    CartPole: a sampled action in 14 us, torch's forward alone 26 us). Rollout log-probabilities
    and values are recomputed afterwards in one batched torch pass, so the update sees torch
    numbers only. Each step's temporaries are written in place: the same operations, fewer
    allocations.
    """

    def __init__(self, policy: ActorCritic) -> None:
        space = policy.space
        linears = [m for m in policy.actor if isinstance(m, nn.Linear)]
        with torch.no_grad():
            # Transposed copies: [in, out] row-major makes ``x @ W`` a plain GEMM.
            self.weights = [m.weight.t().contiguous().numpy() for m in linears]
            self.biases = [m.bias.detach().clone().numpy() for m in linears]
            self.std = (
                None if space.discrete_actions else policy.log_std.exp().detach().clone().numpy()
            )
        self.discrete_obs = space.discrete_obs
        self.discrete_actions = space.discrete_actions
        self.low, self.high = space.act_low, space.act_high
        self.prior = policy.prior

    def out(self, obs: np.ndarray, raw: np.ndarray | None = None) -> np.ndarray:
        """The actor's output for (normalised) ``obs``, plus the guide's bias of the RAW
        observations ``raw`` where the policy has one."""
        ws, bs = self.weights, self.biases
        first = ws[0][obs] if self.discrete_obs else obs @ ws[0]  # one-hot: a row lookup
        h = np.tanh(np.add(first, bs[0], out=first), out=first)
        for w, b in zip(ws[1:-1], bs[1:-1], strict=True):
            h = h @ w
            np.tanh(np.add(h, b, out=h), out=h)
        out = h @ ws[-1]
        out += bs[-1]
        if self.prior is not None:
            bias = self.prior(torch.as_tensor(np.asarray(obs if raw is None else raw)))
            if bias is not None:
                out = out + bias.numpy()
        return out

    def sample(self, obs: np.ndarray, rng: np.random.Generator,
               raw: np.ndarray | None = None) -> np.ndarray:
        """A sampled action per row: int64 ``[N]``, or unclipped float32 ``[N, D]``."""
        out = self.out(obs, raw)
        if self.discrete_actions:
            # Gumbel-max: argmax(logits + Gumbel noise) is an exact categorical sample:
            # out - log(-log(u + 1e-20) + 1e-20), written in place into u
            u = rng.random(out.shape, dtype=np.float32)
            np.log(np.add(u, 1e-20, out=u), out=u)
            np.log(np.subtract(1e-20, u, out=u), out=u)
            return np.argmax(np.subtract(out, u, out=u), axis=1)
        noise = rng.standard_normal(out.shape, dtype=np.float32)
        return out + self.std * noise

    def greedy(self, obs: np.ndarray, raw: np.ndarray | None = None) -> np.ndarray:
        out = self.out(obs, raw)
        if self.discrete_actions:
            return np.argmax(out, axis=1)
        return np.clip(out, self.low, self.high)
