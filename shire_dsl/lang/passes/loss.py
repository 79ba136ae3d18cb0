"""Pass 5, loss: the loss clause (kind, margin, per-node weights, coefficient, schedule,
trust) resolved against the action nodes."""

from __future__ import annotations

from shire_dsl.lang import ast
from shire_dsl.lang.model import TRUST_KINDS, UNTIL_REWARD_WINDOW, LossSpec
from shire_dsl.lang.passes.context import Context, fmt, kind_word


def run(ctx: Context, decl: ast.LossDecl | None, action_nodes: tuple[str, ...]) -> LossSpec:
    if decl is None:
        return LossSpec(weights=tuple((n, 1.0) for n in action_nodes))
    margin = ctx.constant(decl.margin, "margin", positive=True)
    coef = ctx.constant(decl.coef, "coef", nonnegative=True)
    if decl.margin is not None and decl.kind != "hinge":
        ctx.error("margin applies only to the hinge loss", decl.margin.span)
    weights = _weights(ctx, decl, action_nodes)
    schedule = decl.schedule or "constant"
    schedule_value = None
    if schedule == "constant" and decl.schedule_value is not None:
        ctx.error("schedule constant takes no value", decl.schedule_value.span)
    elif schedule == "linear":
        if decl.schedule_value is None:
            ctx.error("schedule linear needs the number of steps to decay over", decl.span,
                      "for example: schedule linear 100000")
        else:
            schedule_value = ctx.constant(decl.schedule_value, "decay steps", positive=True)
    elif schedule == "until_reward":
        if decl.schedule_value is None:
            ctx.error("schedule until_reward needs the return that switches the loss off",
                      decl.span, "for example: schedule until_reward 195")
        else:
            schedule_value = ctx.constant(decl.schedule_value, "reward")
    window = _window(ctx, decl, schedule)
    trust = _trust(ctx, decl)
    return LossSpec(
        kind=decl.kind,
        margin=margin if margin is not None else 1.0,
        weights=tuple((n, weights.get(n, 1.0)) for n in action_nodes),
        coef=coef if coef is not None else 1.0,
        schedule=schedule,
        schedule_value=schedule_value,
        schedule_window=window,
        trust=decl.trust,
        trust_prior=trust.get("prior"),
        trust_rate=trust.get("rate"),
    )


def _weights(ctx: Context, decl: ast.LossDecl, action_nodes: tuple[str, ...]
             ) -> dict[str, float]:
    """The per-node weights, each resolved against the action nodes."""
    if decl.weights and decl.kind != "hinge":  # a warning: such files checked before
        ctx.warning("cross_entropy ignores the weights: they apply only to the hinge loss",
                    decl.weights[0].node.span, "cross_entropy compares q and p over joint "
                    "configurations, not per node: drop the weights, or use hinge")
    weights: dict[str, float] = {}
    for w in decl.weights:
        sym = ctx.symbols.get(w.node.name)
        value = ctx.constant(w.value, f"weight of '{w.node.name}'", nonnegative=True)
        if sym is None or sym.kind != "node":
            if sym is None:
                ctx.unknown(w.node.name, w.node.span, ("node",), "node", " in loss weight")
            else:
                ctx.error(f"loss weight for '{w.node.name}', which is "
                          f"{kind_word(sym.kind)}", w.node.span,
                          "weights apply to action nodes")
            continue
        if w.node.name not in action_nodes:
            ctx.error(f"loss weight for '{w.node.name}', which is not an action node",
                      w.node.span, "weights apply to the nodes the actions block maps onto"
                      + (f": {', '.join(action_nodes)}" if action_nodes else ""))
            continue
        if w.node.name in weights:
            ctx.error(f"weight for '{w.node.name}' is given twice", w.node.span)
            continue
        if value is not None:
            weights[w.node.name] = value
    return weights


def _window(ctx: Context, decl: ast.LossDecl, schedule: str) -> int | None:
    """``until_reward R over N episodes``: N (``UNTIL_REWARD_WINDOW`` if not written)."""
    if schedule != "until_reward":
        if decl.schedule_window is not None:
            ctx.error(f"schedule {schedule} takes no 'over N episodes'", decl.schedule_window.span,
                      "only until_reward reads a window of training episodes")
        return None
    if decl.schedule_window is None:
        return UNTIL_REWARD_WINDOW
    n = ctx.constant(decl.schedule_window, "the until_reward window", positive=True)
    if n is not None and not float(n).is_integer():
        ctx.error(f"the until_reward window must be a whole number of episodes, got {fmt(n)}",
                  decl.schedule_window.span, "for example: schedule until_reward 200 over 10 episodes")
        return None
    return None if n is None else int(n)


def _trust(ctx: Context, decl: ast.LossDecl) -> dict[str, float | None]:
    trust: dict[str, float | None] = {}
    for setting in decl.trust_settings:
        if setting.key in trust:
            ctx.error(f"trust {setting.key} is given twice", setting.span)
            continue
        if decl.trust == "off":
            ctx.error(f"trust off takes no {setting.key}", setting.span,
                      "write " + " or ".join(f"'trust {k}'" for k in TRUST_KINDS[1:])
                      + " to judge the intuition")
        if setting.key == "prior":
            value = ctx.constant(setting.value, "trust prior", nonnegative=True)
            if value is not None and value > 1:
                ctx.error(f"trust prior must lie in [0, 1], got {fmt(value)}",
                          setting.value.span)
                value = None
        else:
            value = ctx.constant(setting.value, "trust rate", positive=True)
        trust[setting.key] = value
    return trust
