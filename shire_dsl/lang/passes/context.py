"""What the checker's passes share: the file, its diagnostics and its symbol table.

Each pass is a module with one ``run`` function that reads the ``Context`` and what the
passes before it returned, reports through ``Context.error``/``warning`` and keeps going
after an error, so that one run reports every mistake the parse allows.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from shire_dsl.lang import ast
from shire_dsl.lang.envs import EnvSpaces
from shire_dsl.lang.errors import Diagnostic, Span, close_matches, did_you_mean
from shire_dsl.lang.functions import CONSTANTS, FUNCTIONS, NotConstant, fold, why_not_finite

WILDCARD = "_"  # in a CPT row key: any state of that parent


@dataclass
class Symbol:
    kind: str  # "obs" | "let" | "state" | "node"
    type: str  # "number" | "bool" | "discrete"
    span: Span
    states: tuple[str, ...] = ()
    used: bool = False


@dataclass
class Context:
    tree: ast.IntuitionFile
    file: str
    source: str
    env: EnvSpaces | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # gymnasium.make's, for the spaces
    diagnostics: list[Diagnostic] = field(default_factory=list)
    symbols: dict[str, Symbol] = field(default_factory=dict)
    # What each resolved ast.Name refers to, by id(): filled by the scope pass, read by
    # the types pass (a name missing here was reported as unknown already).
    resolved: dict[int, Symbol] = field(default_factory=dict)

    # ------------------------------------------------------------ reporting
    def error(self, message: str, span: Span, hint: str | None = None,
              matches: tuple[str, ...] = ()) -> None:
        self.diagnostics.append(
            Diagnostic(message, span, hint, "error", self.file, self.source, matches))

    def warning(self, message: str, span: Span, hint: str | None = None) -> None:
        self.diagnostics.append(Diagnostic(message, span, hint, "warning", self.file, self.source))

    @property
    def has_errors(self) -> bool:
        return any(d.severity == "error" for d in self.diagnostics)

    def misspelt(self, message: str, span: Span, name: str, candidates: Iterable[str],
                 otherwise: str | None = None) -> None:
        """An error about an unknown ``name``, with the close ``candidates`` as did-you-mean."""
        close = close_matches(name, candidates)
        self.error(message, span, did_you_mean(close) or otherwise, close)

    # ------------------------------------------------------------ names
    def declare(self, ident: ast.Ident, symbol: Symbol) -> bool:
        if ident.name in CONSTANTS or ident.name in FUNCTIONS:
            what = "constant" if ident.name in CONSTANTS else "function"
            self.error(f"'{ident.name}' is a built-in {what} and cannot be redefined",
                       ident.span, "choose another name")
            return False
        if ident.name == "obs":
            self.error("'obs' is the raw observation and cannot be redefined", ident.span)
            return False
        if ident.name == WILDCARD:
            self.error("'_' is the wildcard of CPT row keys and cannot be a name", ident.span,
                       "choose another name")
            return False
        prev = self.symbols.get(ident.name)
        if prev is not None:
            self.error(f"duplicate name '{ident.name}'", ident.span,
                       f"'{ident.name}' was already defined at line {prev.span.line} "
                       f"(as {kind_word(prev.kind)})")
            return False
        self.symbols[ident.name] = symbol
        return True

    def unknown(self, name: str, span: Span, kinds: Iterable[str], what: str = "name",
                context: str = "") -> None:
        kinds = tuple(kinds)
        candidates = [n for n, s in self.symbols.items() if s.kind in kinds]
        if "constant" in kinds:
            candidates += list(CONSTANTS)
        close = close_matches(name, candidates)
        hint = did_you_mean(close)
        later = self._declared_later(name)
        if later is not None and hint is None:
            hint = f"'{name}' is declared later, at line {later}; declare names before using them"
        self.error(f"unknown {what} '{name}'{context}", span, hint, close)

    def _declared_later(self, name: str) -> int | None:
        for item in self.tree.items:
            for ident in declared_idents(item):
                if ident.name == name:
                    return ident.span.line
        return None

    # ------------------------------------------------------------ constants
    def constant(self, expr: ast.Expr | None, what: str, *, positive: bool = False,
                 nonnegative: bool = False) -> float | None:
        """Fold a constant; report if it names run-time values or is not finite."""
        if expr is None:
            return None
        try:
            value = fold(expr)
        except NotConstant as exc:
            self.error(f"{what} must be a constant number", exc.node.span,
                       "use a number such as 0.5 (pi and arithmetic are allowed)")
            return None
        if not math.isfinite(value):
            self.error(f"{what} is not a finite number", expr.span, why_not_finite(expr)[1]
                       if not isinstance(expr, ast.Number) else
                       "thresholds, probabilities and loss options must be finite")
            return None
        if positive and value <= 0:
            self.error(f"{what} must be greater than zero, got {fmt(value)}", expr.span)
            return None
        if nonnegative and value < 0:
            self.error(f"{what} must not be negative, got {fmt(value)}", expr.span)
            return None
        return value

    def state_names(self, idents: tuple[ast.Ident, ...], owner: str) -> tuple[str, ...]:
        """The distinct state names of a state or node declaration (reporting repeats)."""
        seen: dict[str, ast.Ident] = {}
        for ident in idents:
            if ident.name == WILDCARD:
                self.error(f"'_' cannot name a state of {owner}", ident.span,
                           "'_' is the wildcard of CPT row keys; choose another name")
            elif ident.name in seen:
                self.error(f"duplicate state '{ident.name}' in {owner}", ident.span,
                           "each state is listed once")
            seen.setdefault(ident.name, ident)
        if len(seen) < 2:
            self.error(f"{owner} needs at least two states", idents[0].span if idents else
                       Span.point(1, 1), "a variable with one state carries no information")
        return tuple(seen)


def declared_idents(item: ast.Item) -> list[ast.Ident]:
    if isinstance(item, ast.ObserveIndex):
        return [b.name for b in item.bindings]
    if isinstance(item, ast.ObserveDecode):
        return list(item.names)
    if isinstance(item, ast.Let | ast.StateDecl | ast.NodeDecl):
        return [item.name]
    return []


def kind_word(kind: str) -> str:
    return {"obs": "an observation", "let": "a let binding", "state": "an abstract state",
            "node": "a node", "constant": "a constant"}[kind]


def fmt(v: float) -> str:
    return f"{v:g}"
