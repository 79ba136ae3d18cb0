"""Code generation: the IR and its table in, the source of a readable torch module out.

A visitor over the lowered IR (``ir.lower``), in the manner of Jinja2's ``CodeGenerator``:
every line goes through one call, ``_Out.line(text, src)``, which records the .intuit line
``src`` the moment it writes (the first line of each block is a comment naming it:
``# cartpole.intuit:12  state lean {left, right} = threshold(theta, 0.0)``), so that
``Kernel.line_map`` leads any kernel line back to its source. Imports follow from what the
visit printed; lines are kept within the project's width by construction (a sub-expression
that does not fit goes into a temporary of its own first).

The module holds only what one intuition says: its constants, table, the observation and
let values, the state encoders and their combination into evidence. What every kernel
shares (input coercion, the NaN check, the cached constant tensors, the lookup table of a
Discrete observation) is ``runtime.Encoder``; what error messages read of each value is
``Kernel.values``, which ``shire_dsl.load`` puts beside the module.

Nothing of the user's text is pasted as code except numbers: names become sanitised
identifiers (``o_theta``, ``l_bearing``, ``s_lean``; ``ir.sanitize``), strings are
``repr`` literals, comments are stripped of control characters. A folded constant prints
as the author wrote it (``-pi / 2``) where Python reads that text back to the very float
the language folds it to, and otherwise as the shortest literal of that float (``repr``).

Expression meanings follow ``shire_dsl.lang.functions`` exactly: ``wrap`` into [-pi, pi),
``mod`` with the sign of the divisor (``torch.remainder``), ``select`` rounds half to even
and clamps, and a non-finite ``select`` index gives NaN.
"""

from __future__ import annotations

import ast as pyast
import math
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from shire_dsl import __version__
from shire_dsl.compiler.ir import Expr, IntuitionIR
from shire_dsl.compiler.runtime import Value
from shire_dsl.lang import ast
from shire_dsl.lang.format import expr_text
from shire_dsl.lang.model import AbstractState

# Tables up to this many entries and rows are printed into the module (exactly); larger
# ones live in the .pt file `shire compile` writes.
EMBED_LIMIT = 4096
EMBED_ROWS = 16

# A Discrete observation space up to this size is encoded through a lookup table built
# once per device and dtype over all its values (the same code computes the table).
LOOKUP_LIMIT = 1 << 20

WIDTH = 110  # the project's line length (pyproject.toml)

# Python's binding strengths, loosest first, for the operators the kernel prints.
_CMP, _OR, _AND, _ADD, _MUL, _UNARY, _ATOM = 5, 6, 8, 10, 11, 12, 13
_OPS = {"<": _CMP, "<=": _CMP, ">": _CMP, ">=": _CMP, "==": _CMP, "!=": _CMP, "or": _OR,
        "and": _AND, "+": _ADD, "-": _ADD, "*": _MUL, "/": _MUL}
_SPELLING = {"and": "&", "or": "|"}


@dataclass(frozen=True)
class Kernel:
    """A generated kernel: the module's source; ``line_map``, (first, last, .intuit line)
    for each block of its lines; ``values``, what its ``values`` function computes."""

    source: str
    line_map: tuple[tuple[int, int, int], ...]
    values: tuple[Value, ...]


@dataclass(frozen=True)
class _E:
    """A printed expression: code, its binding strength, and the folded constant if any."""

    code: str
    prec: int = _ATOM
    const: float | None = None
    kind: str = "num"  # "num" | "bool"

    def at(self, need: int) -> str:
        """The code where an operand must bind at least as tightly as ``need``."""
        return self.code if self.prec >= need else f"({self.code})"


def _literal(v: float, kind: str = "num") -> _E:
    """The shortest literal of a float (inf and NaN through ``math``)."""
    if kind == "bool":
        return _E(repr(bool(v)), _ATOM, float(v), "bool")
    v = float(v)
    if math.isnan(v):
        return _E("math.nan", _ATOM, v)
    if math.isinf(v):
        return _E("math.inf" if v > 0 else "-math.inf", _ATOM if v > 0 else _UNARY, v)
    text = repr(v)
    return _E(text, _UNARY if text.startswith("-") else _ATOM, v)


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


