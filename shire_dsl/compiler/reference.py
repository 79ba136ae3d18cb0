"""A slow, obviously-correct evaluator of one observation, in plain Python floats.

It is the kernel's specification in executable form: expressions mean what
``shire_dsl.lang.functions.fold`` says (the same table of functions), abstract states
follow DESIGN.md, and nothing is vectorised. The tests compare the generated kernel with
it, and the overhead benchmark uses it as the per-sample Python encoding that the
authors' code performs before each pgmpy query.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from shire_dsl.lang import ast
from shire_dsl.lang.functions import CONSTANTS, fold
from shire_dsl.lang.model import AbstractState, CheckedIntuition


def evaluate(expr: ast.Expr, env: dict[str, float]) -> float:
    """``expr`` with the names in ``env`` bound; booleans are 1.0 / 0.0, as in ``fold``."""

    def sub(e: ast.Expr) -> ast.Expr:
        if isinstance(e, ast.Name) and e.id not in CONSTANTS:
            v = float(env[e.id])
            return ast.Number(v, repr(v))
        if isinstance(e, ast.Unary):
            return ast.Unary(e.op, sub(e.operand))
        if isinstance(e, ast.Binary):
            return ast.Binary(e.op, sub(e.left), sub(e.right))
        if isinstance(e, ast.Call):
            return ast.Call(e.func, tuple(sub(a) for a in e.args))
        return e

    return float(fold(sub(expr)))


def _sigmoid(x: float) -> float:
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    z = math.exp(x)
    return z / (1.0 + z)


def soft_condition(expr: ast.Expr, env: dict[str, float], lets: dict[str, ast.Expr],
                   temperature: float) -> float:
    """A condition as a membership: a < b is sigmoid((b - a) / T); and, or, not as products."""
    if isinstance(expr, ast.Name) and expr.id in lets:
        return soft_condition(lets[expr.id], env, lets, temperature)
    if isinstance(expr, ast.Unary) and expr.op == "not":
        return 1.0 - soft_condition(expr.operand, env, lets, temperature)
    if isinstance(expr, ast.Binary) and expr.op in ("and", "or"):
        a = soft_condition(expr.left, env, lets, temperature)
        b = soft_condition(expr.right, env, lets, temperature)
        return a * b if expr.op == "and" else a + b - a * b
    if isinstance(expr, ast.Binary) and expr.op in ("<", "<=", ">", ">="):
        a, b = evaluate(expr.left, env), evaluate(expr.right, env)
        return _sigmoid((b - a) / temperature if expr.op in ("<", "<=") else (a - b) / temperature)
    return float(bool(evaluate(expr, env)))


def state_index(s: AbstractState, env: dict[str, float]) -> int:
    """The hard state of ``s``."""
    if s.kind == "threshold":
        return int(evaluate(s.value, env) >= s.edges[0])
    if s.kind == "bins":
        x = evaluate(s.value, env)
        return sum(1 for e in s.edges if x >= e)
    for state, cond in s.cases:
        if cond is None or evaluate(cond, env):
            return state
    raise AssertionError("cases end with otherwise")  # pragma: no cover


def memberships(s: AbstractState, env: dict[str, float], bool_lets: dict[str, ast.Expr]
                ) -> list[float]:
    """Per state of ``s``, its membership (one-hot when ``s`` is hard)."""
    k = len(s.states)
    if s.softness is None:
        out = [0.0] * k
        out[state_index(s, env)] = 1.0
        return out
    t = s.softness
    if s.kind == "threshold":
        up = _sigmoid((evaluate(s.value, env) - s.edges[0]) / t)
        return [1.0 - up, up]
    if s.kind == "bins":
        x = evaluate(s.value, env)
        cdf = [1.0] + [_sigmoid((x - e) / t) for e in s.edges] + [0.0]
        return [cdf[i] - cdf[i + 1] for i in range(k)]
    out = [0.0] * k
    left = 1.0
    for state, cond in s.cases:
        c = 1.0 if cond is None else soft_condition(cond, env, bool_lets, t)
        out[state] = c * left
        left *= 1.0 - c
    return out


@dataclass(frozen=True)
class Sample:
    env: dict[str, float]  # observation components and lets
    memberships: tuple[tuple[float, ...], ...]  # per abstract state
    indices: tuple[int, ...] | None  # per abstract state, when all are hard


def encode_sample(checked: CheckedIntuition, obs: float | Sequence[float]) -> Sample:
    """Observation components, lets, and each abstract state's state(s) for one observation."""
    env: dict[str, float] = {}
    for o in checked.observations:
        if o.index is not None:
            env[o.name] = float(obs[o.index])  # type: ignore[index]
        else:
            env[o.name] = float((int(obs) // o.divisor) % o.radix)  # type: ignore[arg-type]
    bool_lets: dict[str, ast.Expr] = {}
    for let in checked.lets:
        env[let.name] = evaluate(let.expr, env)
        if let.type == "bool":
            bool_lets[let.name] = let.expr
    members = tuple(tuple(memberships(s, env, bool_lets)) for s in checked.states)
    hard = all(s.softness is None for s in checked.states)
    indices = tuple(state_index(s, env) for s in checked.states) if hard else None
    return Sample(env, members, indices)


def evidence_weights(checked: CheckedIntuition, sample: Sample) -> list[float]:
    """m(e | s) over all evidence combinations (mixed radix, first state most significant)."""
    weights = [1.0]
    for m in sample.memberships:
        weights = [w * x for w in weights for x in m]
    return weights
