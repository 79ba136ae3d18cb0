"""Lowered expressions printed as torch code, and the statements that compute them.

A visitor over :class:`~shire_dsl.compiler.ir.Expr` that dispatches on the node's kind
(``visit_Const``, ``visit_Ref``, ``visit_Unary``, ``visit_Binary``, ``visit_Call``, the
last on the function: ``call_<name>``). A constant prints as the author wrote it
(``-pi / 2``) where Python reads that text back to the very float the language folds it
to, and otherwise as the shortest literal of that float (``repr``); operators get the
fewest brackets Python needs; a sub-expression that would not fit its line goes into a
temporary of its own first.

Meanings follow ``shire_dsl.lang.functions`` exactly: ``wrap`` into [-pi, pi), ``mod``
with the sign of the divisor (``torch.remainder``), ``select`` rounds half to even and
clamps, and a non-finite ``select`` index gives NaN.
"""

from __future__ import annotations

import ast as pyast
import math
from dataclasses import dataclass

from shire_dsl.compiler import names
from shire_dsl.compiler.emit import Emitter
from shire_dsl.compiler.ir import Expr, IntuitionIR
from shire_dsl.lang import ast

# Python's binding strengths, loosest first, for the operators the kernel prints.
_CMP, _OR, _AND, _ADD, _MUL, _UNARY, _ATOM = 5, 6, 8, 10, 11, 12, 13
_OPS = {"<": _CMP, "<=": _CMP, ">": _CMP, ">=": _CMP, "==": _CMP, "!=": _CMP, "or": _OR,
        "and": _AND, "+": _ADD, "-": _ADD, "*": _MUL, "/": _MUL}
_SPELLING = {"and": "&", "or": "|"}
_ELEMENTWISE = frozenset(("abs", "sign", "sqrt", "floor", "sin", "cos", "exp"))


@dataclass(frozen=True)
class Printed:
    """A printed expression: code, its binding strength, and the folded constant if any."""

    code: str
    prec: int = _ATOM
    const: float | None = None
    kind: str = "num"  # "num" | "bool"

    def at(self, need: int) -> str:
        """The code where an operand must bind at least as tightly as ``need``."""
        return self.code if self.prec >= need else f"({self.code})"


def literal(v: float, kind: str = "num") -> Printed:
    """The shortest literal of a float (inf and NaN through ``math``)."""
    if kind == "bool":
        return Printed(repr(bool(v)), _ATOM, float(v), "bool")
    v = float(v)
    if math.isnan(v):
        return Printed("math.nan", _ATOM, v)
    if math.isinf(v):
        return Printed("math.inf" if v > 0 else "-math.inf", _ATOM if v > 0 else _UNARY, v)
    text = repr(v)
    return Printed(text, _UNARY if text.startswith("-") else _ATOM, v)


def _same(a: float, b: float) -> bool:
    return (a == b and math.copysign(1, a) == math.copysign(1, b)) or (math.isnan(a) and math.isnan(b))


def _written(e: ast.Expr | None) -> tuple[str, int, float | int] | None:
    """``e`` as the author wrote it, as Python text with its binding strength and the value
    Python computes from that text (None where Python cannot write it: functions, lets)."""
    try:
        if isinstance(e, ast.Number):
            value = pyast.literal_eval(e.text)
            return (e.text, _ATOM, value) if isinstance(value, int | float) else None
        if isinstance(e, ast.Name) and e.id == "pi":
            return "pi", _ATOM, math.pi
        if isinstance(e, ast.Unary) and e.op in ("-", "+"):
            inner = _written(e.operand)
            if inner is None:
                return None
            text = f"{e.op}{inner[0] if inner[1] > _UNARY else f'({inner[0]})'}"
            return text, _UNARY, -inner[2] if e.op == "-" else +inner[2]
        if isinstance(e, ast.Binary) and e.op in ("+", "-", "*", "/"):
            a, b = _written(e.left), _written(e.right)
            if a is None or b is None:
                return None
            p = _OPS[e.op]
            left = a[0] if a[1] >= p else f"({a[0]})"
            right = b[0] if b[1] > p else f"({b[0]})"
            ops = {"+": a[2] + b[2], "-": a[2] - b[2], "*": a[2] * b[2]} if e.op != "/" else {}
            value = ops[e.op] if e.op != "/" else a[2] / b[2]
            return f"{left} {e.op} {right}", p, value
    except (ValueError, SyntaxError, ZeroDivisionError, OverflowError):
        return None
    return None


