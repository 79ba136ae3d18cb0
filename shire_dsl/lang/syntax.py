"""lark's syntax errors as diagnostics a person can act on: what was found, what the grammar
expected there (in words), and a hint for the common mistakes."""

from __future__ import annotations

from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

from shire_dsl.lang.errors import Diagnostic, Span
from shire_dsl.lang.model import TRUST_KINDS

TERMINAL_WORDS = {
    "NAME": "a name",
    "NUMBER": "a number",
    "STRING": 'a string such as "CartPole-v1"',
    "LOSS_KIND": "'hinge' or 'cross_entropy'",
    "SCHEDULE_KIND": "'constant', 'linear' or 'until_reward'",
    "TRUST_KIND": ", ".join(f"'{k}'" for k in TRUST_KINDS[:-1]) + f" or '{TRUST_KINDS[-1]}'",
    "COMP_OP": "a comparison",
    "ADD_OP": "'+' or '-'",
    "MUL_OP": "'*' or '/'",
    "$END": "end of file",
}


def _describe_terminal(name: str, terminals) -> str:
    if name in TERMINAL_WORDS:
        return TERMINAL_WORDS[name]
    for term in terminals:
        if term.name == name and term.pattern.type == "str":
            return f"'{term.pattern.value}'"
    return name.lower()


def _expected(expected, terminals) -> str:
    words = sorted({_describe_terminal(t, terminals) for t in expected})
    if len(words) > 8:
        words = [*words[:8], "..."]
    if len(words) == 1:
        return words[0]
    return ", ".join(words[:-1]) + " or " + words[-1]


def syntax_diagnostic(exc: UnexpectedInput, text: str, terminals) -> Diagnostic:
    """lark's ``exc`` on ``text`` as one diagnostic; ``terminals``: the grammar's (lark's
    ``Lark.terminals``), which name what was expected."""
    line = getattr(exc, "line", None) or 1
    column = getattr(exc, "column", None) or 1
    if isinstance(exc, UnexpectedToken):
        tok = exc.token
        if tok.type == "$END":
            lines = text.splitlines() or [""]
            line, column = len(lines), len(lines[-1]) + 1
            got = "end of file"
            span = Span.point(line, column)
        else:
            got = f"'{tok}'"
            span = Span.of_token(tok) if tok.line is not None else Span.point(line, column)
        message = f"unexpected {got}; expected {_expected(exc.accepts or exc.expected, terminals)}"
        hint = _syntax_hint(exc)
        return Diagnostic(message, span, hint)
    if isinstance(exc, UnexpectedCharacters):
        char = text[exc.pos_in_stream] if exc.pos_in_stream < len(text) else "?"
        hint = None
        if char == '"':
            hint = "strings are written in double quotes on one line"
        elif char in "[]":
            hint = "square brackets appear only in obs[i], decode(...) and bins(...) edge lists"
        return Diagnostic(f"unexpected character {char!r}", Span.point(line, column), hint)
    if isinstance(exc, UnexpectedEOF):
        lines = text.splitlines() or [""]
        return Diagnostic("unexpected end of file", Span.point(len(lines), len(lines[-1]) + 1),
                          "is a closing '}' missing?")
    return Diagnostic(str(exc), Span.point(line, column))


def _syntax_hint(exc: UnexpectedToken) -> str | None:
    expected = set(exc.accepts or exc.expected)
    tok = exc.token
    if tok.type == "$END" and "RBRACE" in expected:
        return "is a closing '}' missing?"
    if tok.type == "NAME" and "COLON" in expected:
        return "a CPT row is written `(state, ...): p1, p2, ...`"
    if (str(tok) == "=" and "COMP_OP" in expected) or (str(tok) == "=" and "RPAR" in expected):
        return "use '==' to compare"
    if expected == {"NUMBER", "MINUS"}:  # only a guide setting's value is a bare number
        return "a guide setting is a name and a number, such as `beta 2` (no '=')"
    if tok.type == "NUMBER" and "NAME" in expected:
        return "a name is expected here; names start with a letter or '_'"
    return None
