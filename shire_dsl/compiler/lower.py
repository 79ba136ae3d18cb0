"""Lowering: a checked intuition resolved into the IR the kernel computes (``lower``).

``lower`` keeps only what reaches an abstract state (dead observations and lets are
dropped), lowers every expression to the IR's typed :class:`~shire_dsl.compiler.ir.Expr`
(constants folded with the language's own ``fold``, names resolved to the values they
read), and gives every value its identifier (``names.user``).
"""

from __future__ import annotations

import math

from shire_dsl.compiler import names
from shire_dsl.compiler.ir import Expr, IntuitionIR
from shire_dsl.lang import ast
from shire_dsl.lang.errors import Span
from shire_dsl.lang.functions import CONSTANTS, fold
from shire_dsl.lang.model import AbstractState, CheckedIntuition


def names_in(expr: ast.Expr | None) -> set[str]:
    """The variable names an expression reads (constants such as ``pi`` excluded)."""
    out: set[str] = set()

    def walk(e: ast.Expr | None) -> None:
        if e is None:
            return
        if isinstance(e, ast.Name):
            if e.id not in CONSTANTS:
                out.add(e.id)
        elif isinstance(e, ast.Unary):
            walk(e.operand)
        elif isinstance(e, ast.Binary):
            walk(e.left)
            walk(e.right)
        elif isinstance(e, ast.Call):
            for a in e.args:
                walk(a)

    walk(expr)
    return out


def state_reads(state: AbstractState) -> set[str]:
    if state.kind == "cases":
        out: set[str] = set()
        for _, cond in state.cases:
            out |= names_in(cond)
        return out
    return names_in(state.value)


def _const(value: float, dtype: str, source: ast.Expr) -> Expr:
    return Expr("const", (), dtype, source.span, float(value), None, source)


def _num(v: float) -> ast.Number:
    return ast.Number(float(v), repr(float(v)))


_SOFT_COMPARISONS = ("<", "<=", ">", ">=")


def lower_expr(e: ast.Expr, bool_names: frozenset[str] | set[str],
               constants: dict[str, Expr] | None = None, soft: bool = False) -> Expr:
    """``e`` as IR: constant sub-expressions folded (``lang.functions.fold``), ``and``/``or``
    with a constant side decided, ``where``/``select`` with a constant selector resolved.
    ``bool_names``: the lets of type bool (references to them are ``bool``); ``constants``:
    lets already lowered to a constant (references to them fold).

    ``soft``: ``e`` is the condition of a soft state, where ``a < b`` means a sigmoid
    membership even between constants: its ``not``/``and``/``or`` and ``< <= > >=`` nodes
    stay (their operands are lowered as usual) and bool lets stay references, which the
    code generator expands softly."""
    constants = constants or {}

    def sub(x: ast.Expr) -> Expr:
        return lower_expr(x, bool_names, constants)

    kept = _soft_node(e, bool_names, constants) if soft else None
    if kept is not None:
        return kept
    if isinstance(e, ast.Number):
        return _const(e.value, "num", e)
    if isinstance(e, ast.Name):
        if e.id in CONSTANTS:
            return _const(CONSTANTS[e.id], "num", e)
        if e.id in constants:
            return _const(constants[e.id].value, constants[e.id].dtype, e)
        return Expr("ref", (), "bool" if e.id in bool_names else "num", e.span, name=e.id, source=e)
    if isinstance(e, ast.Unary):
        x = sub(e.operand)
        if x.is_const:
            return _const(fold(ast.Unary(e.op, _num(x.value))), x.dtype, e)
        if e.op == "+":
            return x
        return Expr("neg" if e.op == "-" else "not", (x,), "num" if e.op == "-" else "bool",
                    e.span, source=e)
    if isinstance(e, ast.Binary):
        a, b = sub(e.left), sub(e.right)
        op = e.op
        dtype = "bool" if op in ast.COMPARISON_OPS or op in ast.LOGICAL_OPS else "num"
        if a.is_const and b.is_const:
            return _const(fold(ast.Binary(op, _num(a.value), _num(b.value))), dtype, e)
        if op in ast.LOGICAL_OPS:
            const, other = (a, b) if a.is_const else (b, a)
            if const.is_const:  # decided now, or the other side
                truth = bool(const.value)
                if op == "and":
                    return other if truth else _const(0.0, "bool", e)
                return _const(1.0, "bool", e) if truth else other
        return Expr(op, (a, b), dtype, e.span, source=e)
    if isinstance(e, ast.Call):
        return _lower_call(e, tuple(sub(a) for a in e.args))
    raise AssertionError(e)  # pragma: no cover