class ExprWriter(Emitter):
    """Printing lowered expressions, and assignments that take temporaries where needed."""

    def __init__(self, ir: IntuitionIR):
        super().__init__(ir)
        self.env: dict[str, Printed] = {}  # user name -> its value
        self.named: dict[int, Printed] = {}  # id(node or source node) -> a value computed once
        self.digits: dict[str, tuple[str, int]] = {}  # decode digit -> (int ident, radix)
        self.uses: set[str] = set()  # "torch", "math", "pi": what the printed code needs
        self.reads: set[str] = set()  # identifiers of values read since the last reset
        self.n_tmp = 0
        self.src: int | None = None  # the .intuit line of the statement being written
        self.target = ""  # the name the statement being written assigns

    def const(self, x: Expr) -> Printed:
        if x.dtype == "bool":
            return literal(x.value, "bool")
        written = _written(x.source)
        if written is not None and _same(float(written[2]), x.value) and (
                isinstance(written[2], float) or abs(written[2]) <= 2 ** 53):
            if "pi" in written[0]:
                self.uses.add("pi")
            return Printed(written[0], written[1], x.value)
        e = literal(x.value)
        if "math." in e.code:
            self.uses.add("math")
        return e

    def name(self, e: Printed) -> Printed:
        self.reads.add(e.code)
        return e

    def torch(self, name: str) -> str:
        self.uses.add("torch")
        return f"torch.{name}"

    def tensor(self, e: Printed) -> str:
        """``e`` as code that is a tensor (a constant becomes a 0-dim tensor of dt)."""
        if e.const is None:
            return e.code
        dtype = "" if e.kind == "bool" else "dtype=dt, "
        return f"{self.torch('tensor')}({e.code}, {dtype}device=obs.device)"

    def full(self, e: Printed) -> str:
        """A [B] tensor, even where ``e`` folded to a constant."""
        if e.const is None:
            return e.code
        return f"{self.torch('full')}((obs.shape[0],), {e.code}, dtype=dt, device=obs.device)"

    # ------------------------------------------------------------ the visitor
    def expr(self, x: Expr) -> Printed:
        hit = self.named.get(id(x))
        if hit is None and x.source is not None and not x.is_const:
            hit = self.named.get(id(x.source))  # an operand computed into its own value
        if hit is not None:
            return self.name(hit)
        return getattr(self, f"visit_{x.kind}")(x)

    def visit_Const(self, x: Expr) -> Printed:
        return self.const(x)

    def visit_Ref(self, x: Expr) -> Printed:
        return self.name(self.env[x.name])

    def visit_Unary(self, x: Expr) -> Printed:
        a = self.expr(x.args[0])
        return Printed(f"{'-' if x.op == 'neg' else '~'}{a.at(_ATOM)}", _UNARY, kind=x.dtype)

    def visit_Binary(self, x: Expr) -> Printed:
        a, b = self.expr(x.args[0]), self.expr(x.args[1])
        p = _OPS[x.op]
        right = b.at(p + 1)
        left = a.at(p + 1 if p == _CMP else p)
        return Printed(f"{left} {_SPELLING.get(x.op, x.op)} {right}", p, kind=x.dtype)

    def visit_Call(self, x: Expr) -> Printed:
        args = [self.expr(a) for a in x.args]
        if x.op in _ELEMENTWISE:
            return Printed(f"{self.torch(x.op)}({args[0].code})")
        return getattr(self, f"call_{x.op}")(x, args)

    def call_sigmoid(self, x: Expr, args: list[Printed]) -> Printed:
        return Printed(f"{self.torch('sigmoid')}({args[0].code})")

    def call_float(self, x: Expr, args: list[Printed]) -> Printed:
        return Printed(f"{args[0].at(_ATOM)}.to(dt)")

    def call_wrap(self, x: Expr, args: list[Printed]) -> Printed:
        return Printed(f"_rt.wrap({args[0].code})")

    def call_atan2(self, x: Expr, args: list[Printed]) -> Printed:
        return Printed(f"{self.torch(x.op)}({self.tensor(args[0])}, {self.tensor(args[1])})")

    call_hypot = call_atan2

    def call_mod(self, x: Expr, args: list[Printed]) -> Printed:
        return Printed(f"{self.torch('remainder')}({self.tensor(args[0])}, {args[1].code})")

    def call_min(self, x: Expr, args: list[Printed]) -> Printed:
        which = "minimum" if x.op == "min" else "maximum"
        tensors = [a.code for a in args if a.const is None]
        code = tensors[0]
        for other in tensors[1:]:
            code = f"{self.torch(which)}({code}, {other})"
        consts = [a for a in args if a.const is not None]
        if consts:
            pick = min if x.op == "min" else max
            bound = next(a for a in consts if a.const == pick(c.const for c in consts))
            code = f"{self.torch('clamp')}({code}, {'max' if x.op == 'min' else 'min'}={bound.code})"
        return Printed(code)

    call_max = call_min

    def call_clip(self, x: Expr, args: list[Printed]) -> Printed:
        v, lo, hi = args
        t = self.torch
        if v.const is None and lo.const is not None and hi.const is not None:
            return Printed(f"{t('clamp')}({v.code}, {lo.code}, {hi.code})")
        return Printed(f"{t('minimum')}({t('maximum')}({self.tensor(v)}, {self.tensor(lo)}), "
                       f"{self.tensor(hi)})")

    def call_where(self, x: Expr, args: list[Printed]) -> Printed:
        cond, a, b = args
        a_code = self.tensor(a) if a.const is not None and b.const is not None else a.code
        return Printed(f"{self.torch('where')}({cond.code}, {a_code}, {b.code})")

    def call_select(self, x: Expr, args: list[Printed]) -> Printed:
        options, n, first = args[1:], len(args) - 1, x.args[0]
        values = f"({', '.join(o.code for o in options)}{',' if n == 1 else ''})"
        if not (first.op == "ref" and first.name in self.digits):
            return Printed(f"_rt.select({args[0].code}, {values}, obs.device, dt)")
        ident, radix = self.digits[first.name]  # a decode digit: a whole number in [0, radix)
        self.reads.add(ident)
        index = ident if radix <= n else f"{ident}.clamp(max={n - 1})"
        if all(o.const is not None for o in options):
            return Printed(f"_rt.constant({values}, obs.device, dt).index_select(0, {index})")
        return Printed(f"_rt.pick({index}, {values}, obs.device, dt)")

    # ------------------------------------------------------------ statements
    def bound(self, x: Expr, e: Printed) -> Printed:
        """``e`` (printed from ``x``) under a name of its own, unless it is one already."""
        if e.const is not None or e.code.isidentifier():
            return e
        self.n_tmp += 1
        src, target = self.src, self.target
        name = names.temporary(self.n_tmp, target)
        self.assign(name, x, src)
        self.src, self.target = src, target
        self.named[id(x)] = Printed(name, kind=e.kind)
        return self.named[id(x)]

    def assign(self, target: str, x: Expr, src: int | None, comment: str = "",
               full: bool = False) -> Printed:
        """``target = <x>`` (``full``: a [B] tensor even if constant): nodes read twice,
        then any that would not fit, go first into temporaries of their own."""
        self.src = src
        if not names.is_temporary(target):  # a temporary keeps the name of what it is part of
            self.target = names.part_of(target)
        for node in _shared(x):
            self.bound(node, self.expr(node))
        e = self.expr(x)
        while len(f"{target} = {e.code}{comment}") > self.room():
            inner = [n for n in _inner(x, self.named) if not self.expr(n).code.isidentifier()]
            widest = max(inner, key=lambda n: len(self.expr(n).code), default=None)
            if widest is None or len(self.expr(widest).code) < 12:
                break
            self.bound(widest, self.expr(widest))
            e = self.expr(x)
        self.line(f"{target} = {self.full(e) if full else e.code}{comment}", src)
        return e


def _shared(x: Expr) -> list[Expr]:
    """Nodes that ``x`` reads more than once (soft ``or``), innermost first."""
    seen: dict[int, int] = {}
    order: list[Expr] = []

    def visit(node: Expr) -> None:
        if id(node) in seen:  # read again: what is under it is not read again once named
            seen[id(node)] += 1
            return
        seen[id(node)] = 1
        for a in node.args:
            visit(a)
        order.append(node)

    visit(x)
    return [node for node in order if seen[id(node)] > 1 and node.args]


def _inner(x: Expr, named: dict[int, Printed]) -> list[Expr]:
    """The sub-expressions of ``x`` that a temporary could take (not yet named)."""
    out = []
    for a in x.args:
        if id(a) in named or a.is_const or a.op == "ref":
            continue
        out.append(a)
        out += _inner(a, named)
    return out