def _clean(text: str) -> str:
    return "".join(ch if ch.isprintable() else " " for ch in text)


class _Out:
    """The module's lines as they are written, and the .intuit line each block came from."""

    def __init__(self, ir: IntuitionIR):
        self.ir = ir
        self.lines: list[str] = []
        self.depth = 0
        self.blocks: list[list[int]] = []  # [first, last, intuit line]
        self.open: list[int] | None = None  # the block being written

    def line(self, text: str = "", src: int | None = None) -> None:
        """Write one line. ``src``: the .intuit line it comes from; a line from another
        source line than the block being written opens a block with a comment naming it."""
        if src is None:
            self.open = None
        elif self.open is None or self.open[2] != src:
            self.pointer(src)
        self.lines.append("    " * self.depth + text if text else "")
        if self.open is not None:
            self.open[1] = len(self.lines)

    def pointer(self, src: int) -> None:
        """``# file.intuit:N  <line N>``, opening the block of source line N."""
        text = f"# {self.ir.where(src)}  {self.ir.line_text(src)}".rstrip()
        room = WIDTH - 4 * self.depth
        if len(text) > room:
            text = text[: room - 3].rstrip() + "..."
        self.lines.append("    " * self.depth + text)
        self.open = [len(self.lines), len(self.lines), src]
        self.blocks.append(self.open)

    def packed(self, head: str, pieces: list[str], tail: str, hang: int) -> None:
        """``head`` + the pieces of one statement, each continuation ``hang`` spaces in,
        ``tail`` after the last."""
        for i, piece in enumerate(pieces):
            self.line((head if i == 0 else " " * hang) + piece + (tail if i == len(pieces) - 1 else ""))

    def room(self) -> int:
        return WIDTH - 4 * self.depth

    @contextmanager
    def body(self, signature: list[str], doc: str):
        self.line()
        self.line()
        for text in signature:
            self.line(text)
        self.depth += 1
        self.line(f'"""{doc}"""')
        try:
            yield
        finally:
            self.depth -= 1
            self.open = None


