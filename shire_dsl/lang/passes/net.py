"""Pass 3, net: parents, acyclicity, the size of what will be enumerated, and the CPTs.

Sizes are computed from the declared cardinalities before anything is enumerated (see
``limits``): a node whose table would be too large is reported at the node and not
built. CPT rows may use ``_`` for "any state of this parent"; a parent combination takes
the matching row with the most named states, then ``default``. Two rows that match one
combination with equally many named states are an error naming both.
"""

from __future__ import annotations

import itertools
import math

from shire_dsl.lang import ast, limits, radix
from shire_dsl.lang.model import IntuitionNode
from shire_dsl.lang.passes.context import WILDCARD, Context, fmt, kind_word

SUM_TOLERANCE = 1e-6

_Key = tuple[int | None, ...]  # a row key: state index per parent, None for the wildcard


def run(ctx: Context, decls: list[ast.NodeDecl], action_names: set[str]
        ) -> tuple[IntuitionNode, ...] | None:
    """The nodes in topological order, or None after reporting an error."""
    ok = True
    by_name = {d.name.name: d for d in decls if ctx.symbols.get(d.name.name, None)
               and ctx.symbols[d.name.name].span == d.name.span}
    parents_ok: dict[int, bool] = {}  # by id(decl): a repeated name must not hide a bad decl
    for d in decls:
        good = _parents(ctx, d)
        parents_ok[id(d)] = good
        ok = ok and good
    order = _topological(ctx, by_name)
    if order is None:  # still check every CPT, in source order, to report all errors
        order, ok = list(by_name), False
    if not _sizes(ctx, [d for d in decls if by_name.get(d.name.name) is d and parents_ok[id(d)]],
                  action_names):
        return None
    nodes = []
    for name in order:
        if not parents_ok[id(by_name[name])]:
            continue
        node = _cpt(ctx, by_name[name], "action" if name in action_names else "hidden")
        if node is None:
            ok = False
        else:
            nodes.append(node)
    return tuple(nodes) if ok else None


def _parents(ctx: Context, d: ast.NodeDecl) -> bool:
    good = True
    seen = set()
    for p in d.parents:
        sym = ctx.symbols.get(p.name)
        if p.name == d.name.name:
            ctx.error(f"node '{p.name}' cannot be its own parent", p.span)
            good = False
        elif sym is None:
            ctx.unknown(p.name, p.span, ("state", "node"), "parent")
            good = False
        elif sym.kind not in ("state", "node"):
            ctx.error(f"parent '{p.name}' is {kind_word(sym.kind)}", p.span,
                      "parents are abstract states or nodes; turn a value into a state "
                      "with `state NAME {a, b} = threshold(...)`")
            good = False
        else:
            sym.used = True
        if p.name in seen:
            ctx.error(f"parent '{p.name}' is listed twice", p.span)
            good = False
        seen.add(p.name)
    return good


def _sizes(ctx: Context, decls: list[ast.NodeDecl], action_names: set[str]) -> bool:
    """Check the table sizes the net implies, from cardinalities alone; False if too large.

    Each limit is reported once, at the node (in source order) that takes the total over it.
    """
    card = {name: len(sym.states) for name, sym in ctx.symbols.items()
            if sym.kind in ("state", "node")}
    evidence: set[str] = set()
    n_evidence = n_configs = n_hidden = 1
    cpt_entries = 0
    reported: set[str] = set()

    def over(what: str, d: ast.NodeDecl, message: str, hint: str) -> None:
        if what not in reported:
            reported.add(what)
            ctx.error(message, d.name.span, hint)

    for d in decls:
        name = d.name.name
        rows = math.prod(card[p.name] for p in d.parents)
        cpt_entries += rows * card[name]
        if cpt_entries > limits.MAX_CPT_ENTRIES:
            over("cpt", d, f"with node '{name}' ({rows} parent combination"
                 f"{'s' if rows != 1 else ''} x {card[name]} states) the CPTs hold {cpt_entries} "
                 f"entries, more than the limit of {limits.MAX_CPT_ENTRIES}",
                 "give it fewer or coarser parents, or add a hidden node that summarises some")
        for p in d.parents:
            if ctx.symbols[p.name].kind == "state" and p.name not in evidence:
                evidence.add(p.name)
                n_evidence *= card[p.name]
        if n_evidence > limits.MAX_EVIDENCE:
            over("evidence", d, f"the abstract states up to node '{name}' give {n_evidence} "
                 f"evidence combinations, more than the limit of {limits.MAX_EVIDENCE}",
                 "use fewer or coarser abstract states")
        if name in action_names:
            n_configs *= card[name]
            if n_configs > limits.MAX_CONFIGS:
                over("configs", d, f"the action nodes up to '{name}' give {n_configs} action "
                     f"configurations, more than the limit of {limits.MAX_CONFIGS}",
                     "use fewer action nodes, or fewer states")
        else:
            n_hidden *= card[name]
        joint = n_evidence * n_configs * n_hidden
        if joint > limits.MAX_JOINT:
            over("joint", d, f"with node '{name}' the net has {joint} joint states (evidence x "
                 f"hidden x action), more than the limit of {limits.MAX_JOINT} that exact "
                 "inference is held to", "use fewer or coarser states and nodes")
        if "joint" not in reported and n_evidence * n_configs > limits.MAX_TABLE:
            over("table", d, f"with node '{name}' the compiled table has "
                 f"{n_evidence} x {n_configs} entries, more than the limit of {limits.MAX_TABLE}",
                 "use fewer or coarser abstract states, or fewer action nodes")
    return not reported


