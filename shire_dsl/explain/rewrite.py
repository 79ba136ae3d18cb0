"""A suggested split written into the ``.intuit`` text: a new two-state ``state`` and, in each
action node that holds the row, two rows in its place (the row as it was on the side where
following it helped, no opinion on the other). The result is canonical: ``shire fmt``
leaves it as it is.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from shire_dsl.explain.splits import RowSuggestion
from shire_dsl.lang import ast
from shire_dsl.lang.errors import Span
from shire_dsl.lang.format import format_tree
from shire_dsl.lang.parser import parse_with_comments

_SYNTHETIC = Span(0, 0, 0, 0)  # new lines carry no source line: no comment attaches to them


def _number(v: float) -> ast.Expr:
    text = np.format_float_positional(abs(v), trim="-")
    num = ast.Number(abs(v), text, _SYNTHETIC)
    return ast.Unary("-", num, _SYNTHETIC) if v < 0 else num


def _uniform(k: int) -> tuple[ast.Expr, ...]:
    """k equal probabilities, as short as they can be written exactly (0.5, or 1 / 3)."""
    text = repr(1.0 / k)
    if len(text) <= 6:
        return tuple(ast.Number(1.0 / k, text, _SYNTHETIC) for _ in range(k))
    one, kk = ast.Number(1.0, "1", _SYNTHETIC), ast.Number(float(k), str(k), _SYNTHETIC)
    return tuple(ast.Binary("/", one, kk, _SYNTHETIC) for _ in range(k))


def _fresh(tree: ast.IntuitionFile, base: str) -> str:
    """``base``, or ``base_2``, ``base_3``...: a name the file does not use yet."""
    used: set[str] = set()
    for item in tree.items:
        if isinstance(item, ast.ObserveIndex):
            used |= {b.name.name for b in item.bindings}
        elif isinstance(item, ast.ObserveDecode):
            used |= {n.name for n in item.names}
        elif isinstance(item, ast.Let | ast.StateDecl | ast.NodeDecl):
            used.add(item.name.name)
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    return name


def _applied_row(item: ast.NodeDecl, key: tuple[str, ...], line: int) -> ast.Row:
    """The row of ``item`` that supplies ``key`` (the checker's ``row_lines`` says on which
    line; of the rows on it, the matching one with the most named states)."""
    def matches(r: ast.Row) -> bool:
        return r.key is None or all(k.name in ("_", s) for k, s in zip(r.key, key, strict=True))

    rows = [r for r in item.rows if r.span.line == line and matches(r)]
    return max(rows, key=lambda r: -1 if r.key is None else sum(k.name != "_" for k in r.key))


def _split_node(checked: Any, item: ast.NodeDecl, state_of: dict[str, str], new: str,
                helped_below: bool) -> ast.NodeDecl | None:
    """``item`` with ``new`` as its last parent: its rows as they were for either state of
    ``new`` (``_``), and for the split row the row's distribution on the side where
    following helped and a uniform one on the other. None: the node says nothing in the
    row (uniform there). The caller makes sure that its parents are the row's states."""
    node = checked.node(item.name.name)
    key = tuple(state_of[p.name] for p in item.parents)
    r = checked.row_index(node.name, {p.name: checked.state(p.name).states.index(s)
                                      for p, s in zip(item.parents, key, strict=True)})
    probs = node.table[r]
    if max(probs) - min(probs) < 1e-9:
        return None
    src = _applied_row(item, key, node.row_lines[r])
    wild = ast.Ident("_", _SYNTHETIC)
    ids = tuple(ast.Ident(s, _SYNTHETIC) for s in key)
    sides = (ast.Ident("below", _SYNTHETIC), ast.Ident("above", _SYNTHETIC))
    keep, flat = src.probs, _uniform(len(item.states))
    new_rows = tuple(ast.Row((*ids, s), p, _SYNTHETIC)
                     for s, p in zip(sides, (keep, flat) if helped_below else (flat, keep),
                                     strict=True))
    rows: list[ast.Row] = []
    exact = src.key is not None and all(k.name != "_" for k in src.key)
    for row in item.rows:
        if row is src and exact:  # wholly replaced by the two new rows
            rows += new_rows
            continue
        rows.append(row if row.key is None else replace(row, key=(*row.key, wild)))
        if row is src:
            rows += new_rows
    return replace(item, parents=(*item.parents, ast.Ident(new, _SYNTHETIC)), rows=tuple(rows))


def refine_source(checked: Any, s: RowSuggestion) -> tuple[str, str, list[str], list[str]]:
    """The file's text with suggestion ``s`` applied (canonical: ``shire fmt`` leaves it as it
    is), the new state's name, the nodes that changed, and the action nodes left alone
    because they read another node or only some of the row's states (splitting those
    would reach other rows too)."""
    tree, comments = parse_with_comments(checked.source, checked.file)
    state_of = dict(zip([st.name for st in checked.states], s.names, strict=True))
    new = _fresh(tree, f"{s.value}_side")
    helped_below = s.below is not None and s.below.gap > 0
    items, changed, skipped, last_state = list(tree.items), [], [], -1
    for i, item in enumerate(items):
        if isinstance(item, ast.StateDecl):
            last_state = i
        elif isinstance(item, ast.NodeDecl) and item.name.name in checked.action_nodes:
            if sorted(p.name for p in item.parents) != sorted(state_of):
                if item.parents:
                    skipped.append(item.name.name)
                continue
            split = _split_node(checked, item, state_of, new, helped_below)
            if split is not None:
                items[i] = split
                changed.append(item.name.name)
    decl = ast.StateDecl(ast.Ident(new, _SYNTHETIC),
                         (ast.Ident("below", _SYNTHETIC), ast.Ident("above", _SYNTHETIC)),
                         ast.Threshold(ast.Name(s.value, _SYNTHETIC), _number(s.threshold),
                                       _SYNTHETIC), None, _SYNTHETIC)
    items.insert(last_state + 1, decl)
    text = format_tree(replace(tree, items=tuple(items)), checked.source, comments)
    return text, new, changed, skipped


def snippet(text: str, state: str, nodes: list[str]) -> str:
    """The lines of ``text`` to paste: the new state's line and the changed nodes' blocks."""
    lines = text.splitlines()
    out = [ln for ln in lines if ln.strip().startswith(f"state {state} ")]
    for name in nodes:
        start = next(i for i, ln in enumerate(lines) if ln.strip().startswith(f"node {name} "))
        indent = lines[start][: len(lines[start]) - len(lines[start].lstrip())]
        end = next(i for i in range(start + 1, len(lines)) if lines[i] == indent + "}")
        out += ["", *lines[start:end + 1]]
    return "\n".join(out)
