"""Pass 1, scope: the environment, every declaration, and what each name refers to.

Declarations are read in source order, so an expression sees only the names declared
before it (a let is resolved before it is declared, a state after: a state cannot read
itself either way). Names in constant positions (thresholds, probabilities, loss
options) are not resolved here: ``Context.constant`` reports them as not constant.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from shire_dsl.lang import ast
from shire_dsl.lang.envs import UnknownEnv, env_spaces
from shire_dsl.lang.functions import CONSTANTS, FUNCTIONS
from shire_dsl.lang.model import ObsVar
from shire_dsl.lang.passes.context import Context, Symbol, kind_word


@dataclass
class Declarations:
    """What the later passes work on, in source order."""

    description: str | None = None
    observations: list[ObsVar] = field(default_factory=list)
    lets: list[ast.Let] = field(default_factory=list)
    states: list[ast.StateDecl] = field(default_factory=list)
    nodes: list[ast.NodeDecl] = field(default_factory=list)
    actions: list[ast.ActionsDiscrete | ast.ActionsBox] = field(default_factory=list)
    losses: list[ast.LossDecl] = field(default_factory=list)
    guides: list[ast.GuideDecl] = field(default_factory=list)
    declared: set[int] = field(default_factory=set)  # id() of lets/states declared once
    state_names: dict[int, tuple[str, ...]] = field(default_factory=dict)  # id(StateDecl)


def run(ctx: Context) -> Declarations:
    ctx.env = _env(ctx)
    out = Declarations()
    decodes = 0
    for item in ctx.tree.items:
        if isinstance(item, ast.Description):
            if out.description is not None:
                ctx.error("description is given twice", item.span)
            out.description = item.text
        elif isinstance(item, ast.ObserveIndex):
            out.observations += _observe_index(ctx, item)
        elif isinstance(item, ast.ObserveDecode):
            decodes += 1
            if decodes > 1:
                ctx.error("the observation can be decoded only once", item.span,
                          "list every component in one decode(...)")
            out.observations += _observe_decode(ctx, item)
        elif isinstance(item, ast.Let):
            resolve(ctx, item.value)
            if ctx.declare(item.name, Symbol("let", "number", item.name.span)):
                out.declared.add(id(item))
            out.lets.append(item)
        elif isinstance(item, ast.StateDecl):
            names = ctx.state_names(item.states, f"state '{item.name.name}'")
            out.state_names[id(item)] = names
            if ctx.declare(item.name, Symbol("state", "discrete", item.name.span, names)):
                out.declared.add(id(item))
            for expr in _encoder_exprs(item.encoder):
                resolve(ctx, expr)
            out.states.append(item)
        elif isinstance(item, ast.NodeDecl):
            names = ctx.state_names(item.states, f"node '{item.name.name}'")
            ctx.declare(item.name, Symbol("node", "discrete", item.name.span, names))
            out.nodes.append(item)
        elif isinstance(item, ast.ActionsDiscrete | ast.ActionsBox):
            out.actions.append(item)
        elif isinstance(item, ast.LossDecl):
            out.losses.append(item)
        elif isinstance(item, ast.GuideDecl):
            out.guides.append(item)
    for extra in out.actions[1:]:
        ctx.error("a second actions block", extra.span, "an intuition has one actions block")
    for extra in out.losses[1:]:
        ctx.error("a second loss clause", extra.span, "an intuition has one loss clause")
    for extra in out.guides[1:]:
        ctx.error("a second guide clause", extra.span,
                  "an intuition has one guide clause; combine mechanisms in it with '+'")
    return out


def _encoder_exprs(enc: ast.Encoder) -> list[ast.Expr]:
    """The run-time expressions of an encoder (its thresholds and edges are constants)."""
    if isinstance(enc, ast.Threshold | ast.Bins):
        return [enc.value]
    return [c.condition for c in enc.cases if c.condition is not None]


def resolve(ctx: Context, expr: ast.Expr) -> None:
    """Resolve every name in a run-time expression, reporting those that do not name a value."""
    if isinstance(expr, ast.Name):
        _name(ctx, expr)
    elif isinstance(expr, ast.Unary):
        resolve(ctx, expr.operand)
    elif isinstance(expr, ast.Binary):
        resolve(ctx, expr.left)
        resolve(ctx, expr.right)
    elif isinstance(expr, ast.Call):
        for arg in expr.args:
            resolve(ctx, arg)
        name = expr.func.name
        if name not in FUNCTIONS:
            ctx.misspelt(f"unknown function '{name}'", expr.func.span, name, FUNCTIONS,
                         "functions: " + ", ".join(sorted(FUNCTIONS)))


def _name(ctx: Context, expr: ast.Name) -> None:
    if expr.id in CONSTANTS:
        return
    sym = ctx.symbols.get(expr.id)
    if sym is None:
        if expr.id in FUNCTIONS:
            ctx.error(f"'{expr.id}' is a function; call it as {FUNCTIONS[expr.id].signature}",
                      expr.span)
        elif expr.id == "obs":
            ctx.error("'obs' cannot be used directly in an expression", expr.span,
                      "bind components first: observe x = obs[0]")
        else:
            ctx.unknown(expr.id, expr.span, ("obs", "let", "constant"))
        return
    sym.used = True
    if sym.kind in ("state", "node"):
        ctx.error(f"'{expr.id}' is {kind_word(sym.kind)}, not a value; "
                  "expressions can use observations and let bindings", expr.span,
                  "nodes take abstract states as parents with `given`")
        return
    ctx.resolved[id(expr)] = sym


def kwarg_value(k: ast.EnvKwarg) -> Any:
    """One ``with`` keyword's value: true/false are booleans, a number without a point or
    exponent an int; None for a name that is no value (the checker reports it)."""
    if k.kind == "string":
        return k.text
    if k.kind == "number":
        return int(k.text) if re.fullmatch(r"-?[0-9]+", k.text) else float(k.text)
    return {"true": True, "false": False}.get(k.text)


def declared_kwargs(tree: ast.IntuitionFile) -> dict[str, Any]:
    """The header's ``with`` clause as gymnasium.make keywords (unchecked: a parse is enough)."""
    return {k.name.name: kwarg_value(k) for k in tree.env_kwargs}


