"""One error type for every phase: a list of diagnostics, each with a source span.

A diagnostic renders as ``file:line:col: error: message``, then the source line, a caret
under the offending text, and a hint where one helps.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field


@dataclass(frozen=True, order=True)
class Span:
    """1-based line and column of the first character, and of one past the last."""

    line: int
    column: int
    end_line: int
    end_column: int

    @staticmethod
    def point(line: int, column: int) -> Span:
        return Span(line, column, line, column + 1)

    @staticmethod
    def of_token(tok) -> Span:
        """Where a lark token lies (its line, column, end_line and end_column)."""
        return Span(tok.line, tok.column, tok.end_line, tok.end_column)


NOWHERE = Span(1, 1, 1, 1)


@dataclass(frozen=True)
class Diagnostic:
    message: str
    span: Span = NOWHERE
    hint: str | None = None
    severity: str = "error"  # "error" | "warning"
    file: str = "<input>"
    source: str | None = field(default=None, repr=False, compare=False)
    did_you_mean: tuple[str, ...] = ()  # close matches of a misspelt name, best first

    def render(self) -> str:
        head = f"{self.file}:{self.span.line}:{self.span.column}: {self.severity}: {self.message}"
        lines = [head]
        src_line = _source_line(self.source, self.span.line)
        if src_line is not None:
            shown = src_line.expandtabs(4) if "\t" not in src_line else src_line.replace("\t", " ")
            lines.append(f"    {shown}")
            start = max(self.span.column, 1)
            if self.span.end_line == self.span.line and self.span.end_column > start:
                width = self.span.end_column - start
            else:
                width = 1
            width = max(1, min(width, len(shown) - start + 2))
            lines.append("    " + " " * (start - 1) + "^" + "~" * (width - 1))
        if self.hint:
            lines.append(f"    hint: {self.hint}")
        return "\n".join(lines)

    def with_file(self, file: str, source: str | None) -> Diagnostic:
        return Diagnostic(self.message, self.span, self.hint, self.severity, file, source,
                          self.did_you_mean)

    def to_json(self) -> dict[str, object]:
        """The diagnostic as ``shire check --format json`` prints it (the schema is pinned by
        tests/lang/test_check_json.py)."""
        return {
            "file": self.file,
            "line": self.span.line,
            "column": self.span.column,
            "end_line": self.span.end_line,
            "end_column": self.span.end_column,
            "severity": self.severity,
            "message": self.message,
            "hint": self.hint,
            "did_you_mean": list(self.did_you_mean),
        }


def _source_line(source: str | None, line: int) -> str | None:
    if source is None:
        return None
    lines = source.splitlines()
    if 1 <= line <= len(lines):
        return lines[line - 1]
    return None


class ShireError(Exception):
    """The project's own error type: one or more diagnostics about a user's input."""

    def __init__(self, diagnostics: Iterable[Diagnostic] | str):
        if isinstance(diagnostics, str):
            diagnostics = [Diagnostic(diagnostics)]
        self.diagnostics: tuple[Diagnostic, ...] = tuple(diagnostics)
        super().__init__(self.render())

    @property
    def errors(self) -> tuple[Diagnostic, ...]:
        return tuple(d for d in self.diagnostics if d.severity == "error")

    def render(self) -> str:
        return "\n".join(d.render() for d in self.diagnostics)

    def __str__(self) -> str:
        return self.render()


def close_matches(name: str, candidates: Iterable[str]) -> tuple[str, ...]:
    """Up to three candidates close to a misspelt ``name``, best first."""
    import difflib

    return tuple(difflib.get_close_matches(name, sorted(set(candidates)), n=3, cutoff=0.6))


def did_you_mean(close: tuple[str, ...]) -> str | None:
    """The hint for ``close_matches``' answer, or None if there is none."""
    if not close:
        return None
    if len(close) == 1:
        return f"did you mean '{close[0]}'?"
    return "did you mean " + ", ".join(f"'{c}'" for c in close[:-1]) + f" or '{close[-1]}'?"


def suggest(name: str, candidates: Iterable[str]) -> str | None:
    """A 'did you mean' hint for a misspelt name, or None."""
    return did_you_mean(close_matches(name, candidates))
