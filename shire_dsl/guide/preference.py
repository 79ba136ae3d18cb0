"""What an intuition prefers: the one rule that trust, the agreement, ``preferred_action``,
``shire inspect --obs`` and ``shire explain`` all read.

Everything starts from q [..., n_configs], the intuitive distribution over action-node
configurations (a table row, or a soft sample's mixture of rows).

Discrete actions: the *action-level* distribution q_A(a) is q on each env action's
configuration, renormalised over the env actions (uniform where they hold no mass). Then

- ``favoured``: the actions above uniform, q_A(a) > 1/n. These are what the hinge pushes up,
  and the set whose choice trust credits or blames (``Preference``);
- ``top``: the most likely actions, ties included (the agreement's targets); ``first_top``,
  the first of them (``preferred_action``);
- ``confident``: the top action holds more than 1/n + CONFIDENCE_MARGIN (1 - 1/n); only
  there is the agreement counted.

Box actions: each action node (two states, the second positive) gives the sign of one
dimension. ``leaning`` is t = 2 P(positive) - 1 per node, and ``signs`` is +1/-1 where
|t| > SIGN_TOL, else 0 (undecided; a free dimension is always 0).

Per evidence row, ``of_intuition`` gives what the intuition prefers there (``Preference``), and
``follows`` whether a sampled action follows it and how likely the policy was to follow it:
the test that trust and ``shire explain --suggest`` both judge by.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import torch
from scipy.special import ndtr

from shire_dsl.guide.arrays import as_numpy
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput, PolicyOutput
from shire_dsl.lang import radix

# The agreement counts a Discrete row only where the intuition leans clearly: its top action
# holds more than 1/n + CONFIDENCE_MARGIN * (1 - 1/n) of the action-level distribution.
CONFIDENCE_MARGIN = 0.1
SIGN_TOL = 1e-6  # |t| at or below this: a Box node leans neither way
FAVOUR_TOL = 1e-9  # q_A(a) must exceed 1/n by more than this to count as favoured
TIE_TOL = 1e-6  # actions within this of the top one are tied with it


def action_matrix(action_configs: Sequence[int], n_configs: int,
                  dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
                  ) -> torch.Tensor:
    """M [n_configs, n_actions]: M[c, a] = 1 where env action a is configuration c, so
    that ``q @ M`` is q on each env action."""
    m = torch.zeros(n_configs, len(action_configs), dtype=dtype, device=device)
    m[torch.tensor(list(action_configs), device=device),
      torch.arange(len(action_configs), device=device)] = 1
    return m


def positive_bits(config_sizes: Sequence[int], dtype: torch.dtype = torch.float64
                  ) -> torch.Tensor:
    """B [n_configs, K]: 1 where configuration c puts action node k in its second state."""
    return torch.as_tensor(radix.digit_table(config_sizes) == 1, dtype=dtype)


def action_probs(q: torch.Tensor, to_action: torch.Tensor) -> torch.Tensor:
    """q_A [..., n_actions]: q on the env actions (``to_action`` from :func:`action_matrix`),
    renormalised; uniform where no env action's configuration has mass."""
    qa = q @ to_action
    total = qa.sum(-1, keepdim=True)
    uniform = torch.full_like(qa, 1.0 / qa.shape[-1])
    return torch.where(total > 0, qa / total.clamp_min(1e-300), uniform)


def favoured(qa: torch.Tensor) -> torch.Tensor:
    """bool [..., n]: the actions above uniform."""
    return qa > 1.0 / qa.shape[-1] + FAVOUR_TOL


def top(qa: torch.Tensor) -> torch.Tensor:
    """bool [..., n]: the most likely actions, ties included."""
    return qa >= qa.max(-1, keepdim=True).values - TIE_TOL


def first_top(qa: torch.Tensor) -> torch.Tensor:
    """int64 [...]: the first most likely action."""
    return qa.argmax(-1)


def confident(qa: torch.Tensor) -> torch.Tensor:
    """bool [...]: the top action stands clearly above uniform."""
    n = qa.shape[-1]
    return qa.max(-1).values > 1.0 / n + CONFIDENCE_MARGIN * (1.0 - 1.0 / n)


def leaning(q: torch.Tensor, positive: torch.Tensor) -> torch.Tensor:
    """t [..., K] in [-1, 1]: 2 P(node k positive) - 1 (``positive`` as :func:`positive_bits`)."""
    return 2 * (q @ positive) - 1


def signs(t: torch.Tensor) -> torch.Tensor:
    """+1 / -1 where a node leans beyond SIGN_TOL, 0 where it does not (same dtype as t)."""
    return torch.where(t.abs() > SIGN_TOL, torch.sign(t), torch.zeros_like(t))


