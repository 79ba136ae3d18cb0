"""Text views of a compiled intuition, for ``shire inspect``: the graph (plain or DOT),
each CPT as a table with state names, and the compiled table q(c | e)."""

from __future__ import annotations

import re

from shire_dsl.compiler.ir import IntuitionIR
from shire_dsl.lang.format import expr_text
from shire_dsl.lang.guidance import format_guide
from shire_dsl.lang.model import AbstractState, BoxActionMap


def _num(v: float) -> str:
    return f"{v:g}"


def encoder_text(s: AbstractState) -> str:
    if s.kind == "threshold":
        text = f"threshold({expr_text(s.value)}, {_num(s.edges[0])})"
    elif s.kind == "bins":
        text = f"bins({expr_text(s.value)}, [{', '.join(_num(e) for e in s.edges)}])"
    else:
        parts = [f"{s.states[i]} if {expr_text(c)}" if c is not None else f"{s.states[i]} otherwise"
                 for i, c in s.cases]
        text = "cases { " + "; ".join(parts) + " }"
    if s.softness is not None:
        text += f" softness {_num(s.softness)}"
    return text


def graph_text(ir: IntuitionIR) -> str:
    ck = ir.checked
    out = [f"intuition {ir.name} for {ir.env_id}  ({ck.env.describe_obs()} observations, "
           f"{ck.env.describe_actions()} actions)"]
    if ck.description:
        out.append(f"  {ck.description}")
    out.append("")
    out.append("observations:")
    for o in ck.observations:
        used = "" if o in ir.observations else "  (unused)"
        where = f"obs[{o.index}]" if o.index is not None else (
            f"digit {o.digit} of decode {list(o.radices)}")
        out.append(f"  {o.name} = {where}{used}")
    if ck.lets:
        out.append("lets:")
        for v in ck.lets:
            used = "" if v in ir.lets else "  (unused)"
            out.append(f"  {v.name} = {expr_text(v.expr)}{used}")
    out.append("abstract states (evidence):")
    for s in ir.states:
        out.append(f"  {s.name} {{{', '.join(s.states)}}} = {encoder_text(s)}")
    out.append("nodes (topological order):")
    for n in ir.nodes:
        given = f" given {', '.join(n.parents)}" if n.parents else ""
        out.append(f"  {n.name} {{{', '.join(n.states)}}}{given}  [{n.role}]")
    out.append("edges:")
    for n in ir.nodes:
        for p in n.parents:
            out.append(f"  {p} -> {n.name}")
    out.append("actions:")
    amap = ck.action_map
    if isinstance(amap, BoxActionMap):
        for d, node in enumerate(amap.dims):
            out.append(f"  dim {d}: " + (f"sign of {node}" if node else "free"))
    else:
        for a in range(ir.n_actions):
            out.append(f"  {ir.action_label(a)}")
    loss = ck.loss
    weights = ", ".join(f"{n} {_num(w)}" for n, w in loss.weights)
    schedule = loss.schedule + (f" {_num(loss.schedule_value)}" if loss.schedule_value is not None
                                else "")
    if loss.schedule_window is not None:
        schedule += f" over {loss.schedule_window} episodes"
    margin = f" margin {_num(loss.margin)}" if loss.kind == "hinge" else ""
    out.append(f"loss: {loss.kind}{margin} weight {weights}, coef {_num(loss.coef)}, "
               f"schedule {schedule}")
    out.append(f"guide: {format_guide(ck.guide) if ck.guide is not None else '(default)'}")
    out.append(f"sizes: {ir.n_evidence} evidence combinations x {ir.n_configs} action "
               "configurations")
    return "\n".join(out)


def _dot_id(name: str, *lines: str) -> str:
    """A quoted DOT id; extra ``lines`` follow on new lines (a DOT ``\\n`` escape)."""
    escape = lambda t: re.sub(r'(["\\])', r"\\\1", t)  # noqa: E731
    return '"' + "\\n".join(escape(t) for t in (name, *lines)) + '"'


