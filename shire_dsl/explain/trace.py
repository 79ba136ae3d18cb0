"""One observation explained step by step, by walking the intuition's lowered IR.

``trace(intuition, obs_row)`` evaluates the IR that the code generator prints
(``intuition.ir``) with the plain-float reference evaluator (``compiler.reference``, the
kernel's specification): each observation component and let, the state every abstract
state chose (or its memberships) and the evidence combination(s) they give. The compiled
table then gives the CPT rows that apply, the intuitive distribution over action
configurations, and the env action it prefers. ``Trace.render()`` is what
``shire inspect --obs`` prints.

The row goes through the generated kernel's ``encode`` first, and only for its checks: a
NaN or inf observation, let or abstract-state input raises the same
:class:`~shire_dsl.compiler.runtime.ObservationError` that training would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from shire_dsl.compiler import reference, runtime
from shire_dsl.guide import preference
from shire_dsl.lang.errors import Diagnostic

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.guide import IntuitionLoss as Intuition


@dataclass(frozen=True)
class StateTrace:
    name: str
    kind: str  # threshold | bins | cases
    line: int
    memberships: dict[str, float]  # one-hot for a hard state
    chosen: str  # the state with the largest membership
    soft: bool


@dataclass(frozen=True)
class CptRow:
    node: str
    role: str  # action | hidden
    line: int  # the row's source line (0: depends on other nodes)
    key: str  # the parents' states, or why there is no single row
    probs: dict[str, float]


@dataclass(frozen=True)
class Trace:
    intuition: str
    env_id: str
    observation: Any
    values: list[tuple[str, str, float]]  # (kind, name, value): observations then lets
    states: list[StateTrace]
    evidence: list[tuple[str, float]]  # (evidence combination, weight), weight > 0
    cpt_rows: list[CptRow]
    q: dict[str, float]  # action configuration -> probability
    actions: dict[str, float]  # env action (or dimension) -> intuition's weight for it
    preferred: Any  # env action (Discrete) or list of signs (Box)
    preferred_text: str
    notes: list[str] = field(default_factory=list)

    def render(self) -> str:
        out = [f"trace of {self.intuition} for {self.env_id} at obs = {self.observation}"]
        obs = [(n, v) for k, n, v in self.values if k == "observation"]
        lets = [(n, v) for k, n, v in self.values if k == "let"]
        if obs:
            out.append("observations:")
            out += [f"  {n} = {_num(v)}" for n, v in obs]
        if lets:
            out.append("lets:")
            out += [f"  {n} = {_num(v)}" for n, v in lets]
        out.append("abstract states:")
        for s in self.states:
            if s.soft:
                members = ", ".join(f"{k} {v:.4f}" for k, v in s.memberships.items())
                out.append(f"  {s.name} ~ {members}  (soft {s.kind}, line {s.line})")
            else:
                out.append(f"  {s.name} = {s.chosen}  ({s.kind}, line {s.line})")
        if len(self.evidence) == 1:
            out.append(f"evidence: {self.evidence[0][0]}")
        else:
            out.append("evidence (a mixture of table rows):")
            out += [f"  {w:.4f}  {label}" for label, w in self.evidence]
        out.append("CPT rows:")
        for r in self.cpt_rows:
            probs = ", ".join(f"{k} {v:.4g}" for k, v in r.probs.items())
            where = f"line {r.line}" if r.line else "marginalised"
            out.append(f"  {r.node} ({r.role}) {r.key}: {probs}  [{where}]")
        out.append("intuitive distribution over action configurations:")
        width = max(len(k) for k in self.q)
        out += [f"  {k:<{width}}  {v:.4f}" for k, v in self.q.items()]
        out.append("env actions:" if isinstance(self.preferred, int) else "action dimensions:")
        width = max(len(k) for k in self.actions)
        out += [f"  {k:<{width}}  {v:.4f}" for k, v in self.actions.items()]
        out.append(f"preferred: {self.preferred_text}")
        out += [f"note: {n}" for n in self.notes]
        return "\n".join(out)


def _num(v: float) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _as_batch(intuition: Intuition, obs_row: Any) -> torch.Tensor:
    env = intuition.checked.env
    if not isinstance(obs_row, torch.Tensor):
        obs_row = np.asarray(obs_row, dtype=np.float64 if env.obs_kind == "box" else None)
    x = torch.as_tensor(obs_row)
    if env.obs_kind == "box":
        x = x.to(torch.float64).reshape(1, -1) if x.dim() <= 1 else x.to(torch.float64)
        if x.shape != (1, env.obs_n):
            raise runtime.ObservationError(Diagnostic(
                f"{env.env_id} observations have {env.obs_n} components; got "
                f"{x.numel()}"))
        return x
    return x.reshape(-1)[:1] if x.numel() == 1 else x.reshape(-1)


def _sample(intuition: Intuition, obs_row: Any) -> tuple[Any, Any]:
    """The observation as shown, and the reference evaluator's values for it."""
    env = intuition.checked.env
    x = _as_batch(intuition, obs_row)
    if env.obs_kind == "box":
        obs, _ = runtime.box_obs(x, env.obs_n, env.env_id, torch.float64)
    else:
        obs, _ = runtime.discrete_obs(x, env.obs_n, env.env_id, torch.float64)
        if obs.numel() != 1:
            raise runtime.ObservationError(Diagnostic(
                f"{env.env_id} observations are one integer; got {obs.numel()} values"))
    intuition.encode(obs, torch.float64)  # raises the kernel's NaN/inf errors, as training would
    shown_obs: Any = ([float(a) for a in x.reshape(-1)] if env.obs_kind == "box"
                      else int(obs[0]))
    return shown_obs, reference.encode_lowered(intuition.ir, shown_obs)