@dataclass(frozen=True)
class Preference:
    """What the intuition prefers in each evidence row (what trust judges).

    Discrete: ``preferred`` [E, n_actions] bool, the favoured actions. Box: ``signs``
    [E, D] in {-1, 0, +1} per action dimension (0: free, or its node undecided).
    ``opinion`` [E] bool: the row prefers something and not everything.
    """

    opinion: torch.Tensor
    preferred: torch.Tensor | None = None
    signs: torch.Tensor | None = None

    @property
    def n_evidence(self) -> int:
        return int(self.opinion.shape[0])

    @property
    def discrete(self) -> bool:
        return self.preferred is not None

    @cached_property
    def table(self) -> np.ndarray:
        """``preferred`` (Discrete) or ``signs`` (Box) as float64 numpy [E, n], made once:
        :func:`follows` reads it every rollout."""
        return as_numpy(self.preferred if self.discrete else self.signs, np.float64)


def discrete_preference(table: torch.Tensor, action_configs: Sequence[int]) -> Preference:
    """Per row of q(c | e), for ``Discrete(n)`` actions (env action a -> configuration)."""
    t = table.to(torch.float64)
    preferred = favoured(action_probs(t, action_matrix(action_configs, t.shape[1])))
    k = preferred.sum(1)
    n = preferred.shape[1]
    return Preference(opinion=(k > 0) & (k < n), preferred=preferred)


def box_preference(table: torch.Tensor, config_sizes: Sequence[int],
                   node_dims: Sequence[int], n_dims: int) -> Preference:
    """Per row of q(c | e), for ``Box(D)`` actions: action node k gives the sign of
    dimension ``node_dims[k]``."""
    t = signs(leaning(table.to(torch.float64), positive_bits(config_sizes)))
    out = torch.zeros(t.shape[0], n_dims, dtype=torch.int64)
    out[:, list(node_dims)] = t.to(torch.int64)
    return Preference(opinion=(out != 0).any(1), signs=out)


def of_intuition(intuition: Any) -> Preference:
    """What a compiled intuition (``spec`` and ``table``) prefers in each evidence row."""
    spec = intuition.spec
    if spec.discrete_actions:
        return discrete_preference(intuition.table, spec.action_configs)
    return box_preference(intuition.table, spec.node_sizes, spec.box_dims, spec.n_actions)


def follows(pref: Preference, evidence: torch.Tensor | np.ndarray, actions: torch.Tensor,
            policy: PolicyOutput) -> tuple[np.ndarray, np.ndarray]:
    """f (1.0: the sampled action follows the row's preference) and pi(follow | s), float64.

    ``evidence``: row indices [N] (integer) or memberships [N, E] (floating, soft states);
    ``actions``: the sampled env actions [N] (Discrete) or [N, D] (Box); ``policy``: the
    rollout policy's output on those samples. Hard evidence gives f and pi [N], for each
    sample's own row; soft evidence gives them [N, E], for every row. Box: an action follows
    when every leaning dimension has the row's sign.
    """
    ev = as_numpy(evidence)
    soft = np.issubdtype(ev.dtype, np.floating)
    if pref.discrete:
        if not isinstance(policy, CategoricalOutput):
            raise TypeError("trust on Discrete actions needs the policy's CategoricalOutput")
        probs = as_numpy(policy.probs, np.float64)  # [N, n]
        P = pref.table  # [E, n]
        a = as_numpy(actions).reshape(-1).astype(np.int64, copy=False)
        if soft:
            return P.T[a], probs @ P.T  # [N, E] each
        return P[ev, a], np.einsum("ij,ij->i", probs, P[ev])  # Pi = P[ev]: [N, n]
    if not isinstance(policy, GaussianOutput):
        raise TypeError("trust on Box actions needs the policy's GaussianOutput")
    z = as_numpy(policy.loc, np.float64) / as_numpy(policy.scale, np.float64)  # a [D] scale broadcasts
    act_sign = np.sign(as_numpy(actions, np.float64))  # [N, D]
    S = pref.table  # [E, D]
    if soft:
        lean = S[None]  # [1, E, D]
        match = (lean == 0) | (act_sign[:, None] == lean)  # [N, E, D]
        prob = np.where(lean == 0, 1.0, ndtr(lean * z[:, None]))
        return match.all(2).astype(np.float64), prob.prod(2)
    lean = S[ev]  # [N, D]
    match = (lean == 0) | (act_sign == lean)
    prob = np.where(lean == 0, 1.0, ndtr(lean * z))
    return match.all(1).astype(np.float64), prob.prod(1)
