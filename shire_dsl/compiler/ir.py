"""The compiler's IR: a checked intuition resolved into the graph the kernel computes.

``lower`` takes the front end's ``CheckedIntuition`` and keeps only what reaches an
abstract state (dead observations and lets are dropped), gives every value a sanitised
Python identifier, and lays out the two index spaces the kernel works in:

- evidence: the joint state of the abstract states, in declaration order, mixed radix
  with the first state most significant;
- configurations: the joint state of the action nodes, in declaration order, mixed radix
  with the first action node most significant.
"""

from __future__ import annotations

import keyword
import math
import re
from dataclasses import dataclass, field

from shire_dsl.lang import ast
from shire_dsl.lang.functions import CONSTANTS
from shire_dsl.lang.model import (
    AbstractState,
    BoxActionMap,
    CheckedIntuition,
    DiscreteActionMap,
    IntuitionNode,
    LetVar,
    ObsVar,
)

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def sanitize(name: str, prefix: str) -> str:
    """A Python identifier for a user name: ``prefix`` + the name with anything unsafe replaced.

    The grammar already limits names to ``[A-Za-z_][A-Za-z0-9_]*``; the prefix keeps them
    clear of Python keywords and of the generated module's own names whatever they are.
    """
    cleaned = re.sub(r"[^A-Za-z0-9_]", "_", name) or "_"
    ident = f"{prefix}_{cleaned}"
    assert _IDENT.match(ident) and not keyword.iskeyword(ident), ident
    return ident


def names_in(expr: ast.Expr | None) -> set[str]:
    """The variable names an expression reads (constants such as ``pi`` excluded)."""
    out: set[str] = set()

    def walk(e: ast.Expr | None) -> None:
        if e is None:
            return
        if isinstance(e, ast.Name):
            if e.id not in CONSTANTS:
                out.add(e.id)
        elif isinstance(e, ast.Unary):
            walk(e.operand)
        elif isinstance(e, ast.Binary):
            walk(e.left)
            walk(e.right)
        elif isinstance(e, ast.Call):
            for a in e.args:
                walk(a)

    walk(expr)
    return out


def state_reads(state: AbstractState) -> set[str]:
    if state.kind == "cases":
        out: set[str] = set()
        for _, cond in state.cases:
            out |= names_in(cond)
        return out
    return names_in(state.value)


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
    def n_evidence(self) -> int:
        return math.prod(len(s.states) for s in self.states)

    @property
    def n_configs(self) -> int:
        return math.prod(len(n.states) for n in self.action_nodes)

    @property
    def evidence_strides(self) -> tuple[int, ...]:
        return _strides([len(s.states) for s in self.states])

    @property
    def config_strides(self) -> tuple[int, ...]:
        return _strides([len(n.states) for n in self.action_nodes])

    @property
    def soft(self) -> bool:
        return any(s.softness is not None for s in self.states)

    @property
    def is_box_action(self) -> bool:
        return isinstance(self.checked.action_map, BoxActionMap)

    # ------------------------------------------------------------ index spaces
    def evidence_digits(self, e: int) -> tuple[int, ...]:
        return _digits(e, [len(s.states) for s in self.states])

    def config_digits(self, c: int) -> tuple[int, ...]:
        return _digits(c, [len(n.states) for n in self.action_nodes])

    def evidence_label(self, e: int) -> str:
        if not self.states:
            return "(no evidence)"
        return ", ".join(f"{s.name}={s.states[i]}"
                         for s, i in zip(self.states, self.evidence_digits(e), strict=True))

    def config_label(self, c: int) -> str:
        return ", ".join(f"{n.name}={n.states[i]}"
                         for n, i in zip(self.action_nodes, self.config_digits(c), strict=True))

    def config_index(self, digits: tuple[int, ...]) -> int:
        return sum(d * s for d, s in zip(digits, self.config_strides, strict=True))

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


def _strides(sizes: list[int]) -> tuple[int, ...]:
    out = []
    acc = 1
    for s in reversed(sizes):
        out.append(acc)
        acc *= s
    return tuple(reversed(out))


def _digits(index: int, sizes: list[int]) -> tuple[int, ...]:
    out = []
    for s in reversed(sizes):
        out.append(index % s)
        index //= s
    return tuple(reversed(out))


def lower(checked: CheckedIntuition) -> IntuitionIR:
    """Resolve a checked intuition into the kernel's IR."""
    # Walk back from the abstract states to the lets and observations they need.
    needed: set[str] = set()
    for s in checked.states:
        needed |= state_reads(s)
    let_by_name = {v.name: v for v in checked.lets}
    for let in reversed(checked.lets):  # a let can only read names declared before it
        if let.name in needed:
            needed |= names_in(let.expr)
    observations = tuple(o for o in checked.observations if o.name in needed)
    lets = tuple(v for v in checked.lets if v.name in needed and v.name in let_by_name)

    idents: dict[str, str] = {}
    for o in checked.observations:
        idents[o.name] = sanitize(o.name, "o")
    for v in checked.lets:
        idents[v.name] = sanitize(v.name, "l")
    for s in checked.states:
        idents[s.name] = sanitize(s.name, "s")
    for n in checked.nodes:
        idents[n.name] = sanitize(n.name, "n")

    by_name = {n.name: n for n in checked.nodes}
    return IntuitionIR(
        checked=checked,
        observations=observations,
        lets=lets,
        states=checked.states,
        nodes=checked.nodes,
        action_nodes=tuple(by_name[a] for a in checked.action_nodes),
        idents=idents,
    )