class _Exprs(_Out):
    """Printing lowered expressions: constants as written, a value by its name, operators
    with the fewest brackets Python needs, and temporaries for what would not fit."""

    def __init__(self, ir: IntuitionIR):
        super().__init__(ir)
        self.env: dict[str, _E] = {}  # user name -> its value
        self.named: dict[int, _E] = {}  # id(node or source node) -> a value computed once
        self.digits: dict[str, tuple[str, int]] = {}  # decode digit -> (int ident, radix)
        self.uses: set[str] = set()  # "torch", "math", "pi": what the printed code needs
        self.reads: set[str] = set()  # identifiers of values read since the last reset
        self.n_tmp = 0
        self.src: int | None = None  # the .intuit line of the statement being written
        self.target = ""  # the name the statement being written assigns

    def const(self, x: Expr) -> _E:
        if x.dtype == "bool":
            return _literal(x.value, "bool")
        written = _written(x.source)
        if written is not None and _same(float(written[2]), x.value) and (
                isinstance(written[2], float) or abs(written[2]) <= 2 ** 53):
            if "pi" in written[0]:
                self.uses.add("pi")
            return _E(written[0], written[1], x.value)
        e = _literal(x.value)
        if "math." in e.code:
            self.uses.add("math")
        return e

    def name(self, e: _E) -> _E:
        self.reads.add(e.code)
        return e

    def expr(self, x: Expr) -> _E:
        hit = self.named.get(id(x))
        if hit is None and x.source is not None and not x.is_const:
            hit = self.named.get(id(x.source))  # an operand computed into its own value
        if hit is not None:
            return self.name(hit)
        if x.is_const:
            return self.const(x)
        if x.op == "ref":
            return self.name(self.env[x.name])
        if x.op in ("neg", "not"):
            a = self.expr(x.args[0])
            return _E(f"{'-' if x.op == 'neg' else '~'}{a.at(_ATOM)}", _UNARY, kind=x.dtype)
        if x.op in _OPS:
            a, b = self.expr(x.args[0]), self.expr(x.args[1])
            p = _OPS[x.op]
            right = b.at(p + 1)
            left = a.at(p + 1 if p == _CMP else p)
            return _E(f"{left} {_SPELLING.get(x.op, x.op)} {right}", p, kind=x.dtype)
        if x.op == "sigmoid":
            return _E(f"{self.torch('sigmoid')}({self.expr(x.args[0]).code})")
        if x.op == "float":
            return _E(f"{self.expr(x.args[0]).at(_ATOM)}.to(dt)")
        return self.call(x, [self.expr(a) for a in x.args])

    def torch(self, name: str) -> str:
        self.uses.add("torch")
        return f"torch.{name}"

    def tensor(self, e: _E) -> str:
        """``e`` as code that is a tensor (a constant becomes a 0-dim tensor of dt)."""
        if e.const is None:
            return e.code
        dtype = "" if e.kind == "bool" else "dtype=dt, "
        return f"{self.torch('tensor')}({e.code}, {dtype}device=obs.device)"

    def full(self, e: _E) -> str:
        """A [B] tensor, even where ``e`` folded to a constant."""
        if e.const is None:
            return e.code
        return f"{self.torch('full')}((obs.shape[0],), {e.code}, dtype=dt, device=obs.device)"

    def call(self, x: Expr, args: list[_E]) -> _E:
        name, t = x.op, self.torch
        if name in ("abs", "sign", "sqrt", "floor", "sin", "cos", "exp"):
            return _E(f"{t(name)}({args[0].code})")
        if name == "wrap":
            return _E(f"_rt.wrap({args[0].code})")
        if name in ("atan2", "hypot"):
            return _E(f"{t(name)}({self.tensor(args[0])}, {self.tensor(args[1])})")
        if name == "mod":
            return _E(f"{t('remainder')}({self.tensor(args[0])}, {args[1].code})")
        if name in ("min", "max"):
            return self.extremum(x, args)
        if name == "clip":
            v, lo, hi = args
            if v.const is None and lo.const is not None and hi.const is not None:
                return _E(f"{t('clamp')}({v.code}, {lo.code}, {hi.code})")
            return _E(f"{t('minimum')}({t('maximum')}({self.tensor(v)}, {self.tensor(lo)}), "
                      f"{self.tensor(hi)})")
        if name == "select":
            return self.select(x, args)
        if name == "where":
            cond, a, b = args
            a_code = self.tensor(a) if a.const is not None and b.const is not None else a.code
            return _E(f"{t('where')}({cond.code}, {a_code}, {b.code})")
        raise AssertionError(name)  # pragma: no cover

    def extremum(self, x: Expr, args: list[_E]) -> _E:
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
        return _E(code)

    def select(self, x: Expr, args: list[_E]) -> _E:
        options, n, first = args[1:], len(args) - 1, x.args[0]
        values = f"({', '.join(o.code for o in options)}{',' if n == 1 else ''})"
        if not (first.op == "ref" and first.name in self.digits):
            return _E(f"_rt.select({args[0].code}, {values}, dt, obs.device)")
        ident, radix = self.digits[first.name]  # a decode digit: a whole number in [0, radix)
        self.reads.add(ident)
        index = ident if radix <= n else f"{ident}.clamp(max={n - 1})"
        if all(o.const is not None for o in options):
            return _E(f"_rt.constant({values}, obs.device, dt).index_select(0, {index})")
        return _E(f"_rt.pick({index}, {values}, dt, obs.device)")

    # ------------------------------------------------------------ statements
    def bound(self, x: Expr, e: _E) -> _E:
        """``e`` (printed from ``x``) under a name of its own, unless it is one already."""
        if e.const is not None or e.code.isidentifier():
            return e
        self.n_tmp += 1
        src, target = self.src, self.target
        name = f"t{self.n_tmp}_{target}"  # no user name starts so (see ir.sanitize)
        self.assign(name, x, src)
        self.src, self.target = src, target
        self.named[id(x)] = _E(name, kind=e.kind)
        return self.named[id(x)]

    def assign(self, target: str, x: Expr, src: int | None, comment: str = "",
               full: bool = False) -> _E:
        """``target = <x>`` (``full``: a [B] tensor even if constant): nodes read twice,
        then any that would not fit, go first into temporaries of their own."""
        self.src = src
        if not target.startswith("t"):  # a temporary keeps the name of what it is part of
            self.target = target.split("_", 1)[-1] if target[:2] in ("l_", "x_", "s_") else target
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