def _checked_kwargs(ctx: Context) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in ctx.tree.env_kwargs:
        key, value = k.name.name, kwarg_value(k)
        if key in out:
            ctx.error(f"env kwarg '{key}' is given twice", k.name.span, "give each keyword once")
        elif value is None:
            ctx.error(f"env kwarg '{key}': {k.text} is not a value", k.span,
                      f'write a string ("{k.text}"), a number, true or false')
        else:
            out[key] = value
    return out


def _env(ctx: Context):
    """The env's spaces, made with the file's ``with`` keywords under the given ones (the
    caller's win per key); ``ctx.env_kwargs`` becomes that merged table."""
    tree = ctx.tree
    ctx.env_kwargs = {**_checked_kwargs(ctx), **ctx.env_kwargs}
    try:
        return env_spaces(tree.env_id, ctx.env_kwargs)
    except UnknownEnv as exc:
        if exc.reason:
            made = f" with env kwargs {ctx.env_kwargs}" if ctx.env_kwargs else ""
            hint = ("check the env kwargs, or install the extra the env needs" if ctx.env_kwargs
                    else "install the extra it needs, or pick another env")
            ctx.error(f"environment '{exc.env_id}' cannot be made{made}: {exc.reason}",
                      tree.env_span, hint)
        else:
            hint = ("did you mean " + " or ".join(f"'{s}'" for s in exc.suggestions) + "?"
                    if exc.suggestions else "use a Gymnasium id such as \"CartPole-v1\"")
            ctx.error(f"unknown environment '{exc.env_id}'", tree.env_span, hint,
                      tuple(exc.suggestions))
        return None


def _observe_index(ctx: Context, item: ast.ObserveIndex) -> list[ObsVar]:
    env = ctx.env
    out = []
    for b in item.bindings:
        idx = b.index.value
        ok = True
        if not math.isfinite(idx) or idx != int(idx):
            ctx.error(f"observation index '{b.index.text}' is not a whole number", b.index.span)
            ok = False
        elif env is not None and env.obs_kind == "discrete":
            ctx.error(f"{env.env_id} has a {env.describe_obs()} observation; obs[i] needs a Box",
                      b.index.span, "decode it instead: observe (a, b) = decode(obs, [n_a, n_b])")
            ok = False
        elif env is not None and not 0 <= int(idx) < env.obs_n:
            ctx.error(f"observation index {int(idx)} is out of range for {env.env_id}'s "
                      f"{env.describe_obs()} observation", b.index.span,
                      f"valid indices are 0 to {env.obs_n - 1}")
            ok = False
        if ctx.declare(b.name, Symbol("obs", "number", b.name.span)) and ok:
            out.append(ObsVar(b.name.name, index=int(idx), span=b.name.span))
    return out


def _observe_decode(ctx: Context, item: ast.ObserveDecode) -> list[ObsVar]:
    env = ctx.env
    radices = []
    ok = True
    for r in item.radices:
        if not math.isfinite(r.value) or r.value != int(r.value) or r.value < 2:
            ctx.error(f"radix '{r.text}' must be a whole number of at least 2", r.span)
            ok = False
        radices.append(int(r.value) if math.isfinite(r.value) else 0)
    if len(item.names) != len(item.radices):
        ctx.error(f"decode names {len(item.names)} components but lists {len(item.radices)} "
                  "radices", item.span, "give one radix per name, most significant first")
        ok = False
    if env is not None and env.obs_kind != "discrete":
        ctx.error(f"decode needs a Discrete observation, but {env.env_id}'s is "
                  f"{env.describe_obs()}", item.span, "bind components with obs[i]")
        ok = False
    elif env is not None and ok and math.prod(radices) != env.obs_n:
        ctx.error(f"decode radices multiply to {math.prod(radices)}, but {env.env_id}'s "
                  f"observation is {env.describe_obs()}", item.span,
                  f"the radices' product must be {env.obs_n}")
        ok = False
    out = []
    for digit, name in enumerate(item.names):
        if ctx.declare(name, Symbol("obs", "number", name.span)) and ok:
            out.append(ObsVar(name.name, digit=digit, radices=tuple(radices), span=name.span))
    return out
