"""The checked intuition: the AST resolved into plain, validated values.

This is what the checker hands to the compiler. Every name here is known to exist,
every probability is a float that has passed the checks, and nodes come in topological
order. Expressions stay as AST nodes (the compiler turns them into torch code), but
they have been type checked.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from shire_dsl.lang import ast, radix
from shire_dsl.lang.envs import EnvSpaces
from shire_dsl.lang.errors import NOWHERE, Diagnostic, Span


@dataclass(frozen=True)
class ObsVar:
    """An observation component: ``obs[index]`` or one digit of a mixed-radix decode."""

    name: str
    index: int | None = None  # Box component
    digit: int | None = None  # position in the decode, most significant first
    radices: tuple[int, ...] = ()
    span: Span = field(default=NOWHERE, compare=False)

    @property
    def divisor(self) -> int:
        """obs // divisor % radix gives this digit."""
        assert self.digit is not None
        return math.prod(self.radices[self.digit + 1 :])

    @property
    def radix(self) -> int:
        assert self.digit is not None
        return self.radices[self.digit]


@dataclass(frozen=True)
class LetVar:
    name: str
    expr: ast.Expr
    type: str  # "number" | "bool"
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class AbstractState:
    """A discrete variable computed from the observation (an evidence node of the net)."""

    name: str
    states: tuple[str, ...]
    kind: str  # "threshold" | "bins" | "cases"
    value: ast.Expr | None  # threshold/bins input
    edges: tuple[float, ...] = ()  # threshold: (t,); bins: increasing edges
    cases: tuple[tuple[int, ast.Expr | None], ...] = ()  # (state index, condition or None)
    softness: float | None = None
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class IntuitionNode:
    """A node with a CPT. ``table[r]`` is the distribution for parent combination ``r``.

    Parent combinations are enumerated in mixed radix, first parent most significant.
    ``row_lines[r]`` is the source line of the row (or default) that supplied it.
    """

    name: str
    states: tuple[str, ...]
    parents: tuple[str, ...]
    table: tuple[tuple[float, ...], ...]
    role: str  # "action" | "hidden"
    row_lines: tuple[int, ...] = ()
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class DiscreteActionMap:
    """Env action ``a`` is the action-node configuration ``assignments[a]`` (state indices)."""

    n: int
    assignments: tuple[tuple[int, ...], ...]
    lines: tuple[int, ...] = ()


@dataclass(frozen=True)
class BoxActionMap:
    """Dimension ``d``'s sign is node ``dims[d]``'s state (first state negative); None is free."""

    dims: tuple[str | None, ...]
    lines: tuple[int, ...] = ()


# `schedule until_reward R` without `over N episodes`: the mean return of the last 10
# training episodes is compared with R, in `shire train` and the SB3 callback alike.
UNTIL_REWARD_WINDOW = 10

# The trust kinds, the one list (grammar.lark's TRUST_KIND spells the same words; a test ties
# them): off, a constant pull; advantage, gated and critic judge rows by one-step advantages;
# returns judges the intuition as a policy by the return it earns (docs/trust.md).
TRUST_KINDS: tuple[str, ...] = ("off", "advantage", "gated", "critic", "returns")


@dataclass(frozen=True)
class GuideSetting:
    """One setting of a guidance mechanism: its name, its default and the values it admits
    (``low`` and ``high`` included unless marked open)."""

    name: str
    default: float
    low: float
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False  # a whole number (a count of env steps)
    switch: bool = False  # 0 or 1, off by default, and written only where it is on

    def admits(self, value: float) -> bool:
        if not math.isfinite(value) or (self.integer and not float(value).is_integer()):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    @property
    def range_text(self) -> str:
        """The admitted values as the docs write them: ``0 < floor <= 1``."""
        if math.isinf(self.high):
            text = f"{self.name} {'>' if self.low_open else '>='} {self.low:g}"
        else:
            text = (f"{self.low:g} {'<' if self.low_open else '<='} {self.name} "
                    f"{'<' if self.high_open else '<='} {self.high:g}")
        return text + (", a whole number" if self.integer else "")


# The guidance mechanisms, the one list: each kind and its settings, in canonical order
# (the grammar reads a kind and its settings as names, the guide pass checks them against
# this; docs/language.md says what each does). hinge: the loss clause's pull, nothing of
# its own; prior: policy = softmax(f(s) + beta log((1 - floor) q + floor / |A|)); rollin:
# the intuition acts for the first steps of a share of the episodes, each step continuing
# the roll-in with probability `continue` (JSRL); shaping: the intuition's value as a
# reward term, mixed by lambda rising to 1 over `rise` env steps (HuRL); off: no guidance.
GUIDE_OFF = "off"
GUIDE_KINDS: Mapping[str, tuple[GuideSetting, ...]] = MappingProxyType({
    "hinge": (),
    "prior": (GuideSetting("beta", 1.0, 0.0, low_open=True),
              GuideSetting("floor", 0.1, 0.0, 1.0, low_open=True),
              # 1: before training, drop (make uniform) every row whose removal raises the
              # intuition's greedy return, by a row-ablation probe whose steps count
              GuideSetting("ablate", 0.0, 0.0, 1.0, integer=True, switch=True)),
    "rollin": (GuideSetting("share", 0.3, 0.0, 1.0, high_open=True),
               GuideSetting("continue", 0.97, 0.0, 1.0, high_open=True)),
    "shaping": (GuideSetting("lambda", 0.9, 0.0, 1.0),
                GuideSetting("rise", 100000.0, 0.0, low_open=True, integer=True)),
    GUIDE_OFF: (),
})