def _topological(ctx: Context, by_name: dict[str, ast.NodeDecl]) -> list[str] | None:
    """Kahn's algorithm, ties broken by source order; report a cycle if there is one."""
    indeg = {n: 0 for n in by_name}
    children: dict[str, list[str]] = {n: [] for n in by_name}
    for n, d in by_name.items():
        for p in d.parents:
            if p.name in by_name and p.name != n:
                indeg[n] += 1
                children[p.name].append(n)
    order = [n for n in by_name if indeg[n] == 0]
    i = 0
    while i < len(order):
        for c in children[order[i]]:
            indeg[c] -= 1
            if indeg[c] == 0:
                order.append(c)
        i += 1
    if len(order) == len(by_name):
        return order
    stuck = [n for n in by_name if indeg[n] > 0]
    cycle = _find_cycle(stuck, by_name)
    last = by_name[cycle[-2]]
    span = next(p.span for p in last.parents if p.name == cycle[-1])
    ctx.error("cycle among nodes: " + " -> ".join(reversed(cycle)), span,
              "an intuition net is a directed acyclic graph; remove one of these `given` links")
    return None


def _find_cycle(stuck: list[str], by_name: dict[str, ast.NodeDecl]) -> list[str]:
    """A cycle as [a, b, ..., a] following parent links, among nodes left by Kahn."""
    stuck_set = set(stuck)
    start = stuck[0]
    path = [start]
    seen = {start: 0}
    cur = start
    while True:
        nxt = next(p.name for p in by_name[cur].parents if p.name in stuck_set)
        if nxt in seen:
            return [*path[seen[nxt]:], nxt]
        seen[nxt] = len(path)
        path.append(nxt)
        cur = nxt


def _collect_rows(ctx: Context, d: ast.NodeDecl, states, parents, parent_states):
    """The node's keyed rows and its default row, each with its probabilities; None after
    reporting a malformed or duplicate row."""
    name = d.name.name
    default: tuple[ast.Row, tuple[float, ...]] | None = None
    ok = True
    keyed: dict[_Key, tuple[ast.Row, tuple[float, ...]]] = {}
    for row in d.rows:
        probs = _row_probs(ctx, row, d, states)
        if row.key is None:
            if default is not None:
                ctx.error(f"duplicate default row in node '{name}'", row.span,
                          f"the first default is at line {default[0].span.line}")
                ok = False
            elif probs is None:
                ok = False
                default = (row, ())
            else:
                default = (row, probs)
            continue
        key = _row_key(ctx, row, d, parents, parent_states)
        if key is None or probs is None:
            ok = False
        elif key in keyed:
            ctx.error(f"duplicate row {_key_text(row)} in node '{name}'", row.span,
                      f"the same parent states already have a row at line "
                      f"{keyed[key][0].span.line}")
            ok = False
        else:
            keyed[key] = (row, probs)
    return (keyed, default) if ok else None


def _cpt(ctx: Context, d: ast.NodeDecl, role: str) -> IntuitionNode | None:
    name = d.name.name
    states = ctx.symbols[name].states
    parents = tuple(p.name for p in d.parents)
    parent_states = [ctx.symbols[p].states for p in parents]
    collected = _collect_rows(ctx, d, states, parents, parent_states)
    if collected is None:
        return None
    keyed, default = collected
    best = _resolve_rows(ctx, d, keyed, parent_states)
    if best is None:
        return None
    table: list[tuple[float, ...]] = []
    lines: list[int] = []
    missing: list[tuple[int, ...]] = []
    for combo in radix.combos([len(s) for s in parent_states]):  # the table's row order
        row, probs = keyed[best[combo]] if combo in best else (default or (None, None))
        if row is None:
            missing.append(combo)
        else:
            table.append(probs)
            lines.append(row.span.line)
    if missing:
        shown = ", ".join(
            "(" + ", ".join(parent_states[i][s] for i, s in enumerate(c)) + ")"
            for c in missing[:4]) + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
        ctx.error(f"node '{name}' has no row for parent states {shown} and no default row",
                  d.name.span, "add those rows, or a `default: ...` row for the rest")
        return None
    if default is not None and len(best) == len(table):
        ctx.warning(f"the default row of node '{name}' is never used", default[0].span,
                    "every parent combination already has a row")
    return IntuitionNode(name, states, parents, tuple(table), role, tuple(lines), d.name.span)