def _lower_call(e: ast.Call, args: tuple[Expr, ...]) -> Expr:
    """A call with its arguments lowered: folded, or ``where``/``select`` resolved, where
    what decides it is constant."""
    name = e.func.name
    if all(a.is_const for a in args) and name != "where":
        return _const(fold(ast.Call(e.func, tuple(_num(a.value) for a in args))), "num", e)
    if name == "where" and args[0].is_const:
        return args[1] if args[0].value else args[2]
    if name == "select" and args[0].is_const:
        i = args[0].value
        if not math.isfinite(i):
            return _const(math.nan, "num", e)
        return args[1:][min(max(round(i), 0), len(args) - 2)]
    return Expr(name, args, "num", e.span, source=e)


def _membership(value: float) -> Expr:
    return Expr("const", (), "num", None, float(value))


def _sigmoid(z: float) -> float:
    if math.isnan(z):
        return math.nan
    return 1 / (1 + math.exp(-z)) if z >= 0 else math.exp(z) / (1 + math.exp(z))


def soft_membership(e: Expr, softness: Expr, lets: dict[str, Expr]) -> Expr:
    """A soft-lowered condition (``lower_expr(..., soft=True)``) as a membership expression
    in [0, 1]: ``a < b`` is ``sigmoid((b - a) / softness)``, ``not x`` is ``1 - x``, ``and``
    a product, ``or`` ``a + b - a * b``; ``==``, ``!=`` and other bool values stay hard (0
    or 1, op ``float``). ``lets``: the bool lets as soft conditions. Constant sides fold."""
    if e.op == "ref" and e.name in lets:
        return soft_membership(lets[e.name], softness, lets)
    if e.op == "not":
        x = soft_membership(e.args[0], softness, lets)
        return _membership(1.0 - x.value) if x.is_const else Expr("-", (_ONE, x), span=e.span)
    if e.op in ast.LOGICAL_OPS:
        a, b = (soft_membership(side, softness, lets) for side in e.args)
        return _soft_logic(e.op, a, b, e.span)
    if e.op in _SOFT_COMPARISONS:
        lo, hi = e.args if e.op in ("<", "<=") else e.args[::-1]
        if lo.is_const and hi.is_const:  # softened like any comparison, folded now
            return _membership(_sigmoid((hi.value - lo.value) / softness.value))
        z = Expr("/", (Expr("-", (hi, lo), span=e.span), softness), span=e.span)
        return Expr("sigmoid", (z,), span=e.span, source=e.source)
    if e.is_const:
        return _membership(float(bool(e.value)))
    return Expr("float", (e,), span=e.span, source=e.source)


_ONE = Expr("const", (), "num", None, 1.0, source=ast.Number(1.0, "1"))


def _soft_logic(op: str, a: Expr, b: Expr, span: Span | None) -> Expr:
    if a.is_const and b.is_const:
        x, y = a.value, b.value
        return _membership(x * y if op == "and" else x + y - x * y)
    const, other = (a, b) if a.is_const else (b, a)
    if const.is_const and op == "and":
        if const.value in (0.0, 1.0):
            return other if const.value == 1.0 else _membership(0.0)
    elif const.is_const and const.value in (0.0, 1.0):
        return _membership(1.0) if const.value == 1.0 else other
    a, b = (const, other) if const.is_const else (a, b)
    if op == "and":
        return Expr("*", (a, b), span=span)
    # The same two nodes are read twice: the printer binds them to names once.
    return Expr("-", (Expr("+", (a, b), span=span), Expr("*", (a, b), span=span)), span=span)


def _soft_node(e: ast.Expr, bool_names, constants: dict[str, Expr]) -> Expr | None:
    """The node a soft condition keeps (not, and, or, a soft comparison, a bool let), or
    None where ``e`` lowers as usual."""
    def cond(x: ast.Expr) -> Expr:
        return lower_expr(x, bool_names, constants, soft=True)

    def sub(x: ast.Expr) -> Expr:
        return lower_expr(x, bool_names, constants)

    if isinstance(e, ast.Name) and e.id in bool_names:
        return Expr("ref", (), "bool", e.span, name=e.id, source=e)
    if isinstance(e, ast.Unary) and e.op == "not":
        return Expr("not", (cond(e.operand),), "bool", e.span, source=e)
    if isinstance(e, ast.Binary) and e.op in ast.LOGICAL_OPS:
        return Expr(e.op, (cond(e.left), cond(e.right)), "bool", e.span, source=e)
    if isinstance(e, ast.Binary) and e.op in _SOFT_COMPARISONS:
        return Expr(e.op, (sub(e.left), sub(e.right)), "bool", e.span, source=e)
    return None