def _walk(x: Expr):
    yield x
    for a in x.args:
        yield from _walk(a)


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


def _inner(x: Expr, named: dict[int, _E]) -> list[Expr]:
    """The sub-expressions of ``x`` that a temporary could take (not yet named)."""
    out = []
    for a in x.args:
        if id(a) in named or a.is_const or a.op == "ref":
            continue
        out.append(a)
        out += _inner(a, named)
    return out


class _Gen(_Exprs):
    """The kernel module, block by block."""

    def __init__(self, ir: IntuitionIR, table: np.ndarray, uses: frozenset[str] = frozenset(),
                 reads: frozenset[str] = frozenset()):
        super().__init__(ir)
        self.table = table
        self.imports, self.state_reads = uses, reads
        self.values: list[Value] = []
        self.checked: list[str] = []
        self.names = _state_constants(ir)
        self.box = ir.checked.env.obs_kind == "box"

    def module(self) -> None:
        self.header()
        self.constants()
        self.table_rows()
        self.values_function()
        self.states_function()
        self.evidence_function()
        self.encoder()

    def header(self) -> None:
        ir, uses = self.ir, self.imports
        self.line(f"# {_clean(ir.where(1).rsplit(':', 1)[0])}: generated by shire-dsl {__version__}; "
                  "do not edit, recompile.")
        what = f"Intuition {ir.name!r} for {ir.env_id!r}:"  # user text only as repr
        says = "encode(obs) -> evidence, TABLE[e] = q(c | e)."
        if len(what) + len(says) + 7 <= WIDTH:
            self.line(f'"""{what} {says}"""')
        else:
            self.line(f'"""{what}')
            self.line(f'{says}"""')
        self.line()
        stdlib = (["import math"] if "math" in uses else []) + (["from math import pi"] if "pi" in uses
                                                              else [])
        for text in [*stdlib, *([""] if stdlib else []), *(["import torch", ""] if "torch" in uses else [])]:
            self.line(text)
        self.line("from shire_dsl.compiler import runtime as _rt")
        self.line()

    def constants(self) -> None:
        ir, env = self.ir, self.ir.checked.env
        for text in (f"NAME = {ir.name!r}", f"ENV_ID = {ir.env_id!r}", f"SOURCE_FILE = {ir.file!r}",
                     f"OBS_N = {env.obs_n}  # {env.describe_obs()}", f"N_EVIDENCE = {ir.n_evidence}"):
            self.line(text)
        self.line()
        for s in ir.states:
            names, line = self.names[s.name], s.span.line
            numbers = ", ".join(str(i) for i in range(len(names)))
            self.line(f"{', '.join(names)} = {numbers}" if len(names) > 1 else f"{names[0]} = 0", line)
            if s.kind == "bins":
                edges = [self.const(x).code for x in self.edges(s)]
                tail = "," if len(edges) == 1 else ""
                self.line(f"{self.names[s.name + '#edges'][0]} = ({', '.join(edges)}{tail})", line)

    def edges(self, s: AbstractState) -> list[Expr]:
        return [Expr("const", (), "num", None, float(v), source=src)
                for v, src in zip(s.edges, self.ir.edge_sources[s.name], strict=True)]

    def table_rows(self) -> None:
        ir = self.ir
        self.line()
        self.line("# q(c | e), exact (hidden nodes marginalised; checked against pgmpy). Columns:")
        shown = " | ".join(ir.config_label(c) for c in range(min(ir.n_configs, 8)))
        self.line(f"# {_clean(shown + (' | ...' if ir.n_configs > 8 else ''))}"[: WIDTH - 3])
        if self.table.size > EMBED_LIMIT or ir.n_evidence > EMBED_ROWS:
            self.line(f"TABLE = None  # {ir.n_evidence} rows: in the .pt file beside this module "
                      "(shire compile)")
            return
        self.line("TABLE = (")
        for e in range(ir.n_evidence):
            items = [_literal(x).code for x in self.table[e]]
            label = f"  # {_clean(ir.evidence_label(e))}"
            pieces = _pack(items, WIDTH - 8)
            pieces[0] = "(" + pieces[0]
            pieces[-1] += ("," if len(items) == 1 else "") + "),"
            if len(pieces[-1]) + len(label) + (4 if len(pieces) == 1 else 8) > WIDTH:
                self.line(f"    {label.strip()}")
                label = ""
            self.packed("    ", pieces, label, 8)
        self.line(")")

    # ------------------------------------------------------------ values
    def values_function(self) -> None:
        with self.body(["def values(obs, dt):"],
                       "Observation components, lets and abstract-state inputs, by name."):
            self.observations()
            for let in self.ir.lets:
                self.let(let)
            for s in self.ir.states:
                self.state_input(s)
            self.line("return locals()")

    def value(self, ident: str, name: str, kind: str, label: str, span, numeric: bool = True) -> None:
        self.values.append(Value(ident, name, kind, label, (span.line, span.column, span.end_line,
                                                            span.end_column), numeric))

    def observations(self) -> None:
        ir = self.ir
        obs = ir.observations
        if not self.box:
            for o in obs:
                self.digit(o)
            return
        used = sorted({o.index for o in obs})
        idents = [ir.ident(o.name) for o in obs]
        # One copy makes every component a contiguous row, which the elementwise ops and
        # bucketize run faster on than on strided columns.
        rows = f"obs[:, {used[0]}:{used[-1] + 1}].T.contiguous()" if used else ""
        together = f"{', '.join(idents)} = {rows}"
        if (len(used) > 1 and len({o.span.line for o in obs}) == 1 and len(together) <= self.room()
                and [o.index for o in obs] == list(range(used[0], used[-1] + 1))):
            self.line(together, obs[0].span.line)
            used = []
        elif len(used) > 1:
            self.line(f"cols = {rows}")
        for o, ident in zip(obs, idents, strict=True):
            if len(used) > 1:
                self.line(f"{ident} = cols[{o.index - used[0]}]  # obs[:, {o.index}]", o.span.line)
            elif used:
                self.line(f"{ident} = obs[:, {o.index}].contiguous()", o.span.line)
            self.env[o.name] = _E(ident)
            self.value(ident, o.name, "observation", f"observation '{o.name}' (obs[{o.index}])", o.span)

    def digit(self, o) -> None:
        ident, div, radix = self.ir.ident(o.name), o.divisor, o.radix
        code = "obs" if div == 1 else f"obs // {div}"
        code = f"{code} % {radix}" if o.digit != 0 else code
        self.line(f"{ident}_i = {code}  # digit {o.digit} of the decode, in [0, {radix})", o.span.line)
        self.line(f"{ident} = {ident}_i.to(dt)", o.span.line)
        self.digits[o.name] = (f"{ident}_i", radix)
        self.env[o.name] = _E(ident)
        self.value(ident, o.name, "observation", f"observation '{o.name}' (digit {o.digit} of decode)",
                   o.span)

    def let(self, let) -> None:
        ident, x, line = self.ir.ident(let.name), self.ir.let_exprs[let.name], let.span.line
        kind = "bool" if let.type == "bool" else "num"
        if kind == "bool":
            self.hoist([x], let.name, f"let '{let.name}'", let.span, line)
        if x.is_const:
            e = self.const(x)
            self.line(f"{ident} = {e.code}  # constant", line)
            self.env[let.name] = e
        else:
            self.assign(ident, x, line)
            self.env[let.name] = _E(ident, kind=kind)
        self.value(ident, let.name, "let", f"let '{let.name}'", let.span, kind == "num")

    def hoist(self, conds: list[Expr], owner: str, label: str, span, line: int) -> None:
        """Compute each comparison operand in ``conds`` that is no name or constant into a
        value ``h<k>_<owner>`` of its own, so that it is checked for NaN/inf and named."""
        for k, side in enumerate(_operands(conds)):
            ident = f"h{k}_{self.ir.ident(owner)[2:]}"
            text = f"{label}: operand {expr_text(side.source)}"
            self.assign(ident, side, line, f"  # {_clean(text)}", full=True)
            self.named[id(side.source)] = _E(ident)  # by source: soft and hard lowerings share it
            self.value(ident, f"{owner}#{k}", "input", text, span)

    def state_input(self, s: AbstractState) -> None:
        ir, line = self.ir, s.span.line
        if s.kind == "cases":
            conds = [c for _, c in ir.case_conditions[s.name] if c is not None]
            self.hoist(conds, s.name, f"state '{s.name}'", s.span, line)
            for e in self.compared(conds):
                self.check(e)
            return
        x = ir.state_inputs[s.name]
        if x.op == "ref":
            self.env["#" + s.name] = self.env[x.name]
        else:
            ident = f"x_{ir.ident(s.name)[2:]}"
            self.assign(ident, x, line, full=True)
            self.env["#" + s.name] = _E(ident)
            self.value(ident, s.name, "input", f"the {s.kind} input of state '{s.name}'", s.span)
        self.check(self.env["#" + s.name])

    def compared(self, conds: list[Expr | None]) -> list[_E]:
        """The values that ``conds`` compare (through the bool lets they read)."""
        out = []
        for cond in conds:
            if cond is None:
                continue
            if cond.op == "not" or cond.op in ast.LOGICAL_OPS:
                out += self.compared(list(cond.args))
            elif cond.op in ast.COMPARISON_OPS:
                out += [self.expr(side) for side in cond.args if not side.is_const]
            elif cond.op == "ref" and cond.dtype == "bool" and cond.name in self.ir.let_exprs:
                out += self.compared([self.ir.let_exprs[cond.name]])
        return out

    def check(self, e: _E) -> None:
        """A NaN or inf in ``e`` (a state's input) is an error, unless it is an observation."""
        numeric = {v.ident for v in self.values if v.numeric and v.kind != "observation"}
        if e.code in numeric and e.code not in self.checked:
            self.checked.append(e.code)

    # ------------------------------------------------------------ states
    def states_function(self) -> None:
        ir = self.ir
        order = [v.ident for v in self.values] + [i for d in self.digits.values() for i in d[:1]]
        reads = [i for i in order if i in self.state_reads]
        self.reads = set()
        with self.body(_signature("states", ["obs", "dt", *reads, "**_"]),
                       "Per abstract state: its index [B] (hard) or memberships [B, S] (soft)."):
            for s in ir.states:
                if s.kind == "cases" and s.softness is not None:
                    self.soft_cases(s)
                elif s.kind == "cases":
                    self.hard_cases(s)
                else:
                    self.encoded(s)
            idents = [ir.ident(s.name) for s in ir.states]
            pieces = _pack(idents, self.room() - 9) if idents else ["()"]
            if len(pieces) == 1:
                self.line(f"return {pieces[0]}{',' if len(idents) == 1 else ''}")
            else:
                self.packed("return (", pieces, ")", 8)
        self.state_reads_seen = set(self.reads)

    def encoded(self, s: AbstractState) -> None:
        """A threshold or bins state."""
        ident, line, x = self.ir.ident(s.name), s.span.line, self.name(self.env["#" + s.name]).code
        soft = None if s.softness is None else self.const(
            Expr("const", (), "num", None, s.softness, source=self.ir.softness_sources[s.name])).code
        if s.kind == "threshold":
            t = self.const(self.edges(s)[0]).code
            self.line(f"{ident} = _rt.soft_threshold({x}, {t}, {soft})" if soft else
                      f"{ident} = ({x} >= {t}).long()  # {s.states[0]} below {t}", line)
            return
        edges = f"_rt.constant({self.names[s.name + '#edges'][0]}, obs.device, dt)"
        self.line(f"{ident} = _rt.soft_bins({x}, {edges}, {soft})" if soft else
                  f"{ident} = {self.torch('bucketize')}({x}, {edges}, right=True)", line)

    def hard_cases(self, s: AbstractState) -> None:
        """The first case that holds: written from the last case up, each line a case."""
        ident, named = self.ir.ident(s.name), self.names[s.name]
        conds = list(self.ir.case_conditions[s.name])
        lines = [c.span.line if c is not None else s.span.line for _, c in s.cases]
        keep = []
        for k, (state, cond) in enumerate(conds):  # a case that always holds ends the list
            if cond is None or (cond.is_const and cond.value):
                keep.append((state, None, lines[k]))
                break
            if not cond.is_const:
                keep.append((state, cond, lines[k]))
        current = named[keep[-1][0]]
        self.pointer(s.span.line)
        if len(keep) == 1:
            self.line(f"{ident} = {self.torch('full')}((obs.shape[0],), {current}, dtype=torch.long, "
                      "device=obs.device)", s.span.line)
        for state, cond, line in reversed(keep[:-1]):
            t = self.torch("where")
            self.src, self.target = line, ident[2:]
            c = self.expr(cond)
            if len(f"{ident} = {t}({c.code}, {named[state]}, {current})") > self.room():
                c = self.bound(cond, c)
            self.line(f"{ident} = {t}({c.code}, {named[state]}, {current})", line)
            current = ident

    def soft_cases(self, s: AbstractState) -> None:
        """Case i has membership c_i * prod_(j<i) (1 - c_j); the last case takes the rest."""
        ident, members = self.ir.ident(s.name), {}
        cases = list(self.ir.case_memberships[s.name])
        self.line("left = 1.0  # membership not yet taken by an earlier case", s.span.line)
        for k, ((state, m), (_, cond)) in enumerate(zip(cases, s.cases, strict=True)):
            if m is None:
                members[state] = "left"
                continue
            self.assign(f"c{k}", m, cond.span.line)
            self.line(f"m{k} = c{k} * left  # {s.states[state]}", cond.span.line)
            members[state] = f"m{k}"
            if k < len(cases) - 1:
                self.line(f"left = left * (1 - c{k})", cond.span.line)
        ordered = ", ".join(members[i] for i in range(len(s.states)))
        self.line(f"{ident} = _rt.stack_memberships([{ordered}], obs.shape[0], dt, obs.device)",
                  s.span.line)

    # ------------------------------------------------------------ evidence and encode
    def evidence_function(self) -> None:
        ir = self.ir
        names = [ir.ident(s.name) for s in ir.states]
        doc = ("No abstract states: every sample has the one evidence combination." if not names
               else "Soft evidence: the product of the per-state memberships, [B, N_EVIDENCE]."
               if ir.soft else "Hard evidence: the mixed-radix index of the states, [B].")
        with self.body(_signature("evidence", ["obs", "dt", *names]), doc):
            if not names:
                self.line(f"return {self.torch('zeros')}(obs.shape[0], dtype=torch.long, "
                          "device=obs.device)")
            elif ir.soft:
                parts = [n if s.softness is not None else
                         f"{self.torch('nn.functional.one_hot')}({n}, {len(s.states)}).to(dt)"
                         for s, n in zip(ir.states, names, strict=True)]
                self.line(f"m = {parts[0]}")
                for part in parts[1:]:
                    self.line(f"m = (m.unsqueeze(-1) * {part}.unsqueeze(-2)).flatten(1)")
                self.line("return m")
            else:
                terms = [n if k == 1 else f"{n} * {k}"
                         for n, k in zip(names, ir.evidence_strides, strict=True)]
                pieces = _pack([t + " +" for t in terms[:-1]] + terms[-1:], self.room() - 12, " ")
                self.packed("return (" if len(pieces) > 1 else "return ", pieces,
                            ")" if len(pieces) > 1 else "", 8)

    def encoder(self) -> None:
        env = self.ir.checked.env
        ordered = [v.ident for v in self.values if v.ident in self.checked]
        checked = f"({', '.join(map(repr, ordered))}{',' if len(ordered) == 1 else ''})"
        if self.box:
            cols = sorted({o.index for o in self.ir.observations})
            args = ["box=True", f"columns=({', '.join(map(str, cols))}{',' if len(cols) == 1 else ''})"]
        else:
            lookup = env.obs_n <= LOOKUP_LIMIT and (
                not self.ir.soft or env.obs_n * self.ir.n_evidence <= LOOKUP_LIMIT * 16)
            args = ["box=False", f"lookup={lookup}"]
        args.append(f"checked={checked}")
        self.line()
        self.line()
        one = f"encode = _rt.Encoder(globals(), {', '.join(args)})"
        if len(one) <= WIDTH:
            self.line(one)
            return
        self.line(f"encode = _rt.Encoder(globals(), {', '.join(args[:-1])}, checked=(")
        for piece in _pack([repr(c) for c in ordered], WIDTH - 5):
            self.line(f"    {piece}{',' if piece.endswith(chr(39)) else ''}")
        self.line("))")