def _cpt_rows(ir, weights: torch.Tensor, digits: dict[str, int]) -> list[CptRow]:
    """Each node's CPT row under the evidence (a node with a node parent: its marginal)."""
    rows = []
    for node in ir.nodes:
        if all(p in digits for p in node.parents):
            r = ir.checked.row_index(node.name, digits)
            key = ("(" + ", ".join(f"{p}={ir.checked.state(p).states[digits[p]]}"
                                   for p in node.parents) + ")") if node.parents else "(no parents)"
            rows.append(CptRow(node.name, node.role, node.row_lines[r] if node.row_lines else 0, key,
                               dict(zip(node.states, node.table[r], strict=True))))
        else:  # a parent is a node: show the node's marginal given the evidence instead
            from shire_dsl.compiler.infer import posterior

            others = [p for p in node.parents if p not in digits]
            marginal = weights.numpy() @ posterior(ir, (node.name,))
            rows.append(CptRow(node.name, node.role, 0,
                               f"marginal over its parent node(s) {', '.join(others)}",
                               dict(zip(node.states, marginal.tolist(), strict=True))))
    return rows


def _box_actions(intuition: Intuition, q: torch.Tensor) -> tuple[dict[str, float], Any, str]:
    ir = intuition.ir
    actions: dict[str, float] = {}
    signs = []
    node_index = {n.name: i for i, n in enumerate(ir.action_nodes)}
    positive = preference.positive_bits(ir.config_sizes, q.dtype)
    for d, node_name in enumerate(intuition.checked.action_map.dims):
        if node_name is None:
            actions[f"dim {d} (free)"] = math.nan  # not guided by the intuition
            signs.append(0)
            continue
        kk = node_index[node_name]
        t = preference.leaning(q, positive[:, kk])
        node = ir.action_nodes[kk]
        actions[f"dim {d} ({node_name}={node.states[1]}): P(positive)"] = float((t + 1) / 2)
        signs.append(int(preference.signs(t)))
    text = "signs " + ", ".join(
        f"dim {d}: {'+' if s > 0 else '-' if s < 0 else '0'}" for d, s in enumerate(signs))
    return actions, signs, text


def _discrete_actions(ir, q: torch.Tensor, notes: list[str]) -> tuple[dict[str, float], Any, str]:
    configs = ir.action_configs
    actions = {ir.action_label(a): float(q[configs[a]]) for a in range(ir.n_actions)}
    qa = preference.action_probs(q, preference.action_matrix(configs, ir.n_configs, q.dtype))
    preferred = int(preference.first_top(qa))
    unreachable = 1.0 - sum(float(q[c]) for c in set(configs))
    if unreachable > 1e-9:
        notes.append(f"{unreachable:.4f} of q is on configurations no env action produces")
    return actions, preferred, f"env action {ir.action_label(preferred)}"


def trace(intuition: Intuition, obs_row: Any) -> Trace:
    """Explain one observation (a Box vector, or a Discrete integer)."""
    ir = intuition.ir
    shown_obs, sample = _sample(intuition, obs_row)
    values: list[tuple[str, str, float]] = [
        ("observation", o.name, sample.env[o.name]) for o in ir.observations]
    for let in ir.lets:
        t = sample.env[let.name]
        values.append(("let", let.name, t if let.type != "bool" else bool(t)))
    states = []
    for s, m in zip(ir.states, sample.memberships, strict=True):
        best = max(range(len(m)), key=m.__getitem__)
        states.append(StateTrace(s.name, s.kind, s.span.line, dict(zip(s.states, m, strict=True)),
                                 s.states[best], s.softness is not None))
    weights = torch.tensor(reference.evidence_weights(ir.checked, sample), dtype=torch.float64)
    q = weights @ intuition.table
    order = sorted(range(ir.n_evidence), key=lambda e: -float(weights[e]))
    evidence = [(ir.evidence_label(e), float(weights[e])) for e in order if float(weights[e]) > 1e-12]
    digits = dict(zip([s.name for s in ir.states], ir.evidence_digits(order[0]), strict=True))
    notes = []
    if len(evidence) > 1:
        notes.append(f"CPT rows are those of the heaviest evidence combination ({evidence[0][0]})")
    rows = _cpt_rows(ir, weights, digits)
    q_named = {ir.config_label(c): float(q[c]) for c in range(ir.n_configs)}
    actions, preferred, preferred_text = (
        _box_actions(intuition, q) if ir.is_box_action else _discrete_actions(ir, q, notes))
    return Trace(intuition.name, intuition.env_id, shown_obs, values, states, evidence, rows,
                 q_named, actions, preferred, preferred_text, notes)
