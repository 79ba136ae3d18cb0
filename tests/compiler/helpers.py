"""Shared helpers for the compiler tests: shipped intuitions, env observations, policies."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

from shire_dsl.bench.overhead import rollout_observations

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "intuitions").glob("*.intuit"))
NETS = Path(__file__).resolve().parent / "nets"
TEST_NETS = sorted(NETS.glob("*.intuit"))


@functools.cache
def env_observations(env_id: str, n: int = 400, seed: int = 0) -> np.ndarray:
    """Observations from a random policy's rollouts (seeded), as a numpy array: the ones the
    overhead benchmark measures on."""
    return rollout_observations(env_id, n, seed)


def obs_tensor(intuition, n: int = 400, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    x = torch.as_tensor(env_observations(intuition.env_id, n, seed))
    return x.long() if intuition.checked.env.obs_kind == "discrete" else x.to(dtype)


def random_obs(intuition, n: int, seed: int = 0, scale: float = 2.0,
               dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    env = intuition.checked.env
    if env.obs_kind == "discrete":
        return torch.randint(0, env.obs_n, (n,), generator=g)
    return (torch.randn(n, env.obs_n, generator=g, dtype=torch.float64) * scale).to(dtype)


def kernel_values(intuition, obs: torch.Tensor, dtype=torch.float64) -> list:
    """(entry, value) for each entry of the kernel's VALUES (runtime.Value), in evaluation
    order: what its ``values`` computes of a coerced batch."""
    v = intuition.kernel.encode.values(obs, dtype)
    return [(m, v[m.ident]) for m in intuition.kernel.VALUES]


def policy_dist(intuition, n: int, seed: int = 0, dtype=torch.float32, requires_grad=True):
    """(dist, leaf): a random policy output for n samples, as the leaf tensor and the dist."""
    g = torch.Generator().manual_seed(seed)
    k = intuition.ir.n_actions
    out = torch.randn(n, k, generator=g, dtype=torch.float64).to(dtype)
    out.requires_grad_(requires_grad)
    if intuition.ir.is_box_action:
        scale = torch.full_like(out, 0.7)
        return torch.distributions.Normal(out, scale), out
    return torch.distributions.Categorical(logits=out), out


class MLPPolicy(torch.nn.Module):
    """A small real policy: MLP -> Categorical, or MLP -> Normal with a learned log-std."""

    def __init__(self, intuition, hidden: int = 32, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        env = intuition.checked.env
        self.discrete_obs = env.obs_kind == "discrete"
        self.n_obs = env.obs_n
        self.box = intuition.ir.is_box_action
        n_in = env.obs_n
        self.net = torch.nn.Sequential(torch.nn.Linear(n_in, hidden), torch.nn.Tanh(),
                                       torch.nn.Linear(hidden, intuition.ir.n_actions))
        self.log_std = torch.nn.Parameter(torch.zeros(intuition.ir.n_actions))

    def forward(self, obs: torch.Tensor):
        x = (torch.nn.functional.one_hot(obs.long().reshape(-1), self.n_obs).float()
             if self.discrete_obs else obs.float())
        out = self.net(x)
        if self.box:
            return torch.distributions.Normal(out, self.log_std.exp().expand_as(out))
        return torch.distributions.Categorical(logits=out)


def _indicator(ir, k: int, dtype=torch.float64) -> torch.Tensor:
    node = ir.action_nodes[k]
    ind = torch.zeros(ir.n_configs, len(node.states), dtype=dtype)
    for c in range(ir.n_configs):
        ind[c, ir.config_digits(c)[k]] = 1
    return ind


def reference_loss(intuition, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """docs/design.md's loss from q [B, C] and the policy's p [B, C], written the long way:
    the hinge one-vs-rest over every state of every action node (no two-state shortcut,
    no pre-scaled rows), the cross-entropy against q renormalised onto the reachable
    configurations. Differentiable in p."""
    ir = intuition.ir
    loss = intuition.checked.loss
    q = q.to(p.dtype)
    if loss.kind == "hinge":
        weights = dict(loss.weights)
        total = torch.zeros(len(q), dtype=p.dtype)
        for k, node in enumerate(ir.action_nodes):
            ind = _indicator(ir, k, p.dtype)
            qk = q @ ind
            t = qk - (1 - qk) / (ind.shape[1] - 1)  # q_j less the mean of the other states
            z = 2 * (p @ ind) - 1
            per = t.abs() * torch.relu(loss.margin - torch.sign(t) * z)
            total = total + weights.get(node.name, 1.0) * per.mean(-1)
        return total.mean()
    reach = torch.tensor(ir.reachable_configs(), dtype=p.dtype)
    qt = q * reach
    qt = qt / qt.sum(-1, keepdim=True).clamp_min(1e-30)
    return -(qt * torch.log(p.clamp_min(1e-8))).sum(-1).mean()


def loss_of(intuition, obs: torch.Tensor, dist) -> torch.Tensor:
    """The intuition loss of raw observations: rows prepared in the policy's dtype."""
    ref = dist.loc if isinstance(dist, torch.distributions.Normal) else dist.logits
    return intuition.loss(intuition.prepare(obs, ref.dtype), dist)
