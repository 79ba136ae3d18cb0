"""CPTs re-estimated from (observation, action) pairs, the structure kept, with pgmpy.

The evidence of a sample is what the compiled intuition encodes its observation to
(``IntuitionLoss.encode``: an evidence index, or memberships over the evidence
combinations where a state is soft); its action-node configuration is what the IR's action
map makes of its action (Discrete: ``IntuitionIR.action_configs``; Box: the sign of each
dimension, the node's first state negative). The samples are pooled into weighted counts
over (evidence, configuration), so a soft state enters by its membership weights and a
million samples cost no more than a hundred.

Each node's CPT is pgmpy's ``BayesianEstimator`` with a Dirichlet prior whose pseudo-counts
are the written CPT times ``prior_strength``: every row is worth that many samples of the
author's guess (0: maximum likelihood). Where the net has hidden nodes, EM: the E-step
spreads each pooled count over the hidden nodes' states by their posterior under the
current CPTs (as pgmpy's ``ExpectationMaximization`` does, likelihoods floored at 1e-10),
the M-step is the same ``BayesianEstimator`` on those weighted rows, from the written CPTs
until no entry moves (``numpy.allclose``, pgmpy's test). With ``prior_strength`` 0 the
result is pgmpy's ``ExpectationMaximization`` started from the written CPTs (a test holds
the two to 1e-9). A row no sample reaches keeps the written distribution.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from shire_dsl.compiler.ir import IntuitionIR
from shire_dsl.fit.data import Pairs
from shire_dsl.lang import radix

_FLOOR = 1e-10  # pgmpy's EM floors each likelihood factor here


class FitError(ValueError):
    """A fit that cannot be made (no evidence reached, a net pgmpy refuses)."""


@dataclass(frozen=True)
class NodeFit:
    """One node's CPT before and after: rows in the checked intuition's order (parent
    combinations in mixed radix, first parent most significant)."""

    name: str
    states: tuple[str, ...]
    parents: tuple[str, ...]
    prior: np.ndarray  # [rows, states]: the written CPT
    table: np.ndarray  # [rows, states]: the fitted CPT (the prior where counts == 0)
    counts: np.ndarray  # [rows]: the samples behind each row
    expected: bool  # counts are EM's expected counts (a hidden node is involved)


@dataclass(frozen=True)
class FitResult:
    nodes: tuple[NodeFit, ...]
    n_samples: int
    prior_strength: float
    em_iterations: int | None  # None: no hidden node, one closed-form estimate

    def node(self, name: str) -> NodeFit:
        return next(n for n in self.nodes if n.name == name)


def _pgmpy():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        from pgmpy.estimators import BayesianEstimator
    return BayesianEstimator


def action_weights(ir: IntuitionIR, actions: np.ndarray) -> np.ndarray:
    """Each env action's weight [N, n_configs] over the action-node configurations, by the
    IR's action map: one 1 for a Discrete action; for a Box action the product over bound
    dimensions of its sign (state 0 negative), where a dimension of exactly 0 is neither
    sign and counts half to each (as the policy side reads a zero mean: Phi(0) = 1/2)."""
    n = actions.shape[0]
    if not ir.is_box_action:
        out = np.zeros((n, ir.n_configs))
        out[np.arange(n), np.asarray(ir.action_configs, dtype=np.int64)[actions]] = 1.0
        return out
    out = np.ones((n, 1))
    for dim in ir.box_dims:  # most significant first, as the configurations count
        positive = np.where(actions[:, dim] > 0, 1.0, np.where(actions[:, dim] < 0, 0.0, 0.5))
        out = (out[:, :, None] * np.stack([1.0 - positive, positive], axis=1)[:, None, :]).reshape(n, -1)
    return out


def zero_actions(ir: IntuitionIR, actions: np.ndarray) -> int:
    """How many Box actions are exactly 0 in a bound dimension (split evenly, see above)."""
    if not ir.is_box_action:
        return 0
    return int((actions[:, list(ir.box_dims)] == 0).any(axis=1).sum())


def pooled_counts(intuition, pairs: Pairs) -> np.ndarray:
    """Weighted counts [n_evidence, n_configs] of the pairs (soft states: memberships)."""
    import torch

    ir = intuition.ir
    e = intuition.encode(torch.as_tensor(pairs.obs), torch.float64).numpy()
    w = action_weights(ir, pairs.actions)
    if e.ndim == 1:
        counts = np.zeros((ir.n_evidence, ir.n_configs), dtype=np.float64)
        np.add.at(counts, e, w)
        return counts
    return e.T @ w


def _observed_frame(ir: IntuitionIR, counts: np.ndarray):
    """One row per (evidence, configuration) seen: the states by name, and ``_weight``."""
    import pandas as pd

    es, cs = np.nonzero(counts)
    cols: dict[str, list] = {s.name: [] for s in ir.states}
    cols.update({n.name: [] for n in ir.action_nodes})
    for e, c in zip(es, cs, strict=True):
        for s, d in zip(ir.states, ir.evidence_digits(int(e)), strict=True):
            cols[s.name].append(s.states[d])
        for n, d in zip(ir.action_nodes, ir.config_digits(int(c)), strict=True):
            cols[n.name].append(n.states[d])
    frame = pd.DataFrame(cols)
    frame["_weight"] = counts[es, cs]
    return frame


def _cards(ir: IntuitionIR) -> dict[str, int]:
    out = {s.name: len(s.states) for s in ir.states}
    out.update({n.name: len(n.states) for n in ir.nodes})
    return out


def _to_pgmpy(arr: np.ndarray, parents: tuple[str, ...], cards: dict[str, int]) -> np.ndarray:
    """[rows, k] in our parent order -> pgmpy's [k, rows] with the parents sorted by name."""
    k = arr.shape[-1]
    order = sorted(range(len(parents)), key=lambda i: parents[i])
    shaped = arr.reshape([cards[p] for p in parents] + [k])
    return shaped.transpose([*order, len(parents)]).reshape(-1, k).T


