"""Code generation: the IR and its table in, the source of a readable torch module out.

The generated module is straight-line torch code with one block per declaration of the
``.intuit`` file, each under a comment that names the line it came from
(``# cartpole.intuit:12  state lean {left, right} = threshold(theta, 0.0)``).

Nothing of the user's text is pasted as code. Names become sanitised identifiers
(``o_theta``, ``l_bearing``, ``s_lean``; see ``ir.sanitize``), numbers are printed from
their folded float values, strings (the intuition's name, env id, labels) are ``repr``
literals, and comments are stripped of control characters so that none can end early.

Expression meanings follow ``shire_dsl.lang.functions`` exactly (constant
sub-expressions are folded with its ``fold``): ``wrap`` into [-pi, pi), ``mod`` with the
sign of the divisor (``torch.remainder``), ``select`` rounds half to even and clamps,
and a non-finite ``select`` index gives NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shire_dsl import __version__
from shire_dsl.compiler.ir import IntuitionIR
from shire_dsl.lang import ast
from shire_dsl.lang.format import expr_text
from shire_dsl.lang.functions import CONSTANTS, NotConstant, fold
from shire_dsl.lang.model import AbstractState

# Tables up to this many entries are written into the module as literals; larger ones
# live in the .pt file beside it (or are handed over with ``set_table``).
EMBED_LIMIT = 4096

# Agreement counts a Discrete row as confident when the intuition's top env action has
# more than 1/n + CONFIDENCE_MARGIN * (1 - 1/n) of the action-level distribution.
CONFIDENCE_MARGIN = 0.1

# Row lookups use index_select, several times faster on CPU than t[idx] for these shapes.

# A Discrete observation space up to this size is encoded through a lookup table built
# once per device and dtype over all its values (the same code computes the table).
LOOKUP_LIMIT = 1 << 20

# log(p) is taken of p clamped to at least this (cross-entropy loss).
LOG_FLOOR = 1e-8


def lit(v: float | bool) -> str:
    """A Python literal for a folded constant (inf and NaN through ``math``)."""
    if isinstance(v, bool):
        return repr(v)
    v = float(v)
    if math.isnan(v):
        return "math.nan"
    if math.isinf(v):
        return "math.inf" if v > 0 else "(-math.inf)"
    text = repr(v)
    return f"({text})" if text.startswith("-") else text


def _num(v: float) -> ast.Number:
    return ast.Number(float(v), repr(float(v)))


@dataclass(frozen=True)
class _E:
    """An emitted expression: Python source, or a folded constant (``const`` not None)."""

    code: str
    const: float | None = None
    kind: str = "num"  # "num" | "bool"

    @property
    def is_const(self) -> bool:
        return self.const is not None


def _c(value: float, kind: str = "num") -> _E:
    v = float(value)
    return _E(lit(bool(v)) if kind == "bool" else lit(v), v, kind)


@dataclass
class _Value:
    """One entry of the tuple ``_values`` returns: what it is, for checks and traces."""

    ident: str
    name: str
    kind: str  # "observation" | "let" | "input"
    label: str
    span: tuple[int, int, int, int]
    numeric: bool  # bool lets are never non-finite


class _Gen:
    def __init__(self, ir: IntuitionIR, table: np.ndarray):
        self.ir = ir
        self.table = table
        self.lines: list[str] = []
        self.depth = 0
        self.env: dict[str, _E] = {}  # user name (or hoisted key) -> emitted value
        self.digits: dict[str, tuple[str, int]] = {}  # decode digit -> (int ident, radix)
        self.values: list[_Value] = []
        self.hoisted: dict[int, str] = {}  # id(operand expr) -> env key
        self.bool_lets: dict[str, ast.Expr] = {}  # bool let -> hoisted expression
        self.select_consts: list[tuple[float, ...]] = []
        self.bins_edges: dict[str, tuple[float, ...]] = {}
        self.state_inputs: dict[str, str] = {}  # threshold/bins state -> the code of its input
        self.checked_positions: tuple[int, ...] = ()
        self.needs_dt_dev = False
        self.last_line = 0
        self.n_tmp = 0
        self.tmp_prefix = "t"

    # ------------------------------------------------------------ output
    def w(self, text: str = "") -> None:
        self.lines.append(("    " * self.depth + text) if text else "")

    def comment(self, line: int, text: str | None = None) -> None:
        if text is None and line == self.last_line:
            return  # one pointer per source line, not one per thing on it
        self.last_line = line if text is None else 0
        body = self.ir.line_text(line) if text is None else text
        body = "".join(ch if ch.isprintable() else " " for ch in body)
        self.w(f"# {self.ir.where(line)}  {body}".rstrip())

    # ------------------------------------------------------------ expressions
    def fold_node(self, node: ast.Expr) -> float:
        return float(fold(node))

    def tensor(self, e: _E) -> str:
        """``e`` as code that is a tensor (constants become 0-dim tensors of dt on dev)."""
        if e.is_const:
            self.needs_dt_dev = True
            if e.kind == "bool":
                return f"torch.tensor({lit(bool(e.const))}, device=dev)"
            return f"torch.tensor({lit(e.const)}, dtype=dt, device=dev)"
        return e.code

    def emit(self, e: ast.Expr) -> _E:
        if id(e) in self.hoisted:  # an operand computed into its own value
            return self.env[self.hoisted[id(e)]]
        if isinstance(e, ast.Number):
            return _c(e.value)
        if isinstance(e, ast.Name):
            if e.id in CONSTANTS:
                return _c(CONSTANTS[e.id])
            return self.env[e.id]
        if isinstance(e, ast.Unary):
            x = self.emit(e.operand)
            if x.is_const:
                return _c(self.fold_node(ast.Unary(e.op, _num(x.const))), x.kind)
            if e.op == "-":
                return _E(f"(-{x.code})")
            if e.op == "+":
                return x
            return _E(f"(~{x.code})", kind="bool")
        if isinstance(e, ast.Binary):
            return self.binary(e)
        if isinstance(e, ast.Call):
            return self.call(e)
        raise AssertionError(e)  # pragma: no cover

    def binary(self, e: ast.Binary) -> _E:
        a, b = self.emit(e.left), self.emit(e.right)
        op = e.op
        if a.is_const and b.is_const:
            v = self.fold_node(ast.Binary(op, _num(a.const), _num(b.const)))
            return _c(v, "bool" if op in ast.COMPARISON_OPS or op in ast.LOGICAL_OPS else "num")
        if op in ast.LOGICAL_OPS:
            const, other = (a, b) if a.is_const else (b, a)
            if const.is_const:  # and/or with a constant side: decided now or the other side
                truth = bool(const.const)
                if op == "and":
                    return other if truth else _c(0.0, "bool")
                return _c(1.0, "bool") if truth else other
            return _E(f"({a.code} {'&' if op == 'and' else '|'} {b.code})", kind="bool")
        kind = "bool" if op in ast.COMPARISON_OPS else "num"
        return _E(f"({a.code} {op} {b.code})", kind=kind)

    def call(self, e: ast.Call) -> _E:
        name = e.func.name
        args = [self.emit(a) for a in e.args]
        if all(a.is_const for a in args) and name != "where":
            return _c(self.fold_node(ast.Call(e.func, tuple(_num(a.const) for a in args))))
        if name in ("abs", "sign", "sqrt", "floor", "sin", "cos", "exp"):
            return _E(f"torch.{name}({args[0].code})")
        if name == "wrap":
            return _E(f"_wrap({args[0].code})")
        if name in ("atan2", "hypot"):
            return _E(f"torch.{name}({self.tensor(args[0])}, {self.tensor(args[1])})")
        if name == "mod":
            x, m = args
            return _E(f"torch.remainder({self.tensor(x)}, {m.code})")
        if name in ("min", "max"):
            tensors = [a.code for a in args if not a.is_const]
            consts = [a.const for a in args if a.is_const]
            code = tensors[0]
            for t in tensors[1:]:
                code = f"torch.{'minimum' if name == 'min' else 'maximum'}({code}, {t})"
            if consts:
                bound = min(consts) if name == "min" else max(consts)
                code = f"torch.clamp({code}, {'max' if name == 'min' else 'min'}={lit(bound)})"
            return _E(code)
        if name == "clip":
            x, lo, hi = args
            if not x.is_const and lo.is_const and hi.is_const:
                return _E(f"torch.clamp({x.code}, {lit(lo.const)}, {lit(hi.const)})")
            return _E(f"torch.minimum(torch.maximum({self.tensor(x)}, {self.tensor(lo)}), "
                      f"{self.tensor(hi)})")
        if name == "select":
            return self.select(e, args)
        if name == "where":
            cond, a, b = args
            if cond.is_const:
                return a if cond.const else b
            if a.is_const and b.is_const:
                return _E(f"torch.where({cond.code}, {self.tensor(a)}, {lit(b.const)})")
            return _E(f"torch.where({cond.code}, {a.code}, {b.code})")
        raise AssertionError(name)  # pragma: no cover

    def select(self, e: ast.Call, args: list[_E]) -> _E:
        index, options = args[0], args[1:]
        n = len(options)
        if index.is_const:  # the folded index picks one option now
            i = index.const
            if not math.isfinite(i):
                return _c(math.nan)
            return options[min(max(round(i), 0), n - 1)]
        arg0 = e.args[0]
        exact = isinstance(arg0, ast.Name) and arg0.id in self.digits
        if exact:  # a decode digit: already a whole number in [0, radix)
            ident, radix = self.digits[arg0.id]
            idx = ident if radix <= n else f"{ident}.clamp(max={n - 1})"
        else:
            idx = f"_select_index({index.code}, {n})"
        if all(o.is_const for o in options):
            self.select_consts.append(tuple(o.const for o in options))
            code = f"K.select_{len(self.select_consts) - 1}.index_select(0, {idx})"
        else:
            stacked = ", ".join(self.tensor(o) for o in options)
            code = (f"torch.stack(torch.broadcast_tensors({stacked}), -1)"
                    f".gather(-1, {idx}.unsqueeze(-1)).squeeze(-1)")
        if not exact:  # fold's meaning: a NaN or infinite index selects NaN
            code = f"torch.where(torch.isfinite({index.code}), {code}, math.nan)"
        return _E(code)

    # ------------------------------------------------------------ soft conditions
    def soft(self, e: ast.Expr, inv_t: float) -> _E:
        """A condition as a membership in [0, 1]: comparisons through a sigmoid."""
        if isinstance(e, ast.Name) and e.id in self.bool_lets:
            return self.soft(self.bool_lets[e.id], inv_t)
        if isinstance(e, ast.Unary) and e.op == "not":
            x = self.soft(e.operand, inv_t)
            return _c(1.0 - x.const) if x.is_const else _E(f"(1 - {x.code})")
        if isinstance(e, ast.Binary) and e.op in ast.LOGICAL_OPS:
            a, b = self.soft(e.left, inv_t), self.soft(e.right, inv_t)
            if a.is_const and b.is_const:
                x, y = a.const, b.const
                return _c(x * y if e.op == "and" else x + y - x * y)
            const, other = (a, b) if a.is_const else (b, a)
            if const.is_const:
                if e.op == "and":
                    return other if const.const == 1.0 else (
                        _c(0.0) if const.const == 0.0 else _E(f"({lit(const.const)} * {other.code})"))
                if const.const == 1.0 or const.const == 0.0:
                    return _c(1.0) if const.const == 1.0 else other
                other = self.bind(other)
                return _E(f"({lit(const.const)} + {other.code} - {lit(const.const)} * {other.code})")
            if e.op == "and":
                return _E(f"({a.code} * {b.code})")
            a, b = self.bind(a), self.bind(b)  # `or` reads each side twice
            return _E(f"({a.code} + {b.code} - {a.code} * {b.code})")
        if isinstance(e, ast.Binary) and e.op in ("<", "<=", ">", ">="):
            a, b = self.emit(e.left), self.emit(e.right)
            lo, hi = (a, b) if e.op in ("<", "<=") else (b, a)
            if a.is_const and b.is_const:  # softened like any comparison, folded now
                z = (hi.const - lo.const) * inv_t
                return _c(math.nan if math.isnan(z) else 1 / (1 + math.exp(-z)) if z >= 0
                          else math.exp(z) / (1 + math.exp(z)))
            return _E(f"torch.sigmoid(({hi.code} - {lo.code}) * {lit(inv_t)})")
        # == and != stay hard; so does anything already constant.
        x = self.emit(e)
        if x.is_const:
            return _c(float(bool(x.const)))
        return _E(f"{x.code}.to(dt)")

    def bind(self, e: _E) -> _E:
        """``e`` in a temporary of the soft condition being written, unless it is a name."""
        if e.is_const or e.code.isidentifier():
            return e
        self.n_tmp += 1
        name = f"{self.tmp_prefix}_t{self.n_tmp}"
        self.w(f"{name} = {e.code}")
        return _E(name, kind=e.kind)

    # ------------------------------------------------------------ hoisting
    def has_hoistable(self, cond: ast.Expr) -> bool:
        out: list = []
        self.hoist_operands(cond, "", "", None, out)
        return bool(out)

    def hoist_operands(self, cond: ast.Expr, owner: str, label: str, line_span, out: list) -> None:
        """Give every comparison operand in ``cond`` that is not a name or constant its own
        value, so that it is checked for NaN/inf and shown by traces."""
        if isinstance(cond, ast.Unary):
            self.hoist_operands(cond.operand, owner, label, line_span, out)
        elif isinstance(cond, ast.Binary) and cond.op in ast.LOGICAL_OPS:
            self.hoist_operands(cond.left, owner, label, line_span, out)
            self.hoist_operands(cond.right, owner, label, line_span, out)
        elif isinstance(cond, ast.Binary) and cond.op in ast.COMPARISON_OPS:
            for side in (cond.left, cond.right):
                if isinstance(side, ast.Name):
                    continue
                if _is_constant(side):
                    continue
                out.append((side, f"{label}: operand {expr_text(side)}", line_span))

    # ------------------------------------------------------------ the module
    def generate(self) -> str:
        self.header()
        self.w("import math")
        self.w()
        self.w("import torch")
        self.w()
        self.w("from shire_dsl.compiler import runtime as _rt")
        self.w()
        self.constants()
        self.preamble()
        self.values_function()
        self.states_function()
        self.encode_functions()
        self.policy_functions()
        self.loss_functions()
        self.rows_functions()
        self.tensors_class()
        mark = self.lines.index(_PREAMBLE_MARK)
        rest = "\n".join(self.lines[mark + 1:])
        helpers = [code for name, code in _HELPERS.items() if f"{name}(" in rest]
        self.lines[mark:mark + 1] = ["\n\n".join(helpers), ""] if helpers else []
        text = "\n".join(line.rstrip() for line in self.lines).strip() + "\n"
        while "\n\n\n\n" in text:  # at most two blank lines between blocks
            text = text.replace("\n\n\n\n", "\n\n\n")
        return text

    def header(self) -> None:
        ir = self.ir
        doc = ("A compiled intuition kernel (NAME, ENV_ID and SOURCE_FILE say which).\n\n"
               "encode(obs) -> evidence index [B] (int64), or memberships [B, N_EVIDENCE] when a\n"
               "    state is soft\n"
               "intuition(obs) -> q [B, N_CONFIGS], the intuitive distribution over action\n"
               "    configurations\n"
               "policy_probs(dist) -> p [B, N_CONFIGS], induced by the policy (differentiable)\n"
               "loss(obs, dist) -> the intuition loss, a scalar\n"
               "prepare(obs) / loss_from_prepared(q, dist) / agreement(q, dist) /\n"
               "    preferred_action(obs): the same, split (q once per rollout)\n"
               "aux_rows(obs) / loss_from_rows(rows, dist), agreement_rows(obs) /\n"
               "    agreement_from_rows(targets, dist): PPO's split, with every per-sample\n"
               "    constant computed once per rollout; loss_from_log_probs(rows, log_probs,\n"
               "    probs) (Discrete) and loss_from_normal(rows, loc, scale) (Box) are its\n"
               "    unchecked hot path\n")
        self.w(f"# intuition {ir.name}: generated by shire-dsl {__version__}; do not edit, recompile")
        self.w("# with `shire compile`.")
        self.w('"""' + doc + '"""')
        self.w("# This module was generated from the checked intuition, never from its raw text:")
        self.w("# user names appear only as sanitised identifiers, user strings only as repr()")
        self.w("# literals, numbers only as folded floats. shire_dsl loads it with exec() into a")
        self.w("# fresh module; `shire compile` writes it to a file that imports like any other.")

    def constants(self) -> None:
        ir = self.ir
        ck = ir.checked
        w = self.w
        w(f"NAME = {ir.name!r}")
        w(f"ENV_ID = {ir.env_id!r}")
        w(f"SOURCE_FILE = {ir.file!r}")
        w("SOURCE_TEXT = None  # the .intuit text, set by shire_dsl.load (used in error messages)")
        w(f"OBS_KIND = {ck.env.obs_kind!r}  # {'Box' if ck.env.obs_kind == 'box' else 'Discrete'}"
          f" observation: {ck.env.describe_obs()}")
        w(f"OBS_N = {ck.env.obs_n}  # Box: components; Discrete: n")
        w(f"ACTION_KIND = {ck.env.action_kind!r}  # {ck.env.describe_actions()}")
        w(f"N_ACTIONS = {ck.env.action_n}  # Discrete: actions; Box: dimensions")
        w()
        w("# The evidence: abstract states in declaration order, first most significant.")
        w("STATES = (")
        for s in ir.states:
            w(f"    ({s.name!r}, {tuple(s.states)!r}),")
        w(")")
        w("# The configurations: action nodes in declaration order, first most significant.")
        w("ACTION_NODES = (")
        for n in ir.action_nodes:
            w(f"    ({n.name!r}, {tuple(n.states)!r}),")
        w(")")
        w(f"N_EVIDENCE = {ir.n_evidence}")
        w(f"N_CONFIGS = {ir.n_configs}")
        w(f"EVIDENCE_STRIDES = {ir.evidence_strides!r}")
        w(f"CONFIG_STRIDES = {ir.config_strides!r}")
        w(f"SOFT = {ir.soft!r}  # True: encode() gives memberships, not indices")
        w()
        if ir.is_box_action:
            w("# Box: action node k's sign is dimension BOX_DIMS[k] (first state: negative).")
            w(f"BOX_DIMS = {ir.box_dims!r}")
        else:
            w("# Discrete: env action a is configuration ACTION_CONFIG[a].")
            w(f"ACTION_CONFIG = {ir.action_configs!r}")
            for line in ir.checked.action_map.lines:
                self.comment(line)
        w()
        loss = ck.loss
        w(f"LOSS = {loss.kind!r}")
        w(f"MARGIN = {lit(loss.margin)}")
        w("# Hinge columns (action node, state, weight): one-vs-rest over the states of a node")
        w("# with S > 2 states (weight w / S each); one column for a two-state node, whose")
        w("# one-vs-rest terms are equal, so that it is exactly the paper's binary hinge.")
        w("HINGE_COLUMNS = (")
        weights = dict(loss.weights)
        for k, n in enumerate(ir.action_nodes):
            wk = weights.get(n.name, 1.0)
            if len(n.states) == 2:
                w(f"    ({k}, 1, {lit(wk)}),  # {n.name}={n.states[1]}")
            else:
                for j, sname in enumerate(n.states):
                    w(f"    ({k}, {j}, {lit(wk / len(n.states))}),  # {n.name}={sname}")
        w(")")
        w(f"CONFIDENCE_MARGIN = {lit(CONFIDENCE_MARGIN)}")
        w(f"LOG_FLOOR = {lit(LOG_FLOOR)}")
        w()
        self.row_constants()
        w("# q(c | e), the exact posterior over action configurations for every evidence")
        w("# combination, hidden nodes marginalised (checked against pgmpy's VariableElimination).")
        if self.table.size <= EMBED_LIMIT:
            w("# Rows: evidence combinations; columns: " + " | ".join(
                ir.config_label(c) for c in range(min(ir.n_configs, 8)))
              + (" | ..." if ir.n_configs > 8 else ""))
            w("TABLE = (")
            for e in range(ir.n_evidence):
                row = ", ".join(repr(float(x)) for x in self.table[e])
                comma = "," if ir.n_configs == 1 else ""
                w(f"    ({row}{comma}),  # {_clean(ir.evidence_label(e))}")
            w(")")
        else:
            w("TABLE = None  # too large to embed: read from the .pt file beside this module")
        w()

    @property
    def row_kind(self) -> str:
        """How the loss reads PPO's rows (see ``row_constants``)."""
        ir = self.ir
        if ir.checked.loss.kind == "hinge":
            return "hinge" if ir.is_box_action or ir.checked.loss.margin < 1.0 else "affine"
        if ir.is_box_action or len(set(ir.action_configs)) < len(ir.action_configs):
            return "ce_configs"  # log p(c) is not one action's log pi
        return "ce_actions"

    def row_constants(self) -> None:
        w = self.w
        kind = self.row_kind
        w("# PPO's rows (aux_rows): per sample, the loss's constants, computed once per rollout so")
        w("# that a minibatch costs a few ops. Each is stored times the number of columns (and")
        w("# negated for the cross-entropy), so that one mean over [B, LOSS_COLUMNS] is the loss:")
        if kind == "affine":
            w("#   H[b, a]: with MARGIN >= 1 >= |z| no hinge term clips, so the loss is affine in pi,")
            w("#   mean_b sum_a H[b, a] pi(a | s_b), H = sum_j w_j (MARGIN |t_j| - t_j (2 [a -> j] - 1)).")
            w("LOSS_COLUMNS = N_ACTIONS")
        elif kind == "hinge":
            w("#   C_j = MARGIN w_j |t_j| for each hinge column j, then g_j = w_j t_j (t = 2 q_j - 1):")
            w("#   mean_b sum_j max(0, C_j - g_j z_j) is mean_b sum_j w_j |t_j| max(0, MARGIN - y_j z_j).")
            w("LOSS_COLUMNS = 2 * len(HINGE_COLUMNS)")
        elif kind == "ce_actions":
            w("#   W[b, a] = q~(the configuration of a), each reachable configuration being one")
            w("#   action's: the loss is -mean_b sum_a W[b, a] log max(pi(a | s_b), LOG_FLOOR).")
            w("LOSS_COLUMNS = N_ACTIONS")
        else:
            w("#   q~[b, c]: the loss is -mean_b sum_c q~[b, c] log max(p(c | s_b), LOG_FLOOR).")
            w("LOSS_COLUMNS = N_CONFIGS")
        w()

    def preamble(self) -> None:
        self.w(_PREAMBLE_MARK)  # replaced by the helpers the module turns out to use

    # ------------------------------------------------------------ values
    def values_function(self) -> None:
        """``_values(obs, dt)``: observation components, lets and state inputs."""
        ir = self.ir
        self.w()
        self.w()
        self.w("def _values(obs, dt):")
        self.last_line = 0
        self.depth = 1
        self.w('"""Observation components, lets and abstract-state inputs (see VALUES)."""')
        body_start = len(self.lines)
        box = ir.checked.env.obs_kind == "box"
        used = sorted({o.index for o in ir.observations}) if box else []
        lo = used[0] if used else 0
        if len(used) > 1:
            # One copy makes every component a contiguous row, which the elementwise ops and
            # bucketize below run faster on than on strided columns.
            self.w(f"cols = obs[:, {lo}:{used[-1] + 1}].T.contiguous()")

        for o in ir.observations:
            ident = ir.ident(o.name)
            self.comment(o.span.line)
            label = f"observation '{o.name}' (obs[{o.index}])"
            if box and len(used) > 1:
                self.w(f"{ident} = cols[{o.index - lo}]  # obs[:, {o.index}]")
            elif box:
                self.w(f"{ident} = obs[:, {o.index}].contiguous()")
            else:
                div, radix = o.divisor, o.radix
                expr = "obs" if div == 1 else f"torch.div(obs, {div}, rounding_mode='floor')"
                if o.digit != 0:
                    expr = f"{expr} % {radix}" if div == 1 else f"({expr}) % {radix}"
                self.w(f"{ident}_i = {expr}  # digit {o.digit} of the decode, in [0, {radix})")
                self.w(f"{ident} = {ident}_i.to(dt)")
                self.digits[o.name] = (f"{ident}_i", radix)
                label = f"observation '{o.name}' (digit {o.digit} of decode)"
            self.env[o.name] = _E(ident)
            self.values.append(_Value(ident, o.name, "observation", label, _span(o.span), True))

        for let in ir.lets:
            ident = ir.ident(let.name)
            expr = let.expr
            self.comment(let.span.line)
            if let.type == "bool":
                self.hoist_all(expr, let.name, f"let '{let.name}'", _span(let.span))
                self.bool_lets[let.name] = expr
            e = self.emit(expr)
            if e.is_const:
                value = bool(e.const) if let.type == "bool" else e.const
                self.env[let.name] = _c(e.const, "bool" if let.type == "bool" else "num")
                self.w(f"{ident} = {lit(value)}  # constant")
            else:
                self.env[let.name] = _E(ident, kind="bool" if let.type == "bool" else "num")
                self.w(f"{ident} = {e.code}")
            self.values.append(_Value(ident, let.name, "let", f"let '{let.name}'", _span(let.span),
                                      let.type != "bool"))

        for s in ir.states:
            self.state_input(s)

        self.w(f"return {_tuple([v.ident for v in self.values])}")
        if self.needs_dt_dev:
            self.lines.insert(body_start, "    dev = obs.device")
        if self.select_consts:
            self.lines.insert(body_start, "    K = _tensors(obs.device, dt)")
        self.depth = 0
        self.w()
        self.w()
        self.values_meta()

    def hoist_all(self, cond: ast.Expr, owner: str, label: str, span) -> None:
        """Compute the comparison operands of ``cond`` into values ``h<k>_<owner>``."""
        out: list = []
        self.hoist_operands(cond, owner, label, span, out)
        for k, (side, text, sp) in enumerate(out):
            ident = f"h{k}_{self.ir.ident(owner)[2:]}"
            e = self.emit(side)
            self.w(f"{ident} = {self.full(e)}  # {_clean(text)}")
            key = f"{owner}#{k}"
            self.hoisted[id(side)] = key
            self.env[key] = _E(ident)
            self.values.append(_Value(ident, key, "input", text, sp, True))

    def state_input(self, s: AbstractState) -> None:
        """Compute what state ``s`` reads into named values."""
        ir = self.ir
        sp = _span(s.span)
        if s.kind == "cases":
            conds = [c for _, c in s.cases if c is not None]
            cond = conds[0] if len(conds) == 1 else None
            for c in conds[1:]:  # one pass over all the conditions, as if joined by 'and'
                cond = ast.Binary("and", cond or conds[0], c)
            if cond is not None and self.has_hoistable(cond):
                self.comment(s.span.line)
                self.hoist_all(cond, s.name, f"state '{s.name}'", sp)
            return
        assert s.value is not None
        if isinstance(s.value, ast.Name) and not self.emit(s.value).is_const:
            self.state_inputs[s.name] = self.env[s.value.id].code
            return
        ident = f"x_{ir.ident(s.name)[2:]}"
        self.comment(s.span.line)
        e = self.emit(s.value)
        self.w(f"{ident} = {self.full(e)}")
        self.state_inputs[s.name] = ident
        self.values.append(_Value(ident, s.name, "input", f"the {s.kind} input of state '{s.name}'",
                                  sp, True))

    def full(self, e: _E) -> str:
        """A [B] tensor for a state input, even when it folded to a constant."""
        if e.is_const:
            self.needs_dt_dev = True
            return f"torch.full((obs.shape[0],), {lit(e.const)}, dtype=dt, device=dev)"
        return e.code

    def values_meta(self) -> None:
        w = self.w
        w("# What _values returns, in order: (name, kind, label, (line, col, end_line, end_col),")
        w("# numeric). The finiteness check sums CHECKED entries (and the observations used).")
        w("VALUES = (")
        for v in self.values:
            w(f"    ({v.name!r}, {v.kind!r}, {v.label!r}, {v.span!r}, {v.numeric!r}),")
        w(")")
        ir = self.ir
        inputs = set()
        for s in ir.states:
            if s.kind == "cases":
                for _, cond in s.cases:
                    inputs |= self.cond_names(cond)
            else:
                inputs.add(self.state_inputs[s.name])
        obs_idents = {self.ir.ident(o.name) for o in ir.observations}
        checked = tuple(i for i, v in enumerate(self.values)
                        if v.ident in inputs and v.numeric and v.ident not in obs_idents)
        self.checked_positions = checked
        w(f"CHECKED = {checked!r}")
        cols = tuple(sorted({o.index for o in ir.observations})) if ir.checked.env.obs_kind == "box" else ()
        w(f"OBS_COLUMNS = {cols!r}  # Box components the intuition reads")
        w()

    def cond_names(self, cond: ast.Expr | None) -> set[str]:
        """Idents of the numeric values a condition compares (through bool lets)."""
        out: set[str] = set()

        def walk(e):
            if e is None:
                return
            if isinstance(e, ast.Unary):
                walk(e.operand)
            elif isinstance(e, ast.Binary) and e.op in ast.LOGICAL_OPS:
                walk(e.left)
                walk(e.right)
            elif isinstance(e, ast.Binary) and e.op in ast.COMPARISON_OPS:
                for side in (e.left, e.right):
                    v = self.emit(side)
                    if not v.is_const:
                        out.add(v.code)
            elif isinstance(e, ast.Name) and e.id in self.bool_lets:
                walk(self.bool_lets[e.id])

        walk(cond)
        return out

    # ------------------------------------------------------------ states
    def states_function(self) -> None:
        ir = self.ir
        w = self.w
        w()
        w("def _states(obs, v, dt):")
        self.last_line = 0
        self.depth = 1
        w('"""Per abstract state: its index [B] (hard) or memberships [B, S] (soft)."""')
        names = [v.ident for v in self.values]
        if names:
            w(f"{_tuple(names)} = v")
        if any(s.kind == "bins" for s in ir.states):
            w("K = _tensors(obs.device, dt)")
        outs = []
        for s in ir.states:
            ident = ir.ident(s.name)
            self.comment(s.span.line)
            soft = s.softness is not None
            inv_t = 1.0 / s.softness if soft else 0.0
            if s.kind == "threshold":
                x = self.state_inputs[s.name]
                t = s.edges[0]
                if soft:
                    w(f"{ident}_up = torch.sigmoid(({x} - {lit(t)}) * {lit(inv_t)})"
                      f"  # softness {lit(s.softness)}")
                    w(f"{ident} = torch.stack([1 - {ident}_up, {ident}_up], -1)")
                else:
                    w(f"{ident} = ({x} >= {lit(t)}).long()  # {s.states[0]} below {lit(t)}")
            elif s.kind == "bins":
                x = self.state_inputs[s.name]
                self.bins_edges[s.name] = s.edges
                if soft:
                    w(f"{ident} = _soft_bins({x}, K.edges_{ident}, {lit(inv_t)})"
                      f"  # softness {lit(s.softness)}")
                else:
                    w(f"{ident} = torch.bucketize({x}, K.edges_{ident}, right=True)"
                      "  # state i: edge[i-1] <= x < edge[i]")
            else:
                self.cases_code(s, ident, soft, inv_t)
            outs.append(ident)
        w(f"return {_tuple(outs)}")
        self.depth = 0
        w()

    def cases_code(self, s: AbstractState, ident: str, soft: bool, inv_t: float) -> None:
        w = self.w
        conds = [(i, c) for i, c in s.cases]
        for _, cond in conds:
            if cond is not None:
                self.comment(cond.span.line)
        if not soft:
            # The first case whose condition holds; the last case is `otherwise`.
            expr = str(conds[-1][0])
            for state_idx, cond in reversed(conds[:-1]):
                c = self.emit(cond)
                if c.is_const:
                    if c.const:
                        expr = str(state_idx)
                    continue
                expr = f"torch.where({c.code}, {state_idx}, {expr})"
            if expr.isdigit():
                expr = f"torch.full((obs.shape[0],), {expr}, dtype=torch.long, device=obs.device)"
            w(f"{ident} = {expr}  # first case that holds, in order")
            return
        w(f"# soft cases (softness {lit(s.softness)}): case i has c_i * prod_(j<i) (1 - c_j)")
        w(f"{ident}_left = 1.0  # membership not yet taken by an earlier case")
        members: dict[int, str] = {}
        for k, (state_idx, cond) in enumerate(conds):
            name = f"{ident}_{k}"
            if cond is None:
                w(f"{name} = {ident}_left  # {s.states[state_idx]} otherwise")
            else:
                self.tmp_prefix = f"{ident}_c{k}"
                c = self.soft(cond, inv_t)
                w(f"{ident}_c{k} = {c.code}  # {_clean(expr_text(cond))}")
                w(f"{name} = {ident}_c{k} * {ident}_left  # {s.states[state_idx]}")
                if k < len(conds) - 1:
                    w(f"{ident}_left = {ident}_left * (1 - {ident}_c{k})")
            members[state_idx] = name
        ordered = ", ".join(members[i] for i in range(len(s.states)))
        w(f"{ident} = _stack_probs([{ordered}], obs.shape[0], dt, obs.device)")

    # ------------------------------------------------------------ encode and friends
    @property
    def lookup(self) -> bool:
        """Whether a Discrete observation is encoded through a table over all its values."""
        env = self.ir.checked.env
        if env.obs_kind != "discrete" or env.obs_n > LOOKUP_LIMIT:
            return False
        return not self.ir.soft or env.obs_n * self.ir.n_evidence <= LOOKUP_LIMIT * 16

    def encode_functions(self) -> None:
        ir = self.ir
        w = self.w
        box = ir.checked.env.obs_kind == "box"
        w()
        w()
        w("def _direct(obs, dt):")
        self.depth = 1
        w('"""Evidence computed from the observations: checked values, then the states."""')
        w("v = _values(obs, dt)")
        sums = []
        if box and len(ir.observations) == 1:
            sums.append("v[0].sum()")  # the one component, already a contiguous copy
        elif box and ir.observations:
            cols = sorted({o.index for o in ir.observations})
            if cols == list(range(ir.checked.env.obs_n)):
                sums.append("obs.sum()")
            elif cols == list(range(cols[0], cols[-1] + 1)):
                sums.append(f"obs[:, {cols[0]}:{cols[-1] + 1}].sum()")
            else:
                sums.append("obs[:, OBS_COLUMNS].sum()")
        sums += [f"v[{i}].sum()" for i in self.checked_positions]
        if sums:
            w("# NaN or inf in any input makes its sum non-finite: one reduction per input. A sum")
            w("# that merely overflows costs the exact check, which then finds nothing wrong.")
            w(f"if not math.isfinite({' + '.join(sums)}):")
            w("    _rt.check_finite(globals(), obs, v)")
        w("return _combine(obs, _states(obs, v, dt), dt)")
        self.depth = 0
        w()
        w()
        w("def _combine(obs, parts, dt):")
        self.depth = 1
        if not ir.states:
            w('"""No abstract states: every sample has the one evidence combination."""')
            w("return torch.zeros(obs.shape[0], dtype=torch.long, device=obs.device)")
        elif ir.soft:
            w('"""Soft evidence: the product of the per-state memberships, [B, N_EVIDENCE]."""')
            first = ir.states[0]
            w(f"m = {_as_members(first, 'parts[0]')}")
            for i, st in enumerate(ir.states[1:], start=1):
                w(f"m = (m.unsqueeze(-1) * {_as_members(st, f'parts[{i}]')}.unsqueeze(-2)).flatten(1)")
            w("return m")
        else:
            w('"""Hard evidence: the mixed-radix index of the states, [B]."""')
            terms = [f"parts[{i}]" if stride == 1 else f"parts[{i}] * {stride}"
                     for i, stride in enumerate(ir.evidence_strides)]
            w(f"return {' + '.join(terms)}")
        self.depth = 0
        w()
        w()
        if self.lookup:
            w("def _lookup(obs, dtype):")
            w('    """(obs, L): the checked observations and the tables over all OBS_N values."""')
            w("    obs, dt = _rt.discrete_obs(obs, OBS_N, ENV_ID, dtype)")
            w("    L = _lookups(obs.device, dt)")
            w("    if L.bad is not None and bool(L.bad[obs].any()):")
            w("        _direct(obs, dt)  # raises the error that names the value and the sample")
            w("    return obs, L, dt")
            w()
            w()
            w("def _encode(obs, dtype=None):")
            w('    """(evidence, dt). A Discrete observation has only OBS_N values: look it up."""')
            w("    obs, L, dt = _lookup(obs, dtype)")
            w("    return L.evidence.index_select(0, obs), dt")
        else:
            w("def _encode(obs, dtype=None):")
            w('    """(evidence, dt): evidence indices [B] or memberships [B, N_EVIDENCE]."""')
            if box:
                w("    obs, dt = _rt.box_obs(obs, OBS_N, ENV_ID, dtype)")
            else:
                w("    obs, dt = _rt.discrete_obs(obs, OBS_N, ENV_ID, dtype)")
            w("    return _direct(obs, dt), dt")
        w()
        w()
        w("def encode(obs, dtype=None):")
        w('    """The evidence of a batch: indices [B] (int64), or memberships [B, N_EVIDENCE]."""')
        w("    return _encode(obs, dtype)[0]")
        w()
        w()
        w("def intuition(obs, dtype=None):")
        w('    """q [B, N_CONFIGS]: the intuitive distribution over action configurations."""')
        if self.lookup:
            w("    obs, L, dt = _lookup(obs, dtype)")
            w("    return L.q.index_select(0, obs)")
        else:
            w("    e, dt = _encode(obs, dtype)")
            w("    K = _tensors(e.device, dt)")
            w("    return " + ("e @ K.table" if ir.soft else "K.table.index_select(0, e)"))
        w()
        w()
        w("def prepare(obs):")
        w('    """Once per rollout: q [N, N_CONFIGS] (float32) for the whole buffer."""')
        w("    with torch.no_grad():")
        w("        return intuition(obs, torch.float32)")
        w()
        w()
        w("def preferred_action(obs):")
        if ir.is_box_action:
            w('    """Per sample, the sign [B, N_ACTIONS] each dimension should take (0: free or')
            w('    undecided)."""')
            w("    with torch.no_grad():")
            w("        q = intuition(obs)")
            w("        K = _tensors(q.device, q.dtype)")
            w("        t = 2 * (q @ K.q_cols) - 1")
            w("        signs = torch.where(t.abs() > 1e-6, torch.sign(t), 0.0)  # 0: no preference")
            w("        out = torch.zeros(q.shape[0], N_ACTIONS, dtype=q.dtype, device=q.device)")
            w("        out[:, K.box_dims] = signs")
            w("        return out")
        else:
            w('    """Per sample, the env action [B] the intuition prefers (first on ties)."""')
            w("    with torch.no_grad():")
            w("        q = intuition(obs)")
            w("        K = _tensors(q.device, q.dtype)")
            w("        return (q @ K.config_to_action).argmax(-1)")

    def policy_functions(self) -> None:
        ir = self.ir
        w = self.w
        w()
        w()
        if ir.is_box_action:
            w("def _normal(dist):")
            w("    while isinstance(dist, torch.distributions.Independent):")
            w("        dist = dist.base_dist")
            w("    if not isinstance(dist, torch.distributions.Normal):")
            w("        raise TypeError(f'{ENV_ID} has Box actions: the policy distribution must be a'")
            w("                        f' torch.distributions.Normal, not {type(dist).__name__}')")
            w("    loc, scale = dist.loc, dist.scale")
            w("    if loc.dim() != 2 or loc.shape[-1] != N_ACTIONS:")
            w("        raise ValueError(f'{ENV_ID}: expected loc of shape [B, {N_ACTIONS}], '")
            w("                         f'got {list(loc.shape)}')")
            w("    return loc, scale.expand_as(loc)")
            w()
            w()
            partial = ir.box_dims != tuple(range(ir.n_actions))
            ident = "[..., K.box_dims]" if partial else ""  # scale may be [B, D] or [D]
            w("def _positive(loc, scale):")
            w('    """P(dimension > 0) = Phi(mu / sigma) for each action node, [B, K]."""')
            if partial:
                w("    K = _tensors(loc.device, loc.dtype)")
            w(f"    return 0.5 * torch.erfc(-loc{ident} / (scale{ident} * math.sqrt(2.0)))")
            w()
            w()
            w("def _configurations(up):")
            w('    """p [B, N_CONFIGS] from P(dimension > 0) per action node: the product over nodes."""')
            w("    p = torch.stack([1 - up[:, 0], up[:, 0]], -1)")
            w("    for k in range(1, up.shape[1]):")
            w("        p = (p.unsqueeze(-1) * torch.stack([1 - up[:, k], up[:, k]], -1).unsqueeze(-2))"
              ".flatten(1)")
            w("    return p")
            w()
            w()
            w("def policy_probs(dist):")
            w('    """p [B, N_CONFIGS]: the product over action nodes of Phi(+-mu / sigma)."""')
            w("    return _configurations(_positive(*_normal(dist)))")
            w()
            w()
            w("def _sign_scores(loc, scale):")
            w('    """z = 2 p - 1 per hinge column: erf(mu / (sigma sqrt 2)), the same thing."""')
            if partial:
                w("    K = _tensors(loc.device, loc.dtype)")
            w(f"    return torch.erf(loc{ident} / (scale{ident} * math.sqrt(2.0)))")
            w()
            w()
            w("def _scores(dist, K):")
            w("    return _sign_scores(*_normal(dist))")
        else:
            w("def _probs(dist):")
            w("    if not isinstance(dist, torch.distributions.Categorical):")
            w("        raise TypeError(f'{ENV_ID} has Discrete actions: the policy distribution must be'")
            w("                        f' a torch.distributions.Categorical, not {type(dist).__name__}')")
            w("    # A Categorical built from logits keeps them normalised: exp() gives its probs at a")
            w("    # fraction of the cost of the softmax behind dist.probs (computed only if asked).")
            w("    probs = dist.__dict__.get('probs')")
            w("    if probs is None:")
            w("        probs = dist.logits.exp()")
            w("    if probs.dim() != 2 or probs.shape[-1] != N_ACTIONS:")
            w("        raise ValueError(f'{ENV_ID}: expected action probabilities of shape '")
            w("                         f'[B, {N_ACTIONS}], got {list(probs.shape)}')")
            w("    return probs")
            w()
            w()
            w("def policy_probs(dist):")
            w('    """p [B, N_CONFIGS] = pi(a | s) @ M: each env action adds to its configuration."""')
            w("    probs = _probs(dist)")
            w("    return probs @ _tensors(probs.device, probs.dtype).action_to_config")
            w()
            w()
            w("def _scores(dist, K):")
            w('    """z = 2 p - 1 per hinge column; probs sum to 1, so one product gives it."""')
            w("    return _probs(dist) @ K.score_cols")

    def loss_functions(self) -> None:
        ir = self.ir
        w = self.w
        hinge = ir.checked.loss.kind == "hinge"
        pd = "_normal(dist)[0]" if ir.is_box_action else "_probs(dist)"
        w()
        w()
        if hinge:
            w("def _hinge(targets, dist, K):")
            w('    """Mean over the batch of sum_j w_j |t_j| max(0, MARGIN - sign(t_j) z_j)."""')
            w("    scale, sign = targets.chunk(2, -1)")
            w("    z = _scores(dist, K)")
            w("    return (torch.relu(MARGIN - sign * z) * scale).sum(-1).mean()")
            w()
            w()
            w("def loss(obs, dist):")
            w('    """The intuition loss for raw observations and the policy\'s distribution."""')
            w(f"    ref = {pd}")
            w("    K = _tensors(ref.device, ref.dtype)")
            if self.lookup:
                w("    obs, L, _ = _lookup(_rt.on_device(obs, ref.device), ref.dtype)")
                w("    return _hinge(L.hinge.index_select(0, obs), dist, K)")
            else:
                w("    e, _ = _encode(_rt.on_device(obs, ref.device), ref.dtype)")
                if ir.soft:
                    w("    return _hinge(K.targets(e @ K.table), dist, K)")
                else:
                    w("    return _hinge(K.hinge_table.index_select(0, e), dist, K)")
            w()
            w()
            w("def loss_from_prepared(q, dist):")
            w('    """The intuition loss from q (see prepare) and the current policy\'s distribution."""')
            w(f"    ref = {pd}")
            w("    K = _tensors(ref.device, ref.dtype)")
            w("    return _hinge(K.targets(q.to(ref.device, ref.dtype)), dist, K)")
        else:
            w("def _cross_entropy(target, dist):")
            w('    """-sum_c q~(c) log p(c), q~ being q renormalised onto reachable configurations."""')
            w("    p = policy_probs(dist)")
            w("    return -(target * torch.log(p.clamp_min(LOG_FLOOR))).sum(-1).mean()")
            w()
            w()
            w("def loss(obs, dist):")
            w('    """The intuition loss for raw observations and the policy\'s distribution."""')
            w(f"    ref = {pd}")
            w("    K = _tensors(ref.device, ref.dtype)")
            if self.lookup:
                w("    obs, L, _ = _lookup(_rt.on_device(obs, ref.device), ref.dtype)")
                w("    return _cross_entropy(L.ce.index_select(0, obs), dist)")
            else:
                w("    e, _ = _encode(_rt.on_device(obs, ref.device), ref.dtype)")
                if ir.soft:
                    w("    return _cross_entropy(K.renormalise(e @ K.table), dist)")
                else:
                    w("    return _cross_entropy(K.ce_table.index_select(0, e), dist)")
            w()
            w()
            w("def loss_from_prepared(q, dist):")
            w('    """The intuition loss from q (see prepare) and the current policy\'s distribution."""')
            w(f"    ref = {pd}")
            w("    K = _tensors(ref.device, ref.dtype)")
            w("    return _cross_entropy(K.renormalise(q.to(ref.device, ref.dtype)), dist)")
        w()
        w()
        w("def agreement(q, dist):")
        w('    """Share of confident rows where the policy\'s most likely action is one the intuition')
        w('    prefers (see _Tensors.agreement_columns); nan if no row is confident."""')
        w(f"    ref = {pd}")
        w("    K = _tensors(ref.device, ref.dtype)")
        w("    return _agreement(K.agreement_columns(q.to(ref.device, ref.dtype)), dist)")
        w()
        w()
        w("def _agreement(columns, dist):")
        w("    with torch.no_grad():")
        if ir.is_box_action:
            w("        loc, _ = _normal(dist)")
            w("        K = _tensors(loc.device, loc.dtype)")
            w("        agree = (torch.sign(loc[:, K.box_dims]) == columns).all(-1)")
            w("        return agree[~columns.isnan().any(-1)].float().mean().cpu()  # nan if none")
        else:
            w("        chosen = columns.gather(-1, _probs(dist).argmax(-1, keepdim=True))")
            w("        return chosen.nanmean().cpu()  # nan if no row is confident")

    def rows_functions(self) -> None:
        """PPO's split: ``aux_rows`` once per rollout, then the loss from the rows."""
        ir = self.ir
        w = self.w
        kind = self.row_kind
        box = ir.is_box_action
        n_hinge = sum(len(n.states) if len(n.states) > 2 else 1 for n in ir.action_nodes)
        for name, table, doc in (
                ("aux_rows", "rows", "the loss's rows [N, LOSS_COLUMNS]"),
                ("agreement_rows", "agreement", "the agreement's targets (agreement_columns)")):
            w()
            w()
            w(f"def {name}(obs, dtype=torch.float32):")
            w(f'    """Once per rollout, for PPO: {doc}."""')
            w("    with torch.no_grad():")
            if self.lookup:
                w("        obs, L, _ = _lookup(obs, dtype)")
                w(f"        return L.{table}.index_select(0, obs)")
            else:
                w("        e, dt = _encode(obs, dtype)")
                w("        K = _tensors(e.device, dt)")
                if ir.soft:
                    method = "rows" if table == "rows" else "agreement_columns"
                    w(f"        return K.{method}(e @ K.table)")
                else:
                    w(f"        return K.{table}_table.index_select(0, e)")
        w()
        w()
        w("def loss_from_rows(rows, dist):")
        w('    """The intuition loss from aux_rows(obs) and the policy\'s distribution."""')
        if box:
            w("    return loss_from_normal(rows, *_normal(dist))")
        elif kind == "ce_actions":
            w("    return _rows_loss(rows, torch.log(_probs(dist).clamp_min(LOG_FLOOR)))")
        elif kind == "ce_configs":
            w("    return _rows_loss(rows, policy_probs(dist))")
        else:
            w("    return _rows_loss(rows, _probs(dist))")
        w()
        w()
        if box:
            w("def loss_from_normal(rows, loc, scale):")
            w('    """loss_from_rows for Normal(loc [B, N_ACTIONS], scale [B, N_ACTIONS] or [N_ACTIONS]).')
            w('    The hot path: nothing is checked, rows must be on the policy\'s device."""')
            if kind == "hinge":
                w(f"    hinge = rows[:, :{n_hinge}] - rows[:, {n_hinge}:] * _sign_scores(loc, scale)")
                if ir.checked.loss.margin >= 1.0:
                    w("    return hinge.mean()  # MARGIN >= 1 >= |z|: the hinge never clips")
                else:
                    w("    return torch.relu(hinge).mean()")
            else:
                w("    return _rows_loss(rows, _configurations(_positive(loc, scale)))")
            w()
            w()
            w("def loss_from_log_probs(rows, log_probs, probs=None):")
            w("    raise TypeError(f'{ENV_ID} has Box actions: use loss_from_normal')")
        else:
            w("def loss_from_log_probs(rows, log_probs, probs=None):")
            w('    """loss_from_rows for Categorical(logits=log_probs), log_probs [B, N_ACTIONS] being')
            w("    normalised (log_softmax of the logits); probs is log_probs.exp() if the caller has")
            w("    it. The hot path: nothing is checked, rows must be on the policy's device.\"\"\"")
            if kind == "ce_actions":
                w("    # log max(p, LOG_FLOOR) = max(log p, log LOG_FLOOR)")
                w("    return _rows_loss(rows, log_probs.clamp_min(math.log(LOG_FLOOR)))")
            else:
                w("    if probs is None:")
                w("        probs = log_probs.exp()")
                if kind == "ce_configs":
                    w("    K = _tensors(probs.device, probs.dtype)")
                    w("    return _rows_loss(rows, probs @ K.action_to_config)")
                else:
                    w("    return _rows_loss(rows, probs)")
            w()
            w()
            w("def loss_from_normal(rows, loc, scale):")
            w("    raise TypeError(f'{ENV_ID} has Discrete actions: use loss_from_log_probs')")
        w()
        w()
        if kind == "affine":
            w("def _rows_loss(rows, probs):")
            w('    """mean_b sum_a H[b, a] pi(a | s_b) (see LOSS_COLUMNS)."""')
            w("    return (rows * probs).mean()")
        elif kind == "hinge" and not box:
            w("def _rows_loss(rows, probs):")
            w('    """mean_b sum_j max(0, C_j - g_j z_j), z = pi @ score_cols (see LOSS_COLUMNS)."""')
            w("    z = probs @ _tensors(probs.device, probs.dtype).score_cols")
            w(f"    return torch.relu(rows[:, :{n_hinge}] - rows[:, {n_hinge}:] * z).mean()")
        elif kind == "ce_actions":
            w("def _rows_loss(rows, log_p):")
            w('    """-mean_b sum_a W[b, a] log_p[b, a], log_p = log max(pi, LOG_FLOOR)."""')
            w("    return (rows * log_p).mean()")
        elif kind == "ce_configs":
            w("def _rows_loss(rows, p):")
            w('    """-mean_b sum_c q~[b, c] log max(p[b, c], LOG_FLOOR)."""')
            w("    return (rows * torch.log(p.clamp_min(LOG_FLOOR))).mean()")
        w()
        w()
        w("def agreement_from_rows(targets, dist):")
        w('    """agreement(q, dist) from agreement_rows(obs) instead of q."""')
        w("    return _agreement(targets, dist)")

    def rows_method(self) -> None:
        """``_Tensors.rows`` and ``agreement_columns``: the per-sample constants, from q."""
        w = self.w
        kind = self.row_kind
        w("def rows(self, q):")
        w('    """PPO\'s rows [B, LOSS_COLUMNS] for q [B, N_CONFIGS] (see LOSS_COLUMNS)."""')
        if kind == "affine":
            w("    t = 2 * (q @ self.q_cols) - 1  # [B, J]")
            w("    c = MARGIN * (t.abs() * self.col_weight).sum(-1, keepdim=True)")
            w("    h = c - (t * self.col_weight) @ self.score_cols.T  # [B, N_ACTIONS]")
            w("    return h * LOSS_COLUMNS")
        elif kind == "hinge":
            w("    t = 2 * (q @ self.q_cols) - 1  # [B, J]")
            w("    c, g = MARGIN * t.abs() * self.col_weight, t * self.col_weight")
            w("    return torch.cat([c, g], -1) * len(HINGE_COLUMNS)  # the mean is over [B, J]")
        elif kind == "ce_actions":
            w("    return (self.renormalise(q) @ self.config_to_action) * -LOSS_COLUMNS")
        else:
            w("    return self.renormalise(q) * -LOSS_COLUMNS")
        w()
        w("def agreement_columns(self, q):")
        if self.ir.is_box_action:
            w('    """Per action node, the sign of t = 2 q - 1 its dimension should take; NaN on the')
            w('    rows where some node is undecided (|t| <= 1e-6): the agreement skips those."""')
            w("    t = 2 * (q @ self.q_cols) - 1")
            w("    confident = (t.abs() > 1e-6).all(-1, keepdim=True)")
        else:
            w('    """Per env action, 1 where the intuition prefers it (argmax of q @ M.T, ties')
            w("    included), else 0; NaN on the rows that are not confident, which the agreement")
            w("    skips. A row is confident when its top action holds more than")
            w('    1/n + CONFIDENCE_MARGIN * (1 - 1/n) of the action-level distribution."""')
            w("    qa = q @ self.config_to_action")
            w("    top = qa.max(-1, keepdim=True).values")
            w("    share = top / qa.sum(-1, keepdim=True).clamp_min(1e-30)")
            w("    confident = share > 1 / N_ACTIONS + CONFIDENCE_MARGIN * (1 - 1 / N_ACTIONS)")
        if self.ir.is_box_action:
            w("    return torch.where(confident, torch.sign(t), math.nan)")
        else:
            w("    return torch.where(confident, (qa >= top - 1e-6).to(q.dtype), math.nan)")

    def tensors_class(self) -> None:
        ir = self.ir
        w = self.w
        w()
        w()
        w("class _Tensors:")
        w('    """The constant tensors on one device and dtype, built once and cached."""')
        w()
        w("    def __init__(self, device, dtype):")
        self.depth = 2
        w("f = {'device': device, 'dtype': dtype}")
        w("self.table = _table64().to(**f)")
        w("c = torch.arange(N_CONFIGS, device=device)")
        w("strides = torch.tensor(CONFIG_STRIDES, device=device)")
        w("cards = torch.tensor([len(s) for _, s in ACTION_NODES], device=device)")
        w("digits = (c.unsqueeze(-1) // strides) % cards  # [N_CONFIGS, n_action_nodes]")
        w("node = torch.tensor([k for k, _, _ in HINGE_COLUMNS], device=device)")
        w("state = torch.tensor([j for _, j, _ in HINGE_COLUMNS], device=device)")
        w("self.q_cols = (digits[:, node] == state).to(dtype)  # [N_CONFIGS, J]")
        w("self.col_weight = torch.tensor([wt for _, _, wt in HINGE_COLUMNS], **f)")
        if ir.is_box_action:
            w("self.box_dims = torch.tensor(BOX_DIMS, device=device)")
            w("self.reachable = torch.ones(N_CONFIGS, **f)")
        else:
            w("self.action_to_config = torch.zeros(N_ACTIONS, N_CONFIGS, **f)")
            w("actions = torch.arange(N_ACTIONS, device=device)")
            w("self.action_to_config[actions, torch.tensor(ACTION_CONFIG, device=device)] = 1")
            w("self.config_to_action = self.action_to_config.T.contiguous()")
            w("self.score_cols = 2 * (self.action_to_config @ self.q_cols) - 1  # [N_ACTIONS, J]")
            w("self.reachable = self.action_to_config.amax(0)")
        for s in ir.states:
            if s.kind == "bins":
                w(f"self.edges_{ir.ident(s.name)} = torch.tensor({tuple(s.edges)!r}, **f)")
        for i, opts in enumerate(self.select_consts):
            w(f"self.select_{i} = torch.tensor(({', '.join(lit(o) for o in opts)},), **f)")
        if ir.checked.loss.kind == "hinge":
            w("self.hinge_table = self.targets(self.table)  # per evidence row, for hard evidence")
        else:
            w("self.ce_table = self.renormalise(self.table)")
        if not ir.soft and not self.lookup:
            w("self.rows_table = self.rows(self.table)")
            w("self.agreement_table = self.agreement_columns(self.table)")
        self.depth = 1
        w()
        w("def targets(self, q):")
        w('    """Hinge targets [B, 2J]: w_j |t_j| then sign(t_j), t = 2 q_j - 1 per column."""')
        w("    t = 2 * (q @ self.q_cols) - 1")
        w("    return torch.cat([t.abs() * self.col_weight, torch.sign(t)], -1)")
        w()
        self.rows_method()
        w()
        w("def renormalise(self, q):")
        w('    """q restricted to the configurations some env action reaches, summing to 1')
        w('    (a row with no reachable mass becomes all zeros: no pull)."""')
        w("    q = q * self.reachable")
        w("    return q / q.sum(-1, keepdim=True).clamp_min(1e-30)")
        self.depth = 0
        w()
        w()
        w("_CACHE = {}")
        w("_TABLE64 = None")
        w()
        w()
        w("def _tensors(device, dtype):")
        w("    key = (device, dtype)")
        w("    k = _CACHE.get(key)")
        w("    if k is None:")
        w("        k = _CACHE[key] = _Tensors(device, dtype)")
        w("    return k")
        if self.lookup:
            hinge = ir.checked.loss.kind == "hinge"
            w()
            w()
            w("class _Lookups:")
            w('    """Everything that depends on the observation alone, for each of its OBS_N values."""')
            w()
            w("    def __init__(self, device, dtype):")
            w("        K = _tensors(device, dtype)")
            w("        every = torch.arange(OBS_N, device=device)")
            w("        v = _values(every, dtype)")
            w("        bad = torch.zeros(OBS_N, dtype=torch.bool, device=device)")
            w("        for i in CHECKED:")
            w("            bad |= ~torch.isfinite(torch.as_tensor(v[i], device=device))")
            w("        self.bad = bad if bool(bad.any()) else None  # values that make an input NaN/inf")
            w("        self.evidence = _combine(every, _states(every, v, dtype), dtype)")
            q = "self.evidence @ K.table" if ir.soft else "K.table.index_select(0, self.evidence)"
            w(f"        self.q = {q}")
            if hinge:
                w("        self.hinge = K.targets(self.q)")
            else:
                w("        self.ce = K.renormalise(self.q)")
            w("        self.rows = K.rows(self.q)")
            w("        self.agreement = K.agreement_columns(self.q)")
            w()
            w()
            w("_LOOKUPS = {}")
            w()
            w()
            w("def _lookups(device, dtype):")
            w("    key = (device, dtype)")
            w("    k = _LOOKUPS.get(key)")
            w("    if k is None:")
            w("        k = _LOOKUPS[key] = _Lookups(device, dtype)")
            w("    return k")
        w()
        w()
        w("def set_table(table):")
        w('    """Use ``table`` (float64 [N_EVIDENCE, N_CONFIGS]) as q(c | e)."""')
        w("    global _TABLE64")
        w("    _TABLE64 = torch.as_tensor(table, dtype=torch.float64).cpu()")
        w("    _CACHE.clear()")
        if self.lookup:
            w("    _LOOKUPS.clear()")
        w()
        w()
        w("def _table64():")
        w("    global _TABLE64")
        w("    if _TABLE64 is None:")
        w("        if TABLE is not None:")
        w("            _TABLE64 = torch.tensor(TABLE, dtype=torch.float64)")
        w("        else:")
        w("            _TABLE64 = _rt.table_beside(globals())")
        w("    return _TABLE64")


