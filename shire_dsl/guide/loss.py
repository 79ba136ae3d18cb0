"""The intuition loss, written once for every intuition: rows, losses, agreement, lookups.

A generated kernel says what one intuition says (its values, abstract states and the
evidence they combine into); everything here is the same for every intuition and works on
the kernel's evidence and the exact table q(c | e):

- ``prepare(raw_obs) -> rows``, once per rollout: per sample, every constant of the loss
  (computed from q, which depends on the observations alone) followed by the agreement's
  targets, as one float tensor ``[N, loss_columns + agreement_columns]``;
- ``loss(rows, output)``, per minibatch: a few tensor ops on ``rows[idx]`` and the current
  policy's output (:mod:`shire_dsl.guide.policy_output`), differentiable in the policy;
- ``agreement(rows, output)``, once per update: how often the policy's most likely action
  is one the intuition prefers, over the rows where the intuition is confident.

The loss columns are pre-scaled so that one mean over ``[B, loss_columns]`` is the loss
(a minibatch slices and divides nothing), and every loss is linear in its rows, so a
per-sample weight (trust) multiplies a sample's loss columns once per rollout.

Loss forms (``LossSpec.row_kind``), with hinge columns j (one for a two-state node, one per
state, weight w / S, for a node with S > 2 states), the target's lean t_j = (S q_j - 1) / (S - 1)
(state j's q less the mean of the node's other states: 2 q_j - 1 for S = 2, and 0 where the
node is uniform, so that a row with no opinion pulls on nothing for every S) and the
policy's score z_j = 2 p_j - 1:

- ``affine``: hinge on Discrete actions with MARGIN >= 1 >= |z|: no term clips, so the loss
  is affine in pi: mean_b sum_a H[b, a] pi(a | s_b), H = sum_j w_j (MARGIN |t_j| - t_j s_aj),
  s_aj = 2 [a -> j] - 1;
- ``hinge``: C_j = MARGIN w_j |t_j| and g_j = w_j t_j: mean_b sum_j max(0, C_j - g_j z_j);
- ``ce_actions``: cross-entropy where each reachable configuration is one action's:
  -mean_b sum_a q~(c(a)) log max(pi(a), LOG_FLOOR);
- ``ce_configs``: -mean_b sum_c q~(c) log max(p(c), LOG_FLOOR), q~ being q restricted to the
  reachable configurations and renormalised.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from shire_dsl.guide import preference
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput, PolicyOutput
from shire_dsl.guide.preference import CONFIDENCE_MARGIN
from shire_dsl.lang import radix

# log(p) is taken of p clamped to at least this (cross-entropy loss).
LOG_FLOOR = 1e-8
_LOG_LOG_FLOOR = math.log(LOG_FLOOR)
# A hinge column's lean |t| at or below this many epsilons of the rows' dtype is rounding,
# not opinion (a uniform row summed over configurations or soft memberships is a few off).
LEAN_ULPS = 64


_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class LossSpec:
    """What the loss needs to know about one intuition (no torch, no source text)."""

    env_id: str
    discrete_actions: bool
    n_actions: int  # Discrete: actions; Box: dimensions
    node_sizes: tuple[int, ...]  # states per action node, configuration order
    action_configs: tuple[int, ...]  # Discrete: env action -> configuration
    box_dims: tuple[int, ...]  # Box: action node -> the dimension whose sign it is
    kind: str  # "hinge" | "cross_entropy"
    margin: float
    node_weights: tuple[float, ...]  # per action node

    @property
    def n_configs(self) -> int:
        return math.prod(self.node_sizes)

    @property
    def columns(self) -> tuple[tuple[int, int, float, int], ...]:
        """Hinge columns (action node, state, weight, the node's states): one for a
        two-state node, whose one-vs-rest terms are equal (the paper's binary hinge), else
        one per state."""
        out = []
        for k, (size, w) in enumerate(zip(self.node_sizes, self.node_weights, strict=True)):
            if size == 2:
                out.append((k, 1, w, 2))
            else:
                out.extend((k, j, w / size, size) for j in range(size))
        return tuple(out)

    @property
    def row_kind(self) -> str:
        if self.kind == "hinge":
            return "affine" if self.discrete_actions and self.margin >= 1.0 else "hinge"
        if self.discrete_actions and len(set(self.action_configs)) == len(self.action_configs):
            return "ce_actions"
        return "ce_configs"  # log p(c) is not one action's log pi

    @property
    def loss_columns(self) -> int:
        kind = self.row_kind
        if kind == "hinge":
            return 2 * len(self.columns)
        if kind == "ce_configs":
            return self.n_configs
        return self.n_actions

    @property
    def agreement_columns(self) -> int:
        return self.n_actions if self.discrete_actions else len(self.node_sizes)


class LossConstants:
    """The constant tensors of one intuition's loss on one device and dtype."""

    def __init__(self, spec: LossSpec, table: torch.Tensor, device: torch.device,
                 dtype: torch.dtype):
        f: dict[str, Any] = {"device": device, "dtype": dtype}
        self.spec = spec
        self.table = table.to(**f)
        digits = torch.as_tensor(radix.digit_table(spec.node_sizes), device=device)  # [C, K]
        cols = spec.columns
        node = torch.tensor([c[0] for c in cols], device=device, dtype=torch.long)
        state = torch.tensor([c[1] for c in cols], device=device, dtype=torch.long)
        self.q_cols = (digits[:, node] == state).to(dtype)  # [N_CONFIGS, J]
        self.col_weight = torch.tensor([c[2] for c in cols], **f)
        # t = q_j S / (S - 1) - 1 / (S - 1): for S = 2 the ops of 2 q - 1, bit for bit.
        sizes = [c[3] for c in cols]
        self.lean_scale = torch.tensor([s / (s - 1) for s in sizes], **f)
        self.lean_shift = torch.tensor([1 / (s - 1) for s in sizes], **f)
        self.lean_tol = LEAN_ULPS * torch.finfo(dtype).eps
        if spec.discrete_actions:
            self.config_to_action = preference.action_matrix(spec.action_configs, spec.n_configs, **f)
            self.action_to_config = self.config_to_action.T.contiguous()
            self.score_cols = 2 * (self.action_to_config @ self.q_cols) - 1  # [N_ACTIONS, J]
            self.reachable = self.action_to_config.amax(0)
        else:
            self.box_dims = torch.tensor(spec.box_dims, device=device, dtype=torch.long)
            self.reachable = torch.ones(spec.n_configs, **f)
        self.row_table = self.rows(self.table)  # per evidence row, for hard evidence

    def renormalise(self, q: torch.Tensor) -> torch.Tensor:
        """q on the configurations some env action reaches, summing to 1 (all zeros, no
        pull, for a row with no reachable mass)."""
        q = q * self.reachable
        return q / q.sum(-1, keepdim=True).clamp_min(1e-30)

    def loss_rows(self, q: torch.Tensor) -> torch.Tensor:
        """The loss columns [B, loss_columns] for q [B, N_CONFIGS] (see the module doc)."""
        kind = self.spec.row_kind
        n = self.spec.loss_columns
        if kind in ("affine", "hinge"):
            t = self.lean(q)  # [B, J]
            if kind == "affine":
                c = self.spec.margin * (t.abs() * self.col_weight).sum(-1, keepdim=True)
                return (c - (t * self.col_weight) @ self.score_cols.T) * n
            c, g = self.spec.margin * t.abs() * self.col_weight, t * self.col_weight
            return torch.cat([c, g], -1) * (n // 2)  # the mean is over [B, J]
        if kind == "ce_actions":
            return (self.renormalise(q) @ self.config_to_action) * -n
        return self.renormalise(q) * -n

    def lean(self, q: torch.Tensor) -> torch.Tensor:
        """t [B, J], the target's lean per hinge column (see the module doc). A state within
        LEAN_ULPS rounding errors of uniform leans neither way: 1/S is inexact in floats, and a
        node's marginal sums many configurations, so a uniform row's t is a few ulps off."""
        t = (q @ self.q_cols) * self.lean_scale - self.lean_shift
        return torch.where(t.abs() <= self.lean_tol, 0.0, t)

    def agreement_rows(self, q: torch.Tensor) -> torch.Tensor:
        """The agreement's targets for q [B, N_CONFIGS].

        Discrete: per env action, 1 where the intuition prefers it (the argmax of its
        action-level distribution, ties included), else 0. Box: per action node, the sign
        of t its dimension should take. NaN on the rows where the intuition is not
        confident (Discrete: the top action holds at most 1/n + CONFIDENCE_MARGIN (1 - 1/n);
        Box: some node is undecided, |t| <= 1e-6), which the agreement skips."""
        if not self.spec.discrete_actions:
            s = preference.signs(preference.leaning(q, self.q_cols))
            return torch.where((s != 0).all(-1, keepdim=True), s, math.nan)
        qa = preference.action_probs(q, self.config_to_action)
        confident = preference.confident(qa).unsqueeze(-1)
        return torch.where(confident, preference.top(qa).to(q.dtype), math.nan)

    def rows(self, q: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.loss_rows(q), self.agreement_rows(q)], -1)

    def policy_probs(self, output: PolicyOutput) -> torch.Tensor:
        """p [B, N_CONFIGS] induced by the policy (differentiable)."""
        if isinstance(output, CategoricalOutput):
            return output.probs @ self.action_to_config
        return _configurations(self.positive(output.loc, output.scale))

    def positive(self, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """P(dimension > 0) = Phi(mu / sigma) per action node, [B, K]."""
        loc, scale = self.node_dims(loc, scale)
        return 0.5 * torch.erfc(-loc / (scale * _SQRT2))

    def node_dims(self, loc: torch.Tensor, scale: torch.Tensor):
        """loc and scale on the action nodes' dimensions (scale [D] or [B, D])."""
        dims = self.spec.box_dims
        if dims == tuple(range(self.spec.n_actions)):
            return loc, scale
        return loc[..., self.box_dims], scale[..., self.box_dims]


def _configurations(up: torch.Tensor) -> torch.Tensor:
    """p [B, N_CONFIGS] from P(dimension > 0) per action node: the product over nodes."""
    p = torch.stack([1 - up[:, 0], up[:, 0]], -1)
    for k in range(1, up.shape[1]):
        p = (p.unsqueeze(-1) * torch.stack([1 - up[:, k], up[:, k]], -1).unsqueeze(-2)).flatten(1)
    return p


LossFn = Callable[[torch.Tensor, Any], torch.Tensor]
Constants = Callable[[torch.device, torch.dtype], LossConstants]


def autograd_loss_function(spec: LossSpec,
                           constants: Callable[[torch.device, torch.dtype], LossConstants]
                           ) -> LossFn:
    """The per-minibatch loss (rows, output) -> scalar for ``spec``'s form, unchecked, as
    plain differentiable tensor ops: the reference the fused Discrete losses are tested
    against, and the Box losses themselves."""
    kind, n = spec.row_kind, spec.loss_columns
    if spec.discrete_actions:
        if kind == "affine":
            def affine(rows, out):
                return (rows[:, :n] * out.probs).mean()
            return affine
        if kind == "hinge":
            j = n // 2

            def hinge(rows, out):
                z = out.probs @ constants(rows.device, out.probs.dtype).score_cols
                return torch.relu(rows[:, :j] - rows[:, j:n] * z).mean()
            return hinge
        if kind == "ce_actions":
            def ce_actions(rows, out):  # log max(p, LOG_FLOOR) = max(log p, log LOG_FLOOR)
                return (rows[:, :n] * out.log_probs.clamp_min(_LOG_LOG_FLOOR)).mean()
            return ce_actions

        def ce_configs(rows, out):
            p = out.probs @ constants(rows.device, out.probs.dtype).action_to_config
            return (rows[:, :n] * torch.log(p.clamp_min(LOG_FLOOR))).mean()
        return ce_configs
    if kind == "hinge":
        j, clips = n // 2, spec.margin < 1.0
        identity = spec.box_dims == tuple(range(spec.n_actions))

        def box_hinge(rows, out):
            loc, scale = out.loc, out.scale
            if not identity:
                dims = constants(rows.device, loc.dtype).box_dims
                loc, scale = loc[..., dims], scale[..., dims]
            h = rows[:, :j] - rows[:, j:n] * torch.erf(loc / (scale * _SQRT2))
            return torch.relu(h).mean() if clips else h.mean()  # MARGIN >= 1 >= |z|: no clip
        return box_hinge

    def box_cross_entropy(rows, out):
        k = constants(rows.device, out.loc.dtype)
        p = _configurations(k.positive(out.loc, out.scale))
        return (rows[:, :n] * torch.log(p.clamp_min(LOG_FLOOR))).mean()
    return box_cross_entropy


def agreement(spec: LossSpec, rows: torch.Tensor, output: PolicyOutput,
              constants: LossConstants) -> torch.Tensor:
    """The share of confident rows where the policy's most likely action is one the
    intuition prefers; nan if no row is confident (a 0-dim CPU tensor)."""
    targets = rows[:, spec.loss_columns:]
    with torch.no_grad():
        if spec.discrete_actions:
            chosen = targets.gather(-1, output.probs.argmax(-1, keepdim=True))
            return chosen.nanmean().cpu()
        loc = output.loc
        if spec.box_dims != tuple(range(spec.n_actions)):
            loc = loc[..., constants.box_dims]
        agree = (torch.sign(loc) == targets).all(-1)
        return agree[~targets.isnan().any(-1)].float().mean().cpu()


def output_type(spec: LossSpec) -> type:
    return CategoricalOutput if spec.discrete_actions else GaussianOutput


__all__ = ["CONFIDENCE_MARGIN", "LOG_FLOOR", "Constants", "LossConstants", "LossFn", "LossSpec",
           "agreement", "autograd_loss_function", "output_type"]
