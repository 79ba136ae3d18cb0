"""Warnings that need the compiled table: where an intuition cannot mean what it says.

The checker sees the text; some mistakes show only in q(c | e). The one found here: a
Discrete action map produces few of the action nodes' joint configurations (LunarLander
fires one engine at a time), but independent action nodes spread q over all of them, so
a row's pull toward the configurations no env action produces is lost. ``shire check``
warns where that share exceeds ``UNREACHABLE_SHARE`` in some evidence row.
"""

from __future__ import annotations

import math

import numpy as np

from shire_dsl.lang import ast, radix
from shire_dsl.lang.errors import Diagnostic
from shire_dsl.lang.model import CheckedIntuition, DiscreteActionMap

UNREACHABLE_SHARE = 0.25
_SHOWN = 3


def _label(names, states_of, digits) -> str:
    return ", ".join(f"{n}={states_of[n][d]}" for n, d in zip(names, digits, strict=True))


def unreachable_q(checked: CheckedIntuition, table=None) -> list[Diagnostic]:
    """A warning at the actions block if some evidence row puts more than
    ``UNREACHABLE_SHARE`` of q on configurations no env action produces; else nothing.

    ``table`` is q as [n_evidence, n_configs] (a tensor or array); by default it is
    inferred from ``checked`` (``compiler.infer``, numpy only: no kernel, no torch).
    """
    amap = checked.action_map
    if not isinstance(amap, DiscreteActionMap):  # every sign pattern is some Box action
        return []
    names = list(checked.action_nodes)
    cards = [checked.cardinality(n) for n in names]
    produced = {checked.config_index(a) for a in amap.assignments}
    unreached = [c for c in range(math.prod(cards)) if c not in produced]
    if not unreached:
        return []
    if table is None:
        from shire_dsl.compiler.infer import exact_table
        from shire_dsl.compiler.lower import lower

        table = exact_table(lower(checked))
    states_of = {n: checked.node(n).states for n in names}
    ev_names = [s.name for s in checked.states]
    ev_cards = [len(s.states) for s in checked.states]
    ev_states = {s.name: s.states for s in checked.states}
    off = np.asarray(table, dtype=np.float64)[:, unreached]  # [n_evidence, unreached]
    shares = off.sum(axis=1)
    rows = np.flatnonzero(shares > UNREACHABLE_SHARE)
    if rows.size == 0:
        return []
    order = rows[np.argsort(-shares[rows], kind="stable")[:_SHOWN]]  # worst first
    bad = [(float(shares[e]), int(e), unreached[int(off[e].argmax())]) for e in order]
    n_bad = int(rows.size)
    worst, _, heaviest = bad[0]
    rows = "; ".join(
        f"({_label(ev_names, ev_states, radix.digits(e, ev_cards)) or 'no evidence'}): {share:.1%}"
        for share, e, _ in bad)
    more = f" and {n_bad - _SHOWN} more" if n_bad > _SHOWN else ""
    varying = [n for n, d in zip(names, radix.digits(heaviest, cards), strict=True) if d != 0]
    message = (f"{n_bad} of {checked.n_evidence} evidence rows put more than "
               f"{UNREACHABLE_SHARE:.0%} of q on action configurations that no env action "
               f"produces (up to {worst:.1%}, most on "
               f"{_label(names, states_of, radix.digits(heaviest, cards))})")
    hint = (f"rows {rows}{more}. Nodes {', '.join(varying or names)} are set together by no "
            "env action, yet q lets them vary independently: make them depend on each other, "
            "or use one action node with a state per env action")
    span = _actions_span(checked)
    return [Diagnostic(message, span, hint, "warning", checked.file, checked.source)]


def _actions_span(checked: CheckedIntuition):
    tree = checked.tree
    if tree is not None:
        for item in tree.items:
            if isinstance(item, ast.ActionsDiscrete):
                return item.span
    return ast.NOWHERE
