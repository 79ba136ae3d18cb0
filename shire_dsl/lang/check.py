"""The checker: a parsed file in, a ``CheckedIntuition`` out, or every error at once.

A driver over the passes in ``shire_dsl.lang.passes``, each of which keeps going after
an error, so that one run reports all the mistakes the parse allows:

    scope   the environment, declarations, and what each name refers to
    types   expressions are numbers or conditions; abstract states' encoders
    net     parents, cycles, table sizes (before anything is enumerated), CPTs
    actions the action map
    loss    the loss clause
    guide   the guide clause

Nothing here evaluates user text as Python: expressions are walked as AST nodes,
constants folded by ``functions.fold``. The parser has already held every expression to
``limits.MAX_NESTING``, so the passes may walk them recursively.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shire_dsl.lang import ast
from shire_dsl.lang.errors import ShireError
from shire_dsl.lang.limits import BOM, read_source
from shire_dsl.lang.model import CheckedIntuition
from shire_dsl.lang.parser import parse
from shire_dsl.lang.passes import actions, guide, loss, net, scope, types
from shire_dsl.lang.passes.context import Context
from shire_dsl.lang.passes.net import SUM_TOLERANCE

__all__ = ["SUM_TOLERANCE", "check", "check_file", "check_source"]


def _run(ctx: Context) -> CheckedIntuition | None:
    tree = ctx.tree
    decls = scope.run(ctx)
    lets, states = types.run(ctx, decls)

    block = decls.actions[0] if decls.actions else None
    action_names = actions.action_node_names(block) if block is not None else set()
    nodes = net.run(ctx, decls.nodes, action_names)
    action_nodes = tuple(d.name.name for d in decls.nodes if d.name.name in action_names
                         and d.name.name in ctx.symbols and ctx.symbols[d.name.name].kind == "node")
    env = ctx.env
    action_map = None
    if block is None:
        ctx.error("no actions block", tree.end_span,
                  "map the environment's actions onto action nodes: actions discrete { 0: ... }"
                  if env is None or env.action_kind == "discrete"
                  else "bind each action dimension to a two-state node: actions box { 0: ... }")
    else:
        action_map = actions.run(ctx, block, decls.nodes)
    if not decls.nodes:
        ctx.error("no nodes", tree.end_span,
                  "declare at least one node with a CPT: node NAME {a, b} given STATE { ... }")
    loss_spec = loss.run(ctx, decls.losses[0] if decls.losses else None, action_nodes)
    guide_spec = guide.run(ctx, decls.guides[0] if decls.guides else None)
    _unused(ctx)

    if ctx.has_errors or env is None or action_map is None or nodes is None:
        return None
    used_states = {p for n in nodes for p in n.parents}
    return CheckedIntuition(
        name=tree.name.name,
        env=env,
        description=decls.description,
        observations=tuple(decls.observations),
        lets=tuple(lets),
        states=tuple(s for s in states if s.name in used_states),
        nodes=nodes,
        action_nodes=action_nodes,
        action_map=action_map,
        loss=loss_spec,
        guide=guide_spec,
        file=ctx.file,
        source=ctx.source,
        tree=tree,
        warnings=tuple(d for d in ctx.diagnostics if d.severity == "warning"),
        env_kwargs=dict(ctx.env_kwargs),
    )


def _unused(ctx: Context) -> None:
    if ctx.has_errors:  # a statement with an error may be the one that uses the name
        return
    what = {"obs": "observation", "let": "let binding", "state": "abstract state"}
    for name, sym in ctx.symbols.items():
        if not sym.used and sym.kind in what:
            ctx.warning(f"{what[sym.kind]} '{name}' is never used", sym.span)
        elif not sym.used and sym.kind == "node":
            ctx.warning(f"node '{name}' influences no action node", sym.span,
                        "it is neither an action node nor a parent of one")


def check(tree: ast.IntuitionFile, source: str = "", file: str = "<input>",
          env_kwargs: dict[str, Any] | None = None) -> CheckedIntuition:
    """Check a parsed file against the env made with ``env_kwargs``; raise ``ShireError``
    carrying every error (and the warnings)."""
    ctx = Context(tree, file, source, env_kwargs=dict(env_kwargs or {}))
    result = _run(ctx)
    if result is None:
        raise ShireError(sorted(ctx.diagnostics, key=lambda d: (d.span.line, d.span.column)))
    return result


def check_source(text: str, file: str = "<input>",
                 env_kwargs: dict[str, Any] | None = None) -> CheckedIntuition:
    """Parse and check ``text`` (a leading byte-order mark is ignored)."""
    text = text.removeprefix(BOM)
    return check(parse(text, file), text, file, env_kwargs)


def check_file(path: str | Path, env_kwargs: dict[str, Any] | None = None) -> CheckedIntuition:
    """Read, parse and check a file; unreadable, oversized or non-UTF-8 files are a
    ``ShireError`` too. ``env_kwargs``: gymnasium.make's, for the spaces checked against."""
    return check_source(read_source(path), str(path), env_kwargs)
