"""The canonical text of an intuition: ``shire fmt``.

Layout is fixed (two-space indent, one declaration per line, one CPT row or action per
line, minimal parentheses); numbers keep the text they were written with, and comments
stay with the line they were on (the lexer hands them over while parsing: the COMMENT
terminal's callback). ``parse(format_source(x)) == parse(x)`` for every file that parses.
"""

from __future__ import annotations

from dataclasses import dataclass

from shire_dsl.lang import ast
from shire_dsl.lang.limits import BOM
from shire_dsl.lang.parser import Comment, parse_with_comments

INDENT = "  "

# Binding strength, loosest first; mirrors the grammar.
_PREC = {"or": 1, "and": 2, "not": 3, "<": 4, "<=": 4, ">": 4, ">=": 4, "==": 4, "!=": 4,
         "+": 5, "-": 5, "*": 6, "/": 6}
_UNARY = 7
_ATOM = 8


def expr_text(e: ast.Expr) -> str:
    """An expression with the fewest parentheses that keep its tree."""
    return _expr(e)[0]


def _expr(e: ast.Expr) -> tuple[str, int]:
    if isinstance(e, ast.Number):
        return e.text, _ATOM
    if isinstance(e, ast.Name):
        return e.id, _ATOM
    if isinstance(e, ast.Call):
        return f"{e.func.name}({', '.join(expr_text(a) for a in e.args)})", _ATOM
    if isinstance(e, ast.Unary):
        if e.op == "not":
            text, p = _expr(e.operand)
            return f"not {_paren(text, p, _PREC['not'])}", _PREC["not"]
        text, p = _expr(e.operand)
        return f"{e.op}{_paren(text, p, _UNARY)}", _UNARY
    if isinstance(e, ast.Binary):
        prec = _PREC[e.op]
        lt, lp = _expr(e.left)
        rt, rp = _expr(e.right)
        if prec == 4:  # comparisons do not chain: both sides must bind tighter
            left, right = _paren(lt, lp, prec + 1), _paren(rt, rp, prec + 1)
        else:  # left-associative: the right side must bind strictly tighter
            left, right = _paren(lt, lp, prec), _paren(rt, rp, prec + 1)
        return f"{left} {e.op} {right}", prec
    raise AssertionError(e)  # pragma: no cover


def _paren(text: str, prec: int, need: int) -> str:
    return text if prec >= need else f"({text})"


def _string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace(
        "\t", "\\t") + '"'


def env_with_text(kwargs: tuple[ast.EnvKwarg, ...]) -> str:
    """The header's `` with a = 1, b = "x"`` clause ('' when there is none)."""
    if not kwargs:
        return ""
    return " with " + ", ".join(
        f"{k.name.name} = {_string(k.text) if k.kind == 'string' else k.text}" for k in kwargs)


@dataclass
class _Line:
    src_line: int  # where it came from (0: synthetic)
    depth: int
    text: str
    blank_before: bool = False


def _items(tree: ast.IntuitionFile, source: str) -> list[_Line]:
    lines: list[_Line] = [_Line(tree.span.line, 0,
                                f"intuition {tree.name.name} for {_string(tree.env_id)}"
                                f"{env_with_text(tree.env_kwargs)} {{")]
    src_lines = source.splitlines()
    prev: ast.Item | None = None
    for item in tree.items:
        blank = prev is not None and (
            type(item) is not type(prev) or _blank_between(src_lines, prev.span.end_line,
                                                           item.span.line))
        start = len(lines)
        lines += _item(item)
        lines[start].blank_before = blank
        prev = item
    lines.append(_Line(tree.end_span.line, 0, "}"))
    return lines


def _blank_between(src_lines: list[str], end: int, start: int) -> bool:
    return any(not src_lines[i - 1].strip() for i in range(end + 1, start) if 0 < i <= len(src_lines))


def _item(item: ast.Item) -> list[_Line]:
    at = item.span.line
    if isinstance(item, ast.Description):
        return [_Line(at, 1, f"description {_string(item.text)}")]
    if isinstance(item, ast.ObserveIndex):
        parts = ", ".join(f"{b.name.name} = obs[{b.index.text}]" for b in item.bindings)
        return [_Line(at, 1, f"observe {parts}")]
    if isinstance(item, ast.ObserveDecode):
        names = ", ".join(n.name for n in item.names)
        radices = ", ".join(r.text for r in item.radices)
        return [_Line(at, 1, f"observe ({names}) = decode(obs, [{radices}])")]
    if isinstance(item, ast.Let):
        return [_Line(at, 1, f"let {item.name.name} = {expr_text(item.value)}")]
    if isinstance(item, ast.StateDecl):
        return _state(item)
    if isinstance(item, ast.NodeDecl):
        return _node(item)
    if isinstance(item, ast.ActionsDiscrete):
        out = [_Line(at, 1, "actions discrete {")]
        for e in item.entries:
            parts = ", ".join(f"{a.node.name}={a.state.name}" for a in e.assignments)
            out.append(_Line(e.span.line, 2, f"{e.index.text}: {parts}"))
        return [*out, _Line(item.span.end_line, 1, "}")]
    if isinstance(item, ast.ActionsBox):
        out = [_Line(at, 1, "actions box {")]
        for e in item.entries:
            out.append(_Line(e.span.line, 2, f"{e.dim.text}: {e.node.name if e.node else 'free'}"))
        return [*out, _Line(item.span.end_line, 1, "}")]
    if isinstance(item, ast.LossDecl):
        parts = [f"loss {item.kind}"]
        if item.margin is not None:
            parts.append(f"margin {expr_text(item.margin)}")
        if item.weights:
            parts.append("weight " + ", ".join(
                f"{w.node.name} {expr_text(w.value)}" for w in item.weights))
        if item.coef is not None:
            parts.append(f"coef {expr_text(item.coef)}")
        if item.schedule is not None:
            value = f" {expr_text(item.schedule_value)}" if item.schedule_value is not None else ""
            if item.schedule_window is not None:
                value += f" over {expr_text(item.schedule_window)} episodes"
            parts.append(f"schedule {item.schedule}{value}")
        if item.trust is not None:
            parts.append(" ".join([f"trust {item.trust}", *(
                f"{t.key} {expr_text(t.value)}" for t in item.trust_settings)]))
        return [_Line(at, 1, " ".join(parts))]
    if isinstance(item, ast.GuideDecl):
        return [_Line(at, 1, f"guide {guide_text(item)}")]
    raise AssertionError(item)  # pragma: no cover