def _tuple(items: list[str]) -> str:
    return f"({items[0]},)" if len(items) == 1 else f"({', '.join(items)})"


def _is_constant(e: ast.Expr) -> bool:
    try:
        fold(e)
    except NotConstant:
        return False
    return True


def _as_members(s: AbstractState, part: str) -> str:
    if s.softness is not None:
        return part
    return f"torch.nn.functional.one_hot({part}, {len(s.states)}).to(dt)"


def _span(span) -> tuple[int, int, int, int]:
    return (span.line, span.column, span.end_line, span.end_column)


def _clean(text: str) -> str:
    return "".join(ch if ch.isprintable() else " " for ch in text)


_PREAMBLE_MARK = "# <helpers>"

_HELPERS = {
    "_wrap": '''
def _wrap(x):
    """Angle into [-pi, pi): (x + pi) mod 2 pi - pi, the mod taking the divisor's sign.
    Rounding can land the remainder on 2 pi itself; that case is folded back to -pi."""
    r = torch.remainder(x + math.pi, 2 * math.pi) - math.pi
    return torch.where(r >= math.pi, r - 2 * math.pi, r)''',
    "_select_index": '''
def _select_index(i, n):
    """round(i) (half to even), clamped to [0, n - 1], as int64; NaN/inf are masked later."""
    return torch.nan_to_num(torch.round(i), nan=0.0).clamp(0, n - 1).long()''',
    "_soft_bins": '''
def _soft_bins(x, edges, inv_t):
    """Membership of bin i: sigmoid((x - e_(i-1)) / T) - sigmoid((x - e_i) / T)."""
    up = torch.sigmoid((x.unsqueeze(-1) - edges) * inv_t)
    ones = torch.ones_like(up[:, :1])
    cdf = torch.cat([ones, up, torch.zeros_like(ones)], -1)
    return cdf[:, :-1] - cdf[:, 1:]''',
    "_stack_probs": '''
def _stack_probs(columns, n, dt, dev):
    """Stack per-state memberships into [B, S]; a folded constant fills its column."""
    return torch.stack([c if isinstance(c, torch.Tensor) else torch.full((n,), float(c), dtype=dt,
                        device=dev) for c in columns], -1)''',
}


def generate(ir: IntuitionIR, table: np.ndarray) -> str:
    """The kernel module's source for ``ir`` and its exact table."""
    return _Gen(ir, table).generate()