def _operands(conds: list[Expr]) -> list[Expr]:
    """Comparison operands in ``conds`` that are neither a name nor a constant, in order."""
    out = []
    for cond in conds:
        if cond.op == "not":
            out += _operands([cond.args[0]])
        elif cond.op in ast.LOGICAL_OPS:
            out += _operands(list(cond.args))
        elif cond.op in ast.COMPARISON_OPS:
            out += [side for side in cond.args if side.op != "ref" and not side.is_const]
    return out


def _signature(name: str, params: list[str]) -> list[str]:
    """``def name(params):``, the parameters packed under the bracket where they are many."""
    head = f"def {name}("
    pieces = _pack(params, WIDTH - len(head) - 2)
    return [(head if i == 0 else " " * len(head)) + piece for i, piece in enumerate(pieces[:-1])] + [
        (head if len(pieces) == 1 else " " * len(head)) + pieces[-1] + "):"]


def _pack(items: list[str], width: int, sep: str = ", ") -> list[str]:
    """``items`` joined by ``sep`` into as few pieces of at most ``width`` as they fit in."""
    pieces = [items[0]]
    for item in items[1:]:
        if len(pieces[-1]) + len(sep) + len(item) <= width:
            pieces[-1] += sep + item
        else:
            pieces[-1] += sep.rstrip()
            pieces.append(item)
    return pieces


