"""What the language server knows about a document, as plain functions (no pygls here).

- ``diagnostics``: what ``shire check --format json`` prints for the text, as its JSON dicts
  (the checker's errors and warnings, and the compiled table's warnings for a valid file);
- ``formatted``: what ``shire fmt`` prints, or None for a file that does not parse;
- ``hover``: what a name under the cursor is (a state's definition, an observation's index).

Positions here are the checker's: 1-based lines and columns counted in characters. The
server converts them to the editor's 0-based UTF-16 positions (``utf16_column``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from shire_dsl.lang import ast
from shire_dsl.lang.errors import Diagnostic, ShireError, Span

_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def diagnostics(text: str, file: str) -> list[dict[str, object]]:
    """The diagnostics ``shire check --format json FILE`` prints for ``text``."""
    from shire_dsl.lang import check_source

    try:
        checked = check_source(text, file)
    except ShireError as exc:
        return [d.to_json() for d in exc.diagnostics]
    found: list[Diagnostic] = [*checked.warnings, *_table_warnings(checked)]
    return [d.to_json() for d in found]


def _table_warnings(checked) -> list[Diagnostic]:
    # As `shire check` does: rows of the table q that put their weight where no env action
    # goes. It infers the table, which only a file without errors gets to.
    from shire_dsl.explain.diagnose import unreachable_q

    return list(unreachable_q(checked))


def formatted(text: str, file: str) -> str | None:
    """``shire fmt``'s output for ``text``, or None if it has syntax errors."""
    from shire_dsl.lang import format_source

    try:
        return format_source(text, file)
    except ShireError:
        return None


def utf16_column(line: str, column: int) -> int:
    """The 0-based UTF-16 offset of 1-based character ``column`` in ``line`` (LSP's unit)."""
    head = line[: max(column - 1, 0)]
    return len(head.encode("utf-16-le")) // 2 + max(column - 1 - len(line), 0)


def character_column(line: str, utf16: int) -> int:
    """The 1-based character column at 0-based UTF-16 offset ``utf16`` of ``line``."""
    units = 0
    for i, ch in enumerate(line):
        units += 2 if ord(ch) > 0xFFFF else 1
        if utf16 < units:  # inside this character (both halves of a surrogate pair name it)
            return i + 1
    return len(line) + 1


@dataclass(frozen=True)
class Hover:
    """Markdown about the name at a position, and the name's span."""

    markdown: str
    span: Span


def word_at(text: str, line: int, column: int) -> tuple[str, Span] | None:
    """The name covering 1-based ``line``:``column`` (outside comments and strings)."""
    lines = text.splitlines()
    if not 1 <= line <= len(lines):
        return None
    src = lines[line - 1]
    code = _code_part(src)
    for m in _WORD.finditer(code):
        if m.start() < column <= m.end() and not code[m.start() - 1: m.start()].isdigit():
            return m.group(), Span(line, m.start() + 1, line, m.end() + 1)
    return None


def _code_part(line: str) -> str:
    """``line`` with its comment cut off and string contents blanked (lengths kept)."""
    out: list[str] = []
    in_string = escaped = False
    for ch in line:
        if not in_string:
            if ch == "#":
                break
            in_string = ch == '"'
            out.append(ch)
        elif escaped:
            escaped = False
            out.append(" ")
        else:
            escaped = ch == "\\"
            in_string = ch != '"'
            out.append(" " if in_string else ch)
    return "".join(out)


def hover(text: str, line: int, column: int) -> Hover | None:
    """What the name at 1-based ``line``:``column`` is, or None (no name, or no parse)."""
    from shire_dsl.lang import parse

    found = word_at(text, line, column)
    if found is None:
        return None
    name, span = found
    try:
        tree = parse(text.removeprefix("\ufeff"))
    except ShireError:
        return None
    described = _declarations(tree, text.removeprefix("\ufeff")).get(name)
    return Hover(described, span) if described else None


def _source(text: str, span: Span, first_line_only: bool = False) -> str:
    lines = text.splitlines()[span.line - 1: span.end_line]
    if first_line_only or not lines:
        return lines[0].strip().removesuffix("{").rstrip() if lines else ""
    indent = min(len(s) - len(s.lstrip()) for s in lines if s.strip())
    return "\n".join(s[indent:] for s in lines)


def _block(code: str) -> str:
    return f"```intuit\n{code}\n```"


def _declarations(tree: ast.IntuitionFile, text: str) -> dict[str, str]:
    """Every declared name's hover text: observations, lets, abstract states, nodes."""
    out: dict[str, str] = {}
    for item in tree.items:
        if isinstance(item, ast.ObserveIndex):
            for b in item.bindings:
                out[b.name.name] = _observation(tree.env_id, b.name.name, int(b.index.value))
        elif isinstance(item, ast.ObserveDecode):
            radices = ", ".join(r.text for r in item.radices)
            for digit, ident in enumerate(item.names):
                out[ident.name] = (f"**observation** `{ident.name}`: digit {digit} (most significant "
                                   f"first) of `decode(obs, [{radices}])`")
        elif isinstance(item, ast.Let):
            out[item.name.name] = "**let**\n\n" + _block(_source(text, item.span))
        elif isinstance(item, ast.StateDecl):
            states = ", ".join(s.name for s in item.states)
            out[item.name.name] = (f"**abstract state** with {len(item.states)} values ({states})\n\n"
                                   + _block(_source(text, item.span)))
        elif isinstance(item, ast.NodeDecl):
            given = ", ".join(p.name for p in item.parents) or "no parents"
            out[item.name.name] = (f"**node**, given {given}; {len(item.rows)} CPT rows\n\n"
                                   + _block(_source(text, item.span, first_line_only=True)))
    return out


def _observation(env_id: str, name: str, index: int) -> str:
    head = f"**observation** `{name} = obs[{index}]`: component {index} of the observation"
    try:
        from shire_dsl.lang.envs import env_spaces

        spaces = env_spaces(env_id)
    except Exception:  # an unknown or broken env is the checker's to report, not the hover's
        return head
    return f"{head} ({env_id}: {spaces.describe_obs()})"