def _from_pgmpy(arr: np.ndarray, parents: tuple[str, ...], cards: dict[str, int]) -> np.ndarray:
    """The inverse of ``_to_pgmpy``."""
    k = arr.shape[0]
    order = sorted(range(len(parents)), key=lambda i: parents[i])
    shaped = arr.T.reshape([cards[parents[i]] for i in order] + [k])
    return shaped.transpose([*np.argsort(order), len(parents)]).reshape(-1, k)


def _estimate(ir: IntuitionIR, frame, prior: dict[str, np.ndarray], strength: float
              ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """pgmpy's Dirichlet estimate of every node from ``frame``: name -> (table, counts)."""
    BayesianEstimator = _pgmpy()
    from shire_dsl.io.bif import state_names, to_pgmpy

    cards = _cards(ir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = BayesianEstimator(to_pgmpy(ir), frame, state_names=state_names(ir))
        out = {}
        for n in ir.nodes:
            alpha = _to_pgmpy(strength * prior[n.name], n.parents, cards)
            cpd = est.estimate_cpd(n.name, prior_type="dirichlet", pseudo_counts=alpha,
                                   weighted=True)
            raw = est.state_counts(n.name, weighted=True).to_numpy(dtype=np.float64)
            counts = _from_pgmpy(raw, n.parents, cards).sum(axis=1)
            table = _from_pgmpy(cpd.get_values(), n.parents, cards)
            table = np.where(counts[:, None] > 0, table, prior[n.name])
            out[n.name] = (table, counts)
    return out


def fit_intuition(intuition, pairs: Pairs, prior_strength: float = 10.0, max_iter: int = 100,
                  atol: float = 1e-8) -> FitResult:
    """Re-estimate every CPT of ``intuition`` from ``pairs`` (see the module docstring)."""
    ir = intuition.ir
    counts = pooled_counts(intuition, pairs)
    if not counts.any():
        raise FitError(f"{pairs.origin}: no sample reached any evidence combination")
    prior = {n.name: np.asarray(n.table, dtype=np.float64) for n in ir.nodes}
    observed = _observed_frame(ir, counts)
    hidden = [n for n in ir.nodes if n.role == "hidden"]
    iterations = None
    if not hidden:
        fitted = _estimate(ir, observed, prior, prior_strength)
    else:
        fitted, iterations = _em(ir, observed, prior, prior_strength, max_iter, atol)
    involved = {h.name for h in hidden}
    nodes = tuple(NodeFit(n.name, n.states, n.parents, prior[n.name], *fitted[n.name],
                          bool(involved & {n.name, *n.parents})) for n in ir.nodes)
    return FitResult(nodes, pairs.n, float(prior_strength), iterations)


def _em(ir: IntuitionIR, observed, prior: dict[str, np.ndarray], strength: float,
        max_iter: int, atol: float):
    tables = {k: v.copy() for k, v in prior.items()}
    fitted = {}
    for i in range(1, max_iter + 1):
        fitted = _estimate(ir, _expected_frame(ir, observed, tables), prior, strength)
        new = {k: t for k, (t, _) in fitted.items()}
        if all(np.allclose(new[k], tables[k], atol=atol) for k in new):
            return fitted, i
        tables = new
    return fitted, max_iter


def _expected_frame(ir: IntuitionIR, observed, tables: dict[str, np.ndarray]):
    """The E-step: each observed row once per joint state of the hidden nodes, weighted by
    its posterior under ``tables``."""
    import pandas as pd

    hidden = [n for n in ir.nodes if n.role == "hidden"]
    index = {s.name: {x: i for i, x in enumerate(s.states)} for s in ir.states}
    index.update({n.name: {x: i for i, x in enumerate(n.states)} for n in ir.nodes})
    cards = _cards(ir)
    fixed = {v: observed[v].map(index[v]).to_numpy() for v in observed.columns if v != "_weight"}
    joint = list(radix.combos([len(h.states) for h in hidden]))
    logp = np.zeros((len(observed), len(joint)))
    for j, combo in enumerate(joint):
        value = {**fixed, **{h.name: np.full(len(observed), s) for h, s in zip(hidden, combo, strict=True)}}
        for n in ir.nodes:
            row = radix.index([value[p] for p in n.parents], [cards[p] for p in n.parents])
            logp[:, j] += np.log(np.maximum(tables[n.name][row, value[n.name]], _FLOOR))
    post = np.exp(logp - logp.max(axis=1, keepdims=True))
    post /= post.sum(axis=1, keepdims=True)
    parts = []
    for j, combo in enumerate(joint):
        part = observed.copy()
        for h, s in zip(hidden, combo, strict=True):
            part[h.name] = h.states[s]
        part["_weight"] = observed["_weight"].to_numpy() * post[:, j]
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def row_moves(fit: FitResult) -> dict[str, float]:
    """Per node, the largest total-variation distance between a written and a fitted row."""
    return {n.name: float(0.5 * np.abs(n.table - n.prior).sum(axis=1).max()) for n in fit.nodes}


__all__ = ["FitError", "FitResult", "NodeFit", "action_weights", "fit_intuition", "pooled_counts",
           "row_moves", "zero_actions"]
