"""Typed syntax tree of an ``.intuit`` file.

Frozen dataclasses, one per construct. Every node carries the ``Span`` it came from;
spans are excluded from equality so that two parses of equivalent text compare equal
(the formatter's round-trip property relies on that).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shire_dsl.lang.errors import NOWHERE, Span


def _span() -> Span:
    return field(default=NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class Ident:
    """A name as written, with where it was written."""

    name: str
    span: Span = _span()


# ---------------------------------------------------------------- expressions


@dataclass(frozen=True)
class Number:
    value: float
    text: str
    span: Span = _span()


@dataclass(frozen=True)
class Name:
    id: str
    span: Span = _span()


@dataclass(frozen=True)
class Unary:
    op: str  # "-", "+", "not"
    operand: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Binary:
    op: str  # + - * /  < <= > >= == !=  and or
    left: Expr
    right: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Call:
    func: Ident
    args: tuple[Expr, ...]
    span: Span = _span()


Expr = Number | Name | Unary | Binary | Call

COMPARISON_OPS = ("<", "<=", ">", ">=", "==", "!=")
LOGICAL_OPS = ("and", "or")


# ---------------------------------------------------------------- declarations


@dataclass(frozen=True)
class Description:
    text: str
    span: Span = _span()


@dataclass(frozen=True)
class ObsBinding:
    """``name = obs[index]``."""

    name: Ident
    index: Number
    span: Span = _span()


@dataclass(frozen=True)
class ObserveIndex:
    bindings: tuple[ObsBinding, ...]
    span: Span = _span()


@dataclass(frozen=True)
class ObserveDecode:
    """``(a, b, c) = decode(obs, [r_a, r_b, r_c])``: mixed radix, most significant first."""

    names: tuple[Ident, ...]
    radices: tuple[Number, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Let:
    name: Ident
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Threshold:
    """First state below ``at``, second at or above it."""

    value: Expr
    at: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Bins:
    """State i for ``edges[i-1] <= value < edges[i]``; n edges give n + 1 states."""

    value: Expr
    edges: tuple[Expr, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Case:
    """``state if condition``; ``condition`` is None for ``otherwise``."""

    state: Ident
    condition: Expr | None
    span: Span = _span()


@dataclass(frozen=True)
class Cases:
    cases: tuple[Case, ...]
    span: Span = _span()


Encoder = Threshold | Bins | Cases


@dataclass(frozen=True)
class StateDecl:
    """An abstract state: a discrete variable computed from the observation."""

    name: Ident
    states: tuple[Ident, ...]
    encoder: Encoder
    softness: Expr | None = None
    span: Span = _span()


@dataclass(frozen=True)
class Row:
    """One CPT row. ``key`` is the parents' states, or None for ``default``."""

    key: tuple[Ident, ...] | None
    probs: tuple[Expr, ...]
    span: Span = _span()
    key_is_tuple: bool = field(default=True, compare=False)  # written as (a, b) or bare a


@dataclass(frozen=True)
class NodeDecl:
    name: Ident
    states: tuple[Ident, ...]
    parents: tuple[Ident, ...]
    rows: tuple[Row, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Assignment:
    node: Ident
    state: Ident
    span: Span = _span()


@dataclass(frozen=True)
class ActionEntry:
    index: Number
    assignments: tuple[Assignment, ...]
    span: Span = _span()


@dataclass(frozen=True)
class ActionsDiscrete:
    entries: tuple[ActionEntry, ...]
    span: Span = _span()


@dataclass(frozen=True)
class BoxEntry:
    """Dimension ``dim``'s sign is the state of ``node`` (None: ``free``, not guided)."""

    dim: Number
    node: Ident | None
    span: Span = _span()


@dataclass(frozen=True)
class ActionsBox:
    entries: tuple[BoxEntry, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Weight:
    node: Ident
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class TrustSetting:
    key: str  # "prior" | "rate"
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class LossDecl:
    kind: str  # "hinge" | "cross_entropy"
    margin: Expr | None = None
    weights: tuple[Weight, ...] = ()
    coef: Expr | None = None
    schedule: str | None = None  # "constant" | "linear" | "until_reward"
    schedule_value: Expr | None = None
    schedule_window: Expr | None = None  # until_reward R over N episodes: N
    trust: str | None = None  # one of lang.model.TRUST_KINDS
    trust_settings: tuple[TrustSetting, ...] = ()
    span: Span = _span()
    # Where each option was written, for "given twice" errors and formatting order.
    option_spans: tuple[tuple[str, Span], ...] = field(default=(), compare=False, repr=False)


@dataclass(frozen=True)
class GuideOption:
    """``beta 2``: one setting of a guidance mechanism (a plain number, sign included)."""

    name: Ident
    value: Number
    span: Span = _span()


@dataclass(frozen=True)
class GuideTerm:
    """``prior beta 2 floor 0.1``: a mechanism and the settings written for it."""

    kind: Ident  # checked against lang.model.GUIDE_KINDS
    options: tuple[GuideOption, ...] = ()
    span: Span = _span()


@dataclass(frozen=True)
class GuideDecl:
    """``guide prior beta 2 + rollin``: the mechanisms, joined by ``+``, as written."""

    terms: tuple[GuideTerm, ...]
    span: Span = _span()


Item = (
    Description
    | ObserveIndex
    | ObserveDecode
    | Let
    | StateDecl
    | NodeDecl
    | ActionsDiscrete
    | ActionsBox
    | LossDecl
    | GuideDecl
)


@dataclass(frozen=True)
class EnvKwarg:
    """``map_name = "8x8"`` in the header's ``with`` clause: one gymnasium.make keyword."""

    name: Ident
    kind: str  # "string" | "number" | "name" (true, false; anything else is an error)
    text: str  # as written (a string's text unquoted; a number's with its sign)
    span: Span = _span()


@dataclass(frozen=True)
class IntuitionFile:
    name: Ident
    env_id: str
    items: tuple[Item, ...]
    span: Span = _span()
    env_span: Span = _span()
    end_span: Span = _span()  # the closing brace
    env_kwargs: tuple[EnvKwarg, ...] = ()  # the ``with`` clause, in source order
