"""The same net in pgmpy: the cross-check for our inference, and BIF export.

The abstract states become root variables with uniform priors (their prior never
matters: every one of them is observed). Each node becomes a ``TabularCPD`` whose columns
enumerate the parents' states with the first parent most significant, as ours do.
pgmpy is imported lazily; it is slow to import and only the CLI and tests need it.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the IR is only a type here: io sits below the compiler
    from shire_dsl.compiler.ir import IntuitionIR



def _pgmpy():
    with warnings.catch_warnings():  # pgmpy announces deprecations on import
        warnings.simplefilter("ignore", FutureWarning)
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.inference import VariableElimination
        from pgmpy.models import DiscreteBayesianNetwork
    return DiscreteBayesianNetwork, TabularCPD, VariableElimination


def state_names(ir: IntuitionIR) -> dict[str, list[str]]:
    out = {s.name: list(s.states) for s in ir.states}
    out.update({n.name: list(n.states) for n in ir.nodes})
    return out


def to_pgmpy(ir: IntuitionIR):
    """The intuition net as a validated ``pgmpy.models.DiscreteBayesianNetwork``."""
    DiscreteBayesianNetwork, TabularCPD, _ = _pgmpy()
    names = state_names(ir)
    model = DiscreteBayesianNetwork()
    model.name = ir.name
    model.add_nodes_from([s.name for s in ir.states] + [n.name for n in ir.nodes])
    model.add_edges_from([(p, n.name) for n in ir.nodes for p in n.parents])
    cpds = []
    for s in ir.states:
        k = len(s.states)
        cpds.append(TabularCPD(s.name, k, [[1.0 / k]] * k, state_names={s.name: names[s.name]}))
    for n in ir.nodes:
        values = np.asarray(n.table, dtype=np.float64).T  # [states, parent combinations]
        if not n.parents:
            values = values.reshape(len(n.states), 1)
        cpds.append(TabularCPD(
            n.name, len(n.states), values,
            evidence=list(n.parents) or None,
            evidence_card=[len(names[p]) for p in n.parents] or None,
            state_names={v: names[v] for v in (n.name, *n.parents)},
        ))
    model.add_cpds(*cpds)
    model.check_model()
    return model


def sample_evidence(ir: IntuitionIR, memberships) -> tuple[dict[str, str], list]:
    """One sample's memberships (per abstract state, in declaration order) as pgmpy evidence:
    a hard state's one-hot as hard evidence, a soft state's memberships as virtual evidence
    (a likelihood ``TabularCPD`` over its states). The states are roots with uniform priors
    and each membership sums to 1, so the posterior is the memberships' mixture of the
    table's rows, the question the kernel answers."""
    _, TabularCPD, _ = _pgmpy()
    hard: dict[str, str] = {}
    virtual = []
    for s, m in zip(ir.states, memberships, strict=True):
        if s.softness is None:
            hard[s.name] = s.states[int(np.argmax(m))]
        else:
            virtual.append(TabularCPD(s.name, len(s.states), [[float(x)] for x in m],
                                      state_names={s.name: list(s.states)}))
    return hard, virtual


def query_row(ir: IntuitionIR, inference, evidence: dict[str, str],
              virtual_evidence: list | None = None) -> np.ndarray:
    """pgmpy's q(c | e) over the action configurations, in our configuration order;
    ``virtual_evidence`` (``sample_evidence``'s) for soft states."""
    actions = [n.name for n in ir.action_nodes]
    factor = inference.query(variables=actions, evidence=evidence or None,
                             virtual_evidence=virtual_evidence or None, joint=True,
                             show_progress=False)
    # Reorder pgmpy's axes and states into ours, by name.
    values = np.transpose(factor.values, [factor.variables.index(a) for a in actions])
    for axis, node in enumerate(ir.action_nodes):
        order = [factor.state_names[node.name].index(s) for s in node.states]
        values = np.take(values, order, axis=axis)
    return values.reshape(-1)


def pgmpy_table(ir: IntuitionIR) -> np.ndarray:
    """The whole table, one ``VariableElimination`` query per evidence combination."""
    _, _, VariableElimination = _pgmpy()
    inference = VariableElimination(to_pgmpy(ir))
    rows = []
    for e in range(ir.n_evidence):
        digits = ir.evidence_digits(e)
        evidence = {s.name: s.states[d] for s, d in zip(ir.states, digits, strict=True)}
        rows.append(query_row(ir, inference, evidence))
    return np.stack(rows)


def write_bif(ir: IntuitionIR, path: str | Path) -> None:
    """Write the net (abstract states with uniform priors) as a BIF file."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        from pgmpy.readwrite import BIFWriter

        BIFWriter(to_pgmpy(ir)).write(str(path))


def read_bif(path: str | Path):
    """Read a BIF file back into a pgmpy model."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        from pgmpy.readwrite import BIFReader

        return BIFReader(str(path)).get_model()