def graph_dot(ir: IntuitionIR) -> str:
    """The intuition net for Graphviz: evidence as ellipses, hidden nodes as boxes, action
    nodes as double-bordered boxes."""
    out = [f"digraph {_dot_id(ir.name)} {{", "  rankdir=TB;"]
    for s in ir.states:
        label = _dot_id(s.name, "{" + ", ".join(s.states) + "}")
        out.append(f"  {_dot_id(s.name)} [shape=ellipse, style=filled, fillcolor=lightgrey, "
                   f"label={label}];")
    for n in ir.nodes:
        label = _dot_id(n.name, "{" + ", ".join(n.states) + "}")
        extra = ", peripheries=2" if n.role == "action" else ", style=dashed"
        out.append(f"  {_dot_id(n.name)} [shape=box{extra}, label={label}];")
    for n in ir.nodes:
        for p in n.parents:
            out.append(f"  {_dot_id(p)} -> {_dot_id(n.name)};")
    out.append("}")
    return "\n".join(out)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    fmt = lambda r: "  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return [fmt(header).rstrip(), "  " + "  ".join("-" * w for w in widths),
            *[fmt(r).rstrip() for r in rows]]


def cpt_text(ir: IntuitionIR, max_rows: int = 512) -> str:
    ck = ir.checked
    out = []
    for n in ir.nodes:
        given = f" given {', '.join(n.parents)}" if n.parents else ""
        out.append(f"node {n.name}{given}  [{n.role}]")
        header = [*n.parents, *n.states, "line"]
        rows = []
        for r, probs in enumerate(n.table[:max_rows]):
            digits = ck.row_digits(n.name, r)
            names = [ck.state(p).states[d] if any(s.name == p for s in ck.states)
                     else ck.node(p).states[d] for p, d in zip(n.parents, digits, strict=True)]
            line = str(n.row_lines[r]) if n.row_lines else ""
            rows.append([*names, *(f"{p:.4g}" for p in probs), line])
        out += _table(header, rows)
        if len(n.table) > max_rows:
            out.append(f"  ... {len(n.table) - max_rows} more rows")
        out.append("")
    return "\n".join(out).rstrip()


WIDE = 12  # more configurations than this: each row lists its largest entries instead


def table_text(ir: IntuitionIR, table, max_rows: int = 512) -> str:
    """The compiled table: each evidence combination -> q over action configurations."""
    out = ["compiled table q(c | e): rows are evidence combinations, columns action configurations"]
    wide = ir.n_configs > WIDE
    configs = [ir.config_label(c) for c in range(ir.n_configs)]
    if ir.is_box_action:
        acts = {c: "" for c in range(ir.n_configs)}
    else:
        acts = {c: "" for c in range(ir.n_configs)}
        for a, c in enumerate(ir.action_configs):
            acts[c] = (acts[c] + "," if acts[c] else "") + str(a)
    out.append("configurations:")
    for c, label in enumerate(configs):
        via = f"  (env action {acts[c]})" if acts[c] else ("" if ir.is_box_action
                                                         else "  (no env action)")
        out.append(f"  c{c}: {label}{via}")
    header = ["evidence", *(["largest entries"] if wide else [f"c{c}" for c in range(ir.n_configs)]),
              "preferred"]
    rows = []
    for e in range(min(ir.n_evidence, max_rows)):
        q = [float(x) for x in table[e]]
        if ir.is_box_action:
            signs = []
            for k, node in enumerate(ir.action_nodes):
                up = sum(q[c] for c in range(ir.n_configs) if ir.config_digits(c)[k] == 1)
                signs.append(f"{node.name}{'+' if up > 0.5 else '-' if up < 0.5 else '?'}")
            pref = " ".join(signs)
        else:
            scores = [q[c] for c in ir.action_configs]
            pref = str(max(range(ir.n_actions), key=scores.__getitem__))
        if wide:
            top = sorted(range(ir.n_configs), key=lambda c: -q[c])[:5]
            cells = [", ".join(f"c{c} {q[c]:.4f}" for c in top)]
        else:
            cells = [f"{x:.4f}" for x in q]
        rows.append([ir.evidence_label(e), *cells, pref])
    out += _table(header, rows)
    if ir.n_evidence > max_rows:
        out.append(f"  ... {ir.n_evidence - max_rows} more rows")
    return "\n".join(out)
