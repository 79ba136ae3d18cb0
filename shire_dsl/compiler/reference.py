"""A slow, obviously-correct evaluator of one observation, in plain Python floats.

It is the kernel's specification in executable form: it walks the same lowered IR the code
generator prints (``lower.lower``), every node meaning what ``shire_dsl.lang.functions.fold``
says (the same table of functions), abstract states follow docs/design.md, and nothing is
vectorised. ``trace`` (``shire inspect --obs``) explains an observation with it, the tests
compare the generated kernel with it, and the overhead benchmark uses it as the
per-sample Python encoding that the authors' code performs before each pgmpy query.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from shire_dsl.compiler.ir import Expr, IntuitionIR
from shire_dsl.compiler.lower import lower, lower_expr
from shire_dsl.lang import ast
from shire_dsl.lang.functions import fold
from shire_dsl.lang.model import AbstractState, CheckedIntuition


def evaluate(expr: Expr | ast.Expr, env: dict[str, float]) -> float:
    """A lowered expression (or an AST, lowered first) with the names in ``env`` bound;
    booleans are 1.0 / 0.0. Each node means what ``fold`` says it means."""
    if not isinstance(expr, Expr):
        expr = lower_expr(expr, set())
    if expr.is_const:
        return float(expr.value)
    if expr.op == "ref":
        return float(env[expr.name])
    args = [_number(evaluate(a, env)) for a in expr.args]
    if expr.op in ("neg", "not"):
        return float(fold(ast.Unary("-" if expr.op == "neg" else "not", args[0])))
    if len(args) == 2 and expr.op in _BINARY:
        return float(fold(ast.Binary(expr.op, args[0], args[1])))
    assert isinstance(expr.source, ast.Call), expr.op
    return float(fold(ast.Call(expr.source.func, tuple(args))))


_BINARY = frozenset(("+", "-", "*", "/", *ast.COMPARISON_OPS, *ast.LOGICAL_OPS))


def _number(v: float) -> ast.Number:
    return ast.Number(v, repr(v))


def _sigmoid(x: float) -> float:
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    z = math.exp(x)
    return z / (1.0 + z)


def soft_condition(expr: Expr, env: dict[str, float], lets: dict[str, Expr],
                   temperature: float) -> float:
    """A soft-lowered condition as a membership: a < b is sigmoid((b - a) / T); and, or,
    not as products; ``lets``: the bool lets as soft conditions."""
    if expr.op == "ref" and expr.name in lets:
        return soft_condition(lets[expr.name], env, lets, temperature)
    if expr.op == "not":
        return 1.0 - soft_condition(expr.args[0], env, lets, temperature)
    if expr.op in ("and", "or"):
        a = soft_condition(expr.args[0], env, lets, temperature)
        b = soft_condition(expr.args[1], env, lets, temperature)
        return a * b if expr.op == "and" else a + b - a * b
    if expr.op in ("<", "<=", ">", ">="):
        a, b = evaluate(expr.args[0], env), evaluate(expr.args[1], env)
        return _sigmoid((b - a) / temperature if expr.op in ("<", "<=") else (a - b) / temperature)
    return float(bool(evaluate(expr, env)))


def state_index(ir: IntuitionIR, s: AbstractState, env: dict[str, float]) -> int:
    """The hard state of ``s``."""
    if s.kind == "threshold":
        return int(evaluate(ir.state_inputs[s.name], env) >= s.edges[0])
    if s.kind == "bins":
        x = evaluate(ir.state_inputs[s.name], env)
        return sum(1 for e in s.edges if x >= e)
    for state, cond in ir.case_conditions[s.name]:
        if cond is None or evaluate(cond, env):
            return state
    raise AssertionError("cases end with otherwise")  # pragma: no cover


def memberships(ir: IntuitionIR, s: AbstractState, env: dict[str, float]) -> list[float]:
    """Per state of ``s``, its membership (one-hot when ``s`` is hard)."""
    k = len(s.states)
    if s.softness is None:
        out = [0.0] * k
        out[state_index(ir, s, env)] = 1.0
        return out
    t = s.softness
    if s.kind == "threshold":
        up = _sigmoid((evaluate(ir.state_inputs[s.name], env) - s.edges[0]) / t)
        return [1.0 - up, up]
    if s.kind == "bins":
        x = evaluate(ir.state_inputs[s.name], env)
        cdf = [1.0] + [_sigmoid((x - e) / t) for e in s.edges] + [0.0]
        return [cdf[i] - cdf[i + 1] for i in range(k)]
    out = [0.0] * k
    left = 1.0
    for state, cond in ir.case_conditions[s.name]:
        c = 1.0 if cond is None else soft_condition(cond, env, ir.soft_lets, t)
        out[state] = c * left
        left *= 1.0 - c
    return out


@dataclass(frozen=True)
class Sample:
    env: dict[str, float]  # observation components and lets
    memberships: tuple[tuple[float, ...], ...]  # per abstract state
    indices: tuple[int, ...] | None  # per abstract state, when all are hard


def encode_sample(checked: CheckedIntuition, obs: float | Sequence[float]) -> Sample:
    """Observation components, lets and each abstract state's state(s) for one observation."""
    return encode_lowered(_lowered(checked), obs)


def encode_lowered(ir: IntuitionIR, obs: float | Sequence[float]) -> Sample:
    """``encode_sample`` with the IR already lowered (``trace`` holds the intuition's own):
    ``obs`` is a Box observation's components or a Discrete observation's integer."""
    checked = ir.checked
    env: dict[str, float] = {}
    for o in checked.observations:
        if o.index is not None:
            env[o.name] = float(obs[o.index])  # type: ignore[index]
        else:
            env[o.name] = float((int(obs) // o.divisor) % o.radix)  # type: ignore[arg-type]
    for let in checked.lets:
        env[let.name] = evaluate(ir.let_exprs[let.name], env)
    members = tuple(tuple(memberships(ir, s, env)) for s in checked.states)
    hard = all(s.softness is None for s in checked.states)
    indices = tuple(state_index(ir, s, env) for s in checked.states) if hard else None
    return Sample(env, members, indices)


_LOWERED: dict[int, tuple[CheckedIntuition, IntuitionIR]] = {}


def _lowered(checked: CheckedIntuition) -> IntuitionIR:
    """The IR of ``checked``, lowered once per intuition (the benchmark calls per sample)."""
    hit = _LOWERED.get(id(checked))
    if hit is None or hit[0] is not checked:
        hit = _LOWERED[id(checked)] = (checked, lower(checked))
    return hit[1]


def evidence_weights(checked: CheckedIntuition, sample: Sample) -> list[float]:
    """m(e | s) over all evidence combinations (mixed radix, first state most significant)."""
    weights = [1.0]
    for m in sample.memberships:
        weights = [w * x for w in weights for x in m]
    return weights
