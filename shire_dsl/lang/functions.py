"""The closed set of functions and constants an expression may use.

Nothing outside this table can be called; there is no route from user text to Python.
The compiler maps each name to torch code, and ``fold`` evaluates constant
expressions (thresholds, probabilities, loss options) with the same meanings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shire_dsl.lang import ast


@dataclass(frozen=True)
class Function:
    name: str
    min_args: int
    max_args: int | None  # None: any number >= min_args
    signature: str
    doc: str

    def arity_text(self) -> str:
        if self.max_args is None:
            return f"at least {self.min_args} arguments"
        if self.min_args == self.max_args:
            return f"{self.min_args} argument" + ("s" if self.min_args != 1 else "")
        return f"{self.min_args} to {self.max_args} arguments"


FUNCTIONS: dict[str, Function] = {
    f.name: f
    for f in (
        Function("abs", 1, 1, "abs(x)", "absolute value"),
        Function("sign", 1, 1, "sign(x)", "-1, 0 or 1"),
        Function("sqrt", 1, 1, "sqrt(x)", "square root (NaN below zero)"),
        Function("floor", 1, 1, "floor(x)", "largest integer not above x"),
        Function("sin", 1, 1, "sin(x)", "sine, radians"),
        Function("cos", 1, 1, "cos(x)", "cosine, radians"),
        Function("exp", 1, 1, "exp(x)", "e to the x"),
        Function("wrap", 1, 1, "wrap(x)", "angle wrapped into [-pi, pi)"),
        Function("atan2", 2, 2, "atan2(y, x)", "angle of the vector (x, y), radians"),
        Function("hypot", 2, 2, "hypot(x, y)", "length of the vector (x, y)"),
        Function("mod", 2, 2, "mod(x, m)", "remainder with the sign of m"),
        Function("min", 2, None, "min(a, b, ...)", "smallest argument"),
        Function("max", 2, None, "max(a, b, ...)", "largest argument"),
        Function("clip", 3, 3, "clip(x, lo, hi)", "x limited to [lo, hi]"),
        Function("select", 3, None, "select(i, v0, v1, ...)",
                 "the value at index i (rounded, clamped to the list)"),
        Function("where", 3, 3, "where(cond, a, b)", "a where cond holds, else b"),
    )
}

CONSTANTS: dict[str, float] = {"pi": math.pi}


def _wrap(x: float) -> float:
    r = (x + math.pi) % (2 * math.pi) - math.pi
    return r - 2 * math.pi if r >= math.pi else r  # rounding can give exactly +pi


def _sign(x: float) -> float:
    return float((x > 0) - (x < 0))


def _select(i: float, *values: float) -> float:
    k = min(max(round(i), 0), len(values) - 1)
    return values[k]


_FOLD = {
    "abs": abs,
    "sign": _sign,
    "sqrt": lambda x: math.sqrt(x) if x >= 0 else math.nan,
    "floor": lambda x: float(math.floor(x)) if math.isfinite(x) else x,
    "sin": math.sin,
    "cos": math.cos,
    "exp": lambda x: math.exp(x) if x < 709.78 else math.inf,  # 709.78: exp's double overflow
    "wrap": _wrap,
    "atan2": math.atan2,
    "hypot": math.hypot,
    "mod": lambda x, m: math.fmod(x, m) + (m if (math.fmod(x, m) != 0 and (x < 0) != (m < 0)) else 0)
    if m != 0 else math.nan,
    "min": min,
    "max": max,
    "clip": lambda x, lo, hi: min(max(x, lo), hi),
    "select": _select,
    "where": lambda c, a, b: a if c else b,
}


class NotConstant(Exception):
    """The expression refers to something only known at run time."""

    def __init__(self, node: ast.Expr):
        super().__init__(node)
        self.node = node


def fold(expr: ast.Expr) -> float:
    """Evaluate a constant expression; ``NotConstant`` if it names a run-time value.

    Arithmetic follows IEEE doubles: 1/0 is inf and 0/0 is NaN, which the checker then
    reports as "not a finite number".
    """
    if isinstance(expr, ast.Number):
        return expr.value
    if isinstance(expr, ast.Name):
        if expr.id in CONSTANTS:
            return CONSTANTS[expr.id]
        raise NotConstant(expr)
    if isinstance(expr, ast.Call) and expr.func.name not in _FOLD:
        raise NotConstant(expr)
    return fold_node(expr, [fold(c) for c in children(expr)])


def children(expr: ast.Expr) -> tuple[ast.Expr, ...]:
    """The operands of an operator or call; () for a number or a name."""
    if isinstance(expr, ast.Unary):
        return (expr.operand,)
    if isinstance(expr, ast.Binary):
        return (expr.left, expr.right)
    if isinstance(expr, ast.Call):
        return expr.args
    return ()


def fold_node(expr: ast.Unary | ast.Binary | ast.Call, args: list[float]) -> float:
    """The value of one operator or call whose operands folded to ``args``."""
    if isinstance(expr, ast.Unary):
        (v,) = args
        return -v if expr.op == "-" else v if expr.op == "+" else float(not v)
    if isinstance(expr, ast.Binary):
        return _binary(expr.op, *args)
    fn = _FOLD.get(expr.func.name)
    if fn is None:
        raise NotConstant(expr)
    try:
        return float(fn(*args))
    except (ValueError, OverflowError, TypeError):
        return math.nan


def why_not_finite(expr: ast.Expr) -> tuple[ast.Expr, str]:
    """For a constant expression that folds to inf or NaN: the innermost part that does,
    and a hint saying why (division by zero, sqrt of a negative number, ...)."""
    parts = children(expr)
    values = [fold(c) for c in parts]
    for part, v in zip(parts, values, strict=True):
        if not math.isfinite(v):
            return why_not_finite(part)
    name = expr.func.name if isinstance(expr, ast.Call) else getattr(expr, "op", "")
    if name == "/" and values[1] == 0:
        why = "division by zero (1 / 0 is inf, 0 / 0 is NaN); divide by a nonzero constant"
    elif name == "sqrt":
        why = "sqrt of a negative number is NaN; take the root of a number >= 0"
    elif name == "exp":
        why = "exp(x) overflows a double above x = 709.78; use a smaller exponent"
    elif name == "mod" and values[1] == 0:
        why = "mod(x, 0) is NaN; take the remainder by a nonzero constant"
    elif name in ("+", "-", "*", "/", "hypot"):
        why = "the result overflows a double (about 1.8e308); use smaller numbers"
    else:
        why = "a constant must fold to a finite number"
    return expr, why


def _binary(op: str, a: float, b: float) -> float:
    try:
        if op == "+":
            return a + b
        if op == "-":
            return a - b
        if op == "*":
            return a * b
        if op == "/":
            if b == 0:
                return math.nan if a == 0 or math.isnan(a) else math.copysign(math.inf, a) * (
                    math.copysign(1.0, b))
            return a / b
    except OverflowError:
        return math.inf
    comparisons = {
        "<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b, "==": a == b, "!=": a != b,
        "and": bool(a) and bool(b), "or": bool(a) or bool(b),
    }
    return float(comparisons[op])