@dataclass(frozen=True)
class GuidePart:
    """One mechanism of a guide clause, with every setting (those not written at their
    defaults), in ``GUIDE_KINDS[kind]``'s order."""

    kind: str  # one of GUIDE_KINDS
    settings: tuple[tuple[str, float], ...] = ()
    span: Span = field(default=NOWHERE, compare=False)

    def setting(self, name: str) -> float:
        for key, value in self.settings:
            if key == name:
                return value
        raise KeyError(f"guide {self.kind} has no setting {name!r}")


@dataclass(frozen=True)
class GuideSpec:
    """How the intuition guides training: one or more mechanisms, combined, in
    ``GUIDE_KINDS``' order (a combination does not depend on the order written)."""

    parts: tuple[GuidePart, ...]
    span: Span = field(default=NOWHERE, compare=False)

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(p.kind for p in self.parts)

    def part(self, kind: str) -> GuidePart | None:
        """The mechanism ``kind``, or None if the clause does not name it."""
        return next((p for p in self.parts if p.kind == kind), None)


@dataclass(frozen=True)
class LossSpec:
    kind: str = "hinge"  # "hinge" | "cross_entropy"
    margin: float = 1.0
    weights: tuple[tuple[str, float], ...] = ()  # one per action node, in action-node order
    coef: float = 1.0
    schedule: str = "constant"  # "constant" | "linear" | "until_reward"
    schedule_value: float | None = None
    # until_reward: the training episodes whose mean return is compared with R (None otherwise).
    schedule_window: int | None = None
    # Per-evidence-row trust (see shire_dsl.guide.trust); None: the runtime's default.
    trust: str | None = None  # one of TRUST_KINDS
    trust_prior: float | None = None
    trust_rate: float | None = None


@dataclass(frozen=True)
class CheckedIntuition:
    name: str
    env: EnvSpaces
    description: str | None
    observations: tuple[ObsVar, ...]
    lets: tuple[LetVar, ...]
    states: tuple[AbstractState, ...]  # only those the net uses, in declaration order
    nodes: tuple[IntuitionNode, ...]  # topological order
    action_nodes: tuple[str, ...]  # declaration order; configurations enumerate these
    action_map: DiscreteActionMap | BoxActionMap
    loss: LossSpec
    # The guide clause; None: the file names none, and the trainer's default applies.
    guide: GuideSpec | None = None
    file: str = "<input>"
    source: str = field(default="", repr=False, compare=False)
    tree: ast.IntuitionFile | None = field(default=None, repr=False, compare=False)
    warnings: tuple[Diagnostic, ...] = field(default=(), compare=False)
    # gymnasium.make's keywords for the env checked against: the file's `with` clause under
    # the caller's; every command that makes the intuition's env makes it with these
    env_kwargs: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def state(self, name: str) -> AbstractState:
        return next(s for s in self.states if s.name == name)

    def node(self, name: str) -> IntuitionNode:
        return next(n for n in self.nodes if n.name == name)

    def cardinality(self, name: str) -> int:
        for s in self.states:
            if s.name == name:
                return len(s.states)
        return len(self.node(name).states)

    def parent_sizes(self, node: str) -> tuple[int, ...]:
        return tuple(self.cardinality(p) for p in self.node(node).parents)

    def row_index(self, node: str, parent_digits: Mapping[str, int]) -> int:
        """The CPT row of ``node`` for its parents' states (state indices by parent name)."""
        return radix.index([parent_digits[p] for p in self.node(node).parents],
                           self.parent_sizes(node))

    def row_digits(self, node: str, r: int) -> tuple[int, ...]:
        """The parents' state indices of ``node``'s CPT row ``r`` (the inverse)."""
        return radix.digits(r, self.parent_sizes(node))

    @property
    def n_evidence(self) -> int:
        return math.prod(len(s.states) for s in self.states)

    @property
    def n_configs(self) -> int:
        return math.prod(len(self.node(a).states) for a in self.action_nodes)

    def config_index(self, digits: Sequence[int]) -> int:
        """The index of an action-node configuration (state indices, action-node order)."""
        return radix.index(digits, [len(self.node(a).states) for a in self.action_nodes])
