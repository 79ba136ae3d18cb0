"""The compiler's IR: what the kernel computes, as data (``lower`` builds it).

:class:`IntuitionIR` is a checked intuition reduced to what reaches an abstract state, its
expressions lowered to :class:`Expr` nodes, every value named by a Python identifier
(``names``), and the two index spaces the kernel works in:

- evidence: the joint state of the abstract states, in declaration order, mixed radix
  with the first state most significant;
- configurations: the joint state of the action nodes, in declaration order, mixed radix
  with the first action node most significant.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from shire_dsl.lang import ast, radix
from shire_dsl.lang.errors import Span
from shire_dsl.lang.model import (
    AbstractState,
    BoxActionMap,
    CheckedIntuition,
    DiscreteActionMap,
    IntuitionNode,
    LetVar,
    ObsVar,
)


@dataclass(frozen=True)
class IntuitionIR:
    """What the kernel computes, in the order it computes it."""

    checked: CheckedIntuition
    observations: tuple[ObsVar, ...]  # only those some abstract state depends on
    lets: tuple[LetVar, ...]  # likewise, in source order
    states: tuple[AbstractState, ...]  # the evidence, declaration order
    nodes: tuple[IntuitionNode, ...]  # topological order (hidden and action)
    action_nodes: tuple[IntuitionNode, ...]  # declaration order (the configuration order)
    idents: dict[str, str] = field(default_factory=dict)  # user name -> Python identifier
    # The expressions, lowered: per let (dead ones too); per threshold/bins state its input;
    # per cases state its (state index, condition or None for otherwise) in order.
    let_exprs: dict[str, Expr] = field(default_factory=dict)
    state_inputs: dict[str, Expr] = field(default_factory=dict)
    case_conditions: dict[str, tuple[tuple[int, Expr | None], ...]] = field(default_factory=dict)
    soft_lets: dict[str, Expr] = field(default_factory=dict)  # bool lets, as soft conditions
    # Per soft cases state: its (state index, membership or None for otherwise) in order,
    # each membership an expression in [0, 1] (``soft_membership``), folded.
    case_memberships: dict[str, tuple[tuple[int, Expr | None], ...]] = field(default_factory=dict)
    # Per threshold/bins state its edges, and per soft state its softness, as written.
    edge_sources: dict[str, tuple[ast.Expr, ...]] = field(default_factory=dict)
    softness_sources: dict[str, ast.Expr] = field(default_factory=dict)

    # ------------------------------------------------------------ sizes and strides
    @property
    def name(self) -> str:
        return self.checked.name

    @property
    def env_id(self) -> str:
        return self.checked.env.env_id

    @property
    def file(self) -> str:
        return self.checked.file

    @property
    def evidence_sizes(self) -> tuple[int, ...]:
        return tuple(len(s.states) for s in self.states)

    @property
    def config_sizes(self) -> tuple[int, ...]:
        return tuple(len(n.states) for n in self.action_nodes)

    @property
    def n_evidence(self) -> int:
        return math.prod(self.evidence_sizes)

    @property
    def n_configs(self) -> int:
        return math.prod(self.config_sizes)

    @property
    def evidence_strides(self) -> tuple[int, ...]:
        return radix.strides(self.evidence_sizes)

    @property
    def config_strides(self) -> tuple[int, ...]:
        return radix.strides(self.config_sizes)

    @property
    def soft(self) -> bool:
        return any(s.softness is not None for s in self.states)

    @property
    def is_box_action(self) -> bool:
        return isinstance(self.checked.action_map, BoxActionMap)

    # ------------------------------------------------------------ index spaces
    def evidence_digits(self, e: int) -> tuple[int, ...]:
        return radix.digits(e, self.evidence_sizes)

    def config_digits(self, c: int) -> tuple[int, ...]:
        return radix.digits(c, self.config_sizes)

    def evidence_label(self, e: int) -> str:
        if not self.states:
            return "(no evidence)"
        return ", ".join(f"{s.name}={s.states[i]}"
                         for s, i in zip(self.states, self.evidence_digits(e), strict=True))

    def config_label(self, c: int) -> str:
        return ", ".join(f"{n.name}={n.states[i]}"
                         for n, i in zip(self.action_nodes, self.config_digits(c), strict=True))

    def config_index(self, digits: tuple[int, ...]) -> int:
        return radix.index(digits, self.config_sizes)

    # ------------------------------------------------------------ the action map
    @property
    def action_configs(self) -> tuple[int, ...]:
        """Discrete: env action a -> configuration index."""
        amap = self.checked.action_map
        assert isinstance(amap, DiscreteActionMap)
        return tuple(self.config_index(a) for a in amap.assignments)

    @property
    def box_dims(self) -> tuple[int, ...]:
        """Box: action node k (configuration order) -> the dimension whose sign it is."""
        amap = self.checked.action_map
        assert isinstance(amap, BoxActionMap)
        return tuple(amap.dims.index(n.name) for n in self.action_nodes)

    @property
    def n_actions(self) -> int:
        return self.checked.env.action_n

    def action_label(self, a: int) -> str:
        """Env action a in words, for Discrete action spaces."""
        return f"{a} ({self.config_label(self.action_configs[a])})"

    def reachable_configs(self) -> tuple[bool, ...]:
        """Which configurations some env action produces (every one, for Box)."""
        if self.is_box_action:
            return (True,) * self.n_configs
        hit = set(self.action_configs)
        return tuple(c in hit for c in range(self.n_configs))

    # ------------------------------------------------------------ names
    def ident(self, name: str) -> str:
        return self.idents[name]

    def line_text(self, line: int) -> str:
        """Source line ``line`` without control characters (for generated comments)."""
        lines = self.checked.source.splitlines()
        text = lines[line - 1].strip() if 1 <= line <= len(lines) else ""
        return "".join(ch if ch.isprintable() else " " for ch in text)

    def where(self, line: int) -> str:
        """``file:line`` with the file's base name, for comments."""
        base = re.split(r"[\\/]", self.file)[-1]
        base = "".join(ch if ch.isprintable() else "?" for ch in base)
        return f"{base}:{line}"


@dataclass(frozen=True, eq=False)
class Expr:
    """One node of a lowered expression.

    ``op``: ``const`` (``value``), ``ref`` (reads the observation or let ``name``), ``neg``,
    ``not``, a binary operator of the language (``+ - * / < <= > >= == != and or``) or a
    function name (``abs``, ``where``, ``select``, ...). ``dtype``: ``num`` or ``bool``.
    ``source`` is the AST node it came from (for labels). Nodes compare by identity: the
    code generator keys values it computes once by node. ``kind`` is what the code
    generator dispatches on (``visit_<kind>``).
    """

    op: str
    args: tuple[Expr, ...] = ()
    dtype: str = "num"
    span: Span | None = None
    value: float | None = None
    name: str | None = None
    source: ast.Expr | None = None

    @property
    def is_const(self) -> bool:
        return self.op == "const"

    @property
    def kind(self) -> str:
        """``Const``, ``Ref``, ``Unary`` (neg, not), ``Binary`` or ``Call`` (a function, or
        the lowering's own ``sigmoid`` and ``float``)."""
        if self.op in _KINDS:
            return _KINDS[self.op]
        return "Binary" if self.op in _BINARY else "Call"


_KINDS = {"const": "Const", "ref": "Ref", "neg": "Unary", "not": "Unary"}
_BINARY = frozenset(("+", "-", "*", "/", *ast.COMPARISON_OPS, *ast.LOGICAL_OPS))