def guide_text(decl: ast.GuideDecl) -> str:
    """A guide clause after its keyword, as written: ``prior beta 2.0 + rollin``."""
    return " + ".join(" ".join([t.kind.name, *(f"{o.name.name} {o.value.text}" for o in t.options)])
                      for t in decl.terms)


def _state(item: ast.StateDecl) -> list[_Line]:
    head = f"state {item.name.name} {{{', '.join(s.name for s in item.states)}}} = "
    soft = f" softness {expr_text(item.softness)}" if item.softness is not None else ""
    enc = item.encoder
    if isinstance(enc, ast.Threshold):
        return [_Line(item.span.line, 1,
                      f"{head}threshold({expr_text(enc.value)}, {expr_text(enc.at)}){soft}")]
    if isinstance(enc, ast.Bins):
        edges = ", ".join(expr_text(e) for e in enc.edges)
        return [_Line(item.span.line, 1, f"{head}bins({expr_text(enc.value)}, [{edges}]){soft}")]
    out = [_Line(item.span.line, 1, f"{head}cases {{")]
    for c in enc.cases:
        cond = "otherwise" if c.condition is None else f"if {expr_text(c.condition)}"
        out.append(_Line(c.span.line, 2, f"{c.state.name} {cond}"))
    return [*out, _Line(enc.span.end_line, 1, f"}}{soft}")]


def _node(item: ast.NodeDecl) -> list[_Line]:
    given = f" given {', '.join(p.name for p in item.parents)}" if item.parents else ""
    out = [_Line(item.span.line, 1,
                 f"node {item.name.name} {{{', '.join(s.name for s in item.states)}}}{given} {{")]
    for r in item.rows:
        if r.key is None:
            key = "default"
        elif len(r.key) == 1 and len(item.parents) == 1:
            key = r.key[0].name
        else:
            key = "(" + ", ".join(k.name for k in r.key) + ")"
        out.append(_Line(r.span.line, 2, f"{key}: {', '.join(expr_text(p) for p in r.probs)}"))
    return [*out, _Line(item.span.end_line, 1, "}")]


def format_tree(tree: ast.IntuitionFile, source: str = "",
                comments: tuple[Comment, ...] | None = None) -> str:
    """Canonical text for ``tree``, with ``comments`` (as ``parse_with_comments`` gives
    them; by default, those of ``source``) placed by the lines they were on."""
    source = source.removeprefix(BOM)
    if comments is None:
        comments = parse_with_comments(source)[1] if source else ()
    src_lines = source.splitlines()
    lines = _items(tree, source)
    # A trailing comment goes to the last output line made from its source line.
    last_for_line: dict[int, int] = {}
    for i, ln in enumerate(lines):
        last_for_line[ln.src_line] = i
    trailing: dict[int, list[str]] = {}
    leading: list[Comment] = []
    for c in comments:
        own_line = not src_lines[c.line - 1][:c.column - 1].strip()
        if not own_line and c.line in last_for_line:
            trailing.setdefault(last_for_line[c.line], []).append(c.text)
        else:
            leading.append(c)
    out: list[str] = []
    k = 0
    for i, ln in enumerate(lines):
        pending = []
        while k < len(leading) and leading[k].line < ln.src_line:
            pending.append(leading[k])
            k += 1
        if ln.blank_before and out:
            out.append("")
        # Closing braces keep the inner comments at the inner indent.
        depth = ln.depth + 1 if ln.text.startswith("}") else ln.depth
        out += [INDENT * depth + c.text for c in pending]
        text = INDENT * ln.depth + ln.text
        if i in trailing:
            text += "  " + "  ".join(trailing[i])
        out.append(text)
    out += [c.text for c in leading[k:]]
    return "\n".join(out) + "\n"


def format_source(text: str, file: str = "<input>") -> str:
    """Parse ``text`` and return its canonical form (raises ``ShireError`` on syntax errors)."""
    tree, comments = parse_with_comments(text, file)
    return format_tree(tree, text, comments)
