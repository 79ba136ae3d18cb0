"""Pass 2, types: every run-time expression is a number or a condition, and every
abstract state's encoder is well formed (its thresholds and edges constant, its states
matching the encoder).

Names were resolved by the scope pass; one it could not resolve was reported there and
makes its expression untyped here (None), without a second error.
"""

from __future__ import annotations

import math

from shire_dsl.lang import ast, limits
from shire_dsl.lang.functions import CONSTANTS, FUNCTIONS, children, fold, fold_node, why_not_finite
from shire_dsl.lang.model import AbstractState, LetVar
from shire_dsl.lang.passes.context import Context, fmt
from shire_dsl.lang.passes.scope import Declarations

_WORDS = {"number": "a number", "bool": "a condition (true or false)"}


def run(ctx: Context, decls: Declarations) -> tuple[list[LetVar], list[AbstractState]]:
    """The typed lets and the well-formed abstract states, in source order."""
    lets: list[LetVar] = []
    states: list[AbstractState] = []
    inlined: dict[str, tuple[int, int]] = {}  # bool let -> (depth, size) once inlined
    for item in ctx.tree.items:  # in source order: a let's type is known before it is read
        if isinstance(item, ast.Let):
            t = run_time_type(ctx, item.value)
            if id(item) in decls.declared:
                ctx.symbols[item.name.name].type = t or "number"
                lets.append(LetVar(item.name.name, item.value, t or "number", item.name.span))
                if t == "bool":
                    inlined[item.name.name] = _inlined(item.value, inlined)
        elif isinstance(item, ast.StateDecl):
            st = _state(ctx, item, decls.state_names[id(item)], id(item) in decls.declared)
            if st is not None and st.kind == "cases":
                st = _inlined_conditions(ctx, item, st, inlined)
            if st is not None:
                states.append(st)
    return lets, states


def _inlined(expr: ast.Expr, inlined: dict[str, tuple[int, int]]) -> tuple[int, int]:
    """Depth (operators and calls, as the parser counts) and node count of ``expr`` with
    the bool lets it names written in place."""
    if isinstance(expr, ast.Name):
        return inlined.get(expr.id, (0, 1))
    if isinstance(expr, ast.Number):
        return 0, 1
    if isinstance(expr, ast.Unary):
        d, n = _inlined(expr.operand, inlined)
        return d + 1, n + 1
    children = ((expr.left, expr.right) if isinstance(expr, ast.Binary)
                else expr.args if isinstance(expr, ast.Call) else ())
    sizes = [_inlined(c, inlined) for c in children]
    return (1 + max((d for d, _ in sizes), default=0),
            min(1 + sum(n for _, n in sizes), limits.MAX_INLINED + 1))


def _inlined_conditions(ctx: Context, item: ast.StateDecl, st: AbstractState,
                        inlined: dict[str, tuple[int, int]]) -> AbstractState | None:
    """Case conditions are compiled through the bool lets they name (a soft state's are
    written out in place, each comparison a sigmoid): hold that expansion to the limits."""
    ok = True
    for case in item.encoder.cases:
        if case.condition is None:
            continue
        depth, size = _inlined(case.condition, inlined)
        if depth > limits.MAX_NESTING or size > limits.MAX_INLINED:
            what = (f"nests more than {limits.MAX_NESTING} levels deep"
                    if depth > limits.MAX_NESTING
                    else f"has more than {limits.MAX_INLINED} operations")
            ctx.error(f"this condition of state '{item.name.name}' {what} once the bool lets "
                      "it names are written in place", case.condition.span,
                      "conditions are compiled through the bool lets they name; compare "
                      "numbers in fewer steps")
            ok = False
    return st if ok else None


def run_time_type(ctx: Context, expr: ast.Expr) -> str | None:
    """The type of a run-time expression (a let, an encoder's input, a case condition),
    after holding each of its constant parts to a finite value."""
    t = expr_type(ctx, expr)
    if t is not None:
        _fold_finite(ctx, expr)
    return t


def _fold_finite(ctx: Context, expr: ast.Expr) -> float | None:
    """The value of ``expr`` if it is constant, else None; a constant part that folds to
    inf or NaN (``1 / 0``, ``sqrt(-1)``) is reported once, at the innermost such part,
    since a kernel could only fail on it at run time."""
    if isinstance(expr, ast.Number):
        return expr.value
    if isinstance(expr, ast.Name):
        return CONSTANTS.get(expr.id)
    values = [_fold_finite(ctx, c) for c in children(expr)]
    if any(v is None for v in values):
        return None
    value = fold_node(expr, values)
    if math.isfinite(value):
        return value
    part, why = why_not_finite(expr)
    value = fold(part)
    word = "NaN" if math.isnan(value) else "inf" if value > 0 else "-inf"
    ctx.error(f"this constant folds to {word}, not a finite number", part.span, why)
    return None