def _state_constants(ir: IntuitionIR) -> dict[str, tuple[str, ...]]:
    """Per abstract state, the module constant naming each of its states (``LEAN_LEFT``),
    and under ``<state>#edges`` the name of a bins state's edges (``TILT_EDGES``)."""
    taken = {"NAME", "ENV_ID", "SOURCE_FILE", "SOURCE_TEXT", "OBS_N", "N_EVIDENCE", "TABLE",
             "VALUES", "LINE_MAP"}
    out = {}

    def unique(name: str) -> str:
        while name in taken:
            name += "_"
        taken.add(name)
        return name

    for s in ir.states:
        if s.kind == "bins":
            out[s.name + "#edges"] = (unique(f"{s.name}_EDGES".upper()),)
    for s in ir.states:
        out[s.name] = tuple(unique(f"{s.name}_{value}".upper()) for value in s.states)
    return out


def generate(ir: IntuitionIR, table: np.ndarray) -> Kernel:
    """The kernel module for ``ir`` and its exact table. The visit runs twice: the first
    finds what the module imports and what its ``states`` read, the second writes it."""
    first = _Gen(ir, table)
    first.module()
    gen = _Gen(ir, table, frozenset(first.uses), frozenset(first.state_reads_seen))
    gen.module()
    text = "\n".join(line.rstrip() for line in gen.lines).strip() + "\n"
    return Kernel(text, tuple((a, b, c) for a, b, c in gen.blocks), tuple(gen.values))