def lower(checked: CheckedIntuition) -> IntuitionIR:
    """Resolve a checked intuition into the kernel's IR."""
    # Walk back from the abstract states to the lets and observations they need.
    needed: set[str] = set()
    for s in checked.states:
        needed |= state_reads(s)
    let_by_name = {v.name: v for v in checked.lets}
    for let in reversed(checked.lets):  # a let can only read names declared before it
        if let.name in needed:
            needed |= names_in(let.expr)
    observations = tuple(o for o in checked.observations if o.name in needed)
    lets = tuple(v for v in checked.lets if v.name in needed and v.name in let_by_name)

    idents: dict[str, str] = {}
    for o in checked.observations:
        idents[o.name] = names.user(o.name, names.OBSERVATION)
    for v in checked.lets:
        idents[v.name] = names.user(v.name, names.LET)
    for s in checked.states:
        idents[s.name] = names.user(s.name, names.STATE)
    for n in checked.nodes:
        idents[n.name] = names.user(n.name, names.NODE)

    bools = {v.name for v in checked.lets if v.type == "bool"}
    let_exprs: dict[str, Expr] = {}
    constants: dict[str, Expr] = {}  # lets that fold to a constant: their readers fold too
    for v in checked.lets:  # every let (the reference evaluator shows dead ones too)
        x = let_exprs[v.name] = lower_expr(v.expr, bools, constants)
        if x.is_const:
            constants[v.name] = x
    state_inputs = {s.name: lower_expr(s.value, bools, constants) for s in checked.states
                    if s.kind != "cases" and s.value is not None}
    case_conditions = {
        s.name: tuple((i, None if c is None else lower_expr(c, bools, constants, s.softness is not None))
                      for i, c in s.cases)
        for s in checked.states if s.kind == "cases"}
    any_soft = any(s.softness is not None for s in checked.states)
    soft_lets = {v.name: lower_expr(v.expr, bools, constants, soft=True)
                 for v in checked.lets if v.type == "bool" and any_soft}

    edge_sources, softness_sources = _sources(checked)
    case_memberships = _case_memberships(checked, case_conditions, soft_lets, softness_sources)
    by_name = {n.name: n for n in checked.nodes}
    return IntuitionIR(
        checked=checked,
        observations=observations,
        lets=lets,
        states=checked.states,
        nodes=checked.nodes,
        action_nodes=tuple(by_name[a] for a in checked.action_nodes),
        idents=idents,
        let_exprs=let_exprs,
        state_inputs=state_inputs,
        case_conditions=case_conditions,
        soft_lets=soft_lets,
        case_memberships=case_memberships,
        edge_sources=edge_sources,
        softness_sources=softness_sources,
    )


def _sources(checked: CheckedIntuition) -> tuple[dict[str, tuple[ast.Expr, ...]], dict[str, ast.Expr]]:
    """Per state, its edges and softness as the author wrote them (from the parse tree;
    as numbers where the intuition was built without one)."""
    decls = {item.name.name: item for item in (checked.tree.items if checked.tree else ())
             if isinstance(item, ast.StateDecl)}
    edges: dict[str, tuple[ast.Expr, ...]] = {}
    softness: dict[str, ast.Expr] = {}
    for s in checked.states:
        d = decls.get(s.name)
        enc = d.encoder if d is not None else None
        written = ((enc.at,) if isinstance(enc, ast.Threshold) else
                   enc.edges if isinstance(enc, ast.Bins) else None)
        if s.kind != "cases":
            ok = written is not None and len(written) == len(s.edges)
            edges[s.name] = tuple(written) if ok else tuple(_num(v) for v in s.edges)
        if s.softness is not None:
            softness[s.name] = d.softness if d is not None and d.softness else _num(s.softness)
    return edges, softness


def _case_memberships(checked: CheckedIntuition, conditions, soft_lets, softness_sources):
    out = {}
    for s in checked.states:
        if s.kind == "cases" and s.softness is not None:
            t = Expr("const", (), "num", None, float(s.softness), source=softness_sources[s.name])
            out[s.name] = tuple((i, None if c is None else soft_membership(c, t, soft_lets))
                                for i, c in conditions[s.name])
    return out