def expr_type(ctx: Context, expr: ast.Expr) -> str | None:
    """Type of an expression ("number" or "bool"); None after reporting an error."""
    if isinstance(expr, ast.Number):
        if not math.isfinite(expr.value):
            ctx.error(f"number '{expr.text}' is not finite", expr.span)
            return None
        return "number"
    if isinstance(expr, ast.Name):
        if expr.id in CONSTANTS:
            return "number"
        sym = ctx.resolved.get(id(expr))
        return None if sym is None else sym.type
    if isinstance(expr, ast.Unary):
        t = expr_type(ctx, expr.operand)
        if t is None:
            return None
        if expr.op == "not":
            return expect(ctx, expr.operand, t, "bool", "'not'")
        return expect(ctx, expr.operand, t, "number", f"unary '{expr.op}'")
    if isinstance(expr, ast.Binary):
        lt, rt = expr_type(ctx, expr.left), expr_type(ctx, expr.right)
        if lt is None or rt is None:
            return None
        if expr.op in ast.LOGICAL_OPS:
            ok = expect(ctx, expr.left, lt, "bool", f"'{expr.op}'")
            ok = expect(ctx, expr.right, rt, "bool", f"'{expr.op}'") and ok
            return "bool" if ok else None
        ok = expect(ctx, expr.left, lt, "number", f"'{expr.op}'")
        ok = expect(ctx, expr.right, rt, "number", f"'{expr.op}'") and ok
        if not ok:
            return None
        return "bool" if expr.op in ast.COMPARISON_OPS else "number"
    if isinstance(expr, ast.Call):
        name = expr.func.name
        arg_types = [expr_type(ctx, a) for a in expr.args]
        fn = FUNCTIONS.get(name)
        if fn is None:  # reported by the scope pass
            return None
        n = len(expr.args)
        if n < fn.min_args or (fn.max_args is not None and n > fn.max_args):
            ctx.error(f"{name}() takes {fn.arity_text()}, got {n}", expr.span,
                      f"usage: {fn.signature}")
            return None
        if any(t is None for t in arg_types):
            return None
        ok = True
        for i, (arg, t) in enumerate(zip(expr.args, arg_types, strict=True)):
            want = "bool" if (name == "where" and i == 0) else "number"
            ok = expect(ctx, arg, t, want, f"argument {i + 1} of {name}()") and ok
        return "number" if ok else None
    raise AssertionError(expr)  # pragma: no cover


def expect(ctx: Context, expr: ast.Expr, got: str | None, want: str, where: str) -> str | None:
    if got is None:
        return None
    if got != want:
        ctx.error(f"{where} needs {_WORDS[want]}, but this is {_WORDS[got]}", expr.span,
                  "compare numbers with < <= > >= == != to get a condition"
                  if want == "bool" else "conditions combine with and, or, not")
        return None
    return got


def _state(ctx: Context, item: ast.StateDecl, names: tuple[str, ...],
           declared: bool) -> AbstractState | None:
    enc = item.encoder
    softness = ctx.constant(item.softness, "softness", positive=True)
    bad = item.softness is not None and softness is None
    if isinstance(enc, ast.Threshold):
        t = run_time_type(ctx, enc.value)
        expect(ctx, enc.value, t, "number", "threshold()")
        at = ctx.constant(enc.at, "threshold")
        if len(names) != 2:
            ctx.error(f"threshold() gives two states, but '{item.name.name}' declares "
                      f"{len(names)}", item.name.span, "declare {below, above}, or use bins()")
            bad = True
        if at is None or t is None or bad or not declared:
            return None
        return AbstractState(item.name.name, names, "threshold", enc.value, (at,),
                             softness=softness, span=item.name.span)
    if isinstance(enc, ast.Bins):
        t = run_time_type(ctx, enc.value)
        expect(ctx, enc.value, t, "number", "bins()")
        edges = [ctx.constant(e, "bin edge") for e in enc.edges]
        if all(e is not None for e in edges):
            for i in range(1, len(edges)):
                if not edges[i] > edges[i - 1]:
                    ctx.error(f"bin edges must be strictly increasing: {fmt(edges[i])} "
                              f"follows {fmt(edges[i - 1])}", enc.edges[i].span,
                              "list edges from smallest to largest, each once")
                    bad = True
        if len(names) != len(edges) + 1:
            ctx.error(f"{len(edges)} bin edges give {len(edges) + 1} states, but "
                      f"'{item.name.name}' declares {len(names)}", item.name.span)
            bad = True
        if any(e is None for e in edges) or t is None or bad or not declared:
            return None
        return AbstractState(item.name.name, names, "bins", enc.value, tuple(edges),
                             softness=softness, span=item.name.span)
    return _cases(ctx, item, enc, names, softness, bad, declared)


def _cases(ctx: Context, item: ast.StateDecl, enc: ast.Cases, names: tuple[str, ...],
           softness: float | None, bad: bool, declared: bool) -> AbstractState | None:
    seen: dict[str, ast.Case] = {}
    cases = []
    for i, case in enumerate(enc.cases):
        if case.state.name not in names:
            ctx.misspelt(f"'{case.state.name}' is not a state of '{item.name.name}'",
                         case.state.span, case.state.name, names, f"states: {', '.join(names)}")
            bad = True
        elif case.state.name in seen:
            ctx.error(f"state '{case.state.name}' has two cases", case.state.span,
                      f"its first case is at line {seen[case.state.name].span.line}; "
                      "combine the conditions with 'or'")
            bad = True
        seen.setdefault(case.state.name, case)
        if case.condition is None:
            if i != len(enc.cases) - 1:
                ctx.error("'otherwise' must be the last case", case.span,
                          "cases are tried in order; later cases would never be reached")
                bad = True
        else:
            t = run_time_type(ctx, case.condition)
            if expect(ctx, case.condition, t, "bool", "a case") is None:
                bad = True
        cases.append((names.index(case.state.name) if case.state.name in names else -1,
                      case.condition))
    if enc.cases and enc.cases[-1].condition is not None:
        ctx.error("cases must end with an 'otherwise' case", enc.cases[-1].span,
                  "add `STATE otherwise` so that every observation gets a state")
        bad = True
    missing = [n for n in names if n not in seen]
    if missing and not bad:
        ctx.error(f"state{'s' if len(missing) > 1 else ''} {', '.join(missing)} of "
                  f"'{item.name.name}' {'have' if len(missing) > 1 else 'has'} no case",
                  item.name.span, "give each declared state a case, or remove it")
        bad = True
    if bad or not declared:
        return None
    return AbstractState(item.name.name, names, "cases", None, cases=tuple(cases),
                         softness=softness, span=item.name.span)