def _resolve_rows(ctx: Context, d: ast.NodeDecl, keyed: dict[_Key, tuple],
                  parent_states: list[tuple[str, ...]]) -> dict[tuple[int, ...], _Key] | None:
    """Parent combination -> the key of the row that supplies it; None after an error.

    Each row is expanded over its wildcards, most named states first, so that a combination
    goes to the first (most specific) row that reaches it. The expansion's total size is
    checked against ``limits.MAX_CPT_WORK`` before it is done."""
    sizes = [len(s) for s in parent_states]
    work = sum(math.prod(sizes[i] for i, k in enumerate(key) if k is None) for key in keyed)
    if work > limits.MAX_CPT_WORK:
        ctx.error(f"the rows of node '{d.name.name}' cover {work} parent combinations in all "
                  f"(counting overlaps), more than the limit of {limits.MAX_CPT_WORK}",
                  d.name.span, "use fewer overlapping wildcard rows, or a default row")
        return None
    best: dict[tuple[int, ...], _Key] = {}
    reported: set[tuple[_Key, _Key]] = set()
    ok = True
    # Most specific first; among equals, source order (so the error names the later row).
    order = sorted(keyed, key=lambda k: (-_specificity(k), keyed[k][0].span))
    for key in order:
        spec = _specificity(key)
        axes = [range(sizes[i]) if k is None else (k,) for i, k in enumerate(key)]
        for combo in itertools.product(*axes):
            prev = best.get(combo)
            if prev is None:
                best[combo] = key
            elif _specificity(prev) == spec and (prev, key) not in reported:
                reported.add((prev, key))
                first, second = keyed[prev][0], keyed[key][0]
                shown = "(" + ", ".join(parent_states[i][s] for i, s in enumerate(combo)) + ")"
                ctx.error(f"rows {_key_text(first)} at {first.span.line}:{first.span.column} and "
                          f"{_key_text(second)} at {second.span.line}:{second.span.column} of "
                          f"node '{d.name.name}' both match {shown} with {spec} named "
                          f"state{'s' if spec != 1 else ''}", second.span,
                          "add a row for the combinations they share, or name more states in "
                          "one of them: the row with more named states wins")
                ok = False
    return best if ok else None


def _specificity(key: _Key) -> int:
    return sum(k is not None for k in key)


def _row_key(ctx: Context, row: ast.Row, d: ast.NodeDecl, parents: tuple[str, ...],
             parent_states: list[tuple[str, ...]]) -> _Key | None:
    assert row.key is not None
    if len(row.key) != len(parents):
        if not parents:
            hint = f"'{d.name.name}' has no parents: write its one row as `default: ...`"
        else:
            hint = "the key lists one state per parent, in order: (" + ", ".join(parents) + ")"
        ctx.error(f"row key {_key_text(row)} has {len(row.key)} "
                  f"entr{'y' if len(row.key) == 1 else 'ies'}, but node '{d.name.name}' has "
                  f"{len(parents)} parent{'s' if len(parents) != 1 else ''}", row.span, hint)
        return None
    key: list[int | None] = []
    for ident, parent, pstates in zip(row.key, parents, parent_states, strict=True):
        if ident.name == WILDCARD:
            key.append(None)
            continue
        if ident.name not in pstates:
            ctx.misspelt(f"'{ident.name}' is not a state of '{parent}'", ident.span, ident.name,
                         pstates, f"states of '{parent}': " + ", ".join(pstates))
            return None
        key.append(pstates.index(ident.name))
    return tuple(key)


def _row_probs(ctx: Context, row: ast.Row, d: ast.NodeDecl, states: tuple[str, ...]
               ) -> tuple[float, ...] | None:
    values = []
    ok = True
    for p in row.probs:
        v = ctx.constant(p, "probability")
        if v is None:
            ok = False
        elif v < 0:
            ctx.error(f"negative probability {fmt(v)}", p.span, "probabilities lie in [0, 1]")
            ok = False
        elif v > 1:
            ctx.error(f"probability {fmt(v)} is greater than 1", p.span,
                      "probabilities lie in [0, 1]")
            ok = False
        values.append(v)
    if len(row.probs) != len(states):
        ctx.error(f"row has {len(row.probs)} entr{'y' if len(row.probs) == 1 else 'ies'}, but "
                  f"node '{d.name.name}' has {len(states)} states ({', '.join(states)})",
                  row.span, "give one probability per state, in the order the states are listed")
        return None
    if not ok:
        return None
    total = math.fsum(values)
    if abs(total - 1.0) > SUM_TOLERANCE:
        ctx.error(f"row sums to {total:.6g}, not 1", row.span,
                  f"the probabilities of one row must add up to 1 (within {SUM_TOLERANCE:g})")
        return None
    return tuple(values)


def _key_text(row: ast.Row) -> str:
    assert row.key is not None
    return "(" + ", ".join(i.name for i in row.key) + ")"
