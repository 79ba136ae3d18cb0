"""The guide clause as text on its own: what ``--set guide=...`` reads, and the canonical
form a checked clause prints as (``format_guide``), each the other's inverse."""

from __future__ import annotations

from shire_dsl.lang import ast
from shire_dsl.lang.errors import Diagnostic, ShireError, Span
from shire_dsl.lang.model import GUIDE_KINDS, GuidePart, GuideSpec
from shire_dsl.lang.parser import parse_guide
from shire_dsl.lang.passes import guide
from shire_dsl.lang.passes.context import Context

__all__ = ["canonical_guide", "format_guide", "parse_guide_text"]


def parse_guide_text(text: str, file: str = "<guide>") -> GuideSpec:
    """The checked spec of ``text``, a guide clause without its keyword
    (``prior beta 2 + rollin share 0.3``); raise ``ShireError`` at the column of ``text``
    where it goes wrong, with the same messages as the clause in a file."""
    if not text.strip():
        raise ShireError([Diagnostic(
            "no guidance mechanism", Span.point(1, 1),
            "name one or more, joined by '+': " + ", ".join(GUIDE_KINDS), file=file,
            source=text)])
    decl = parse_guide(text, file)
    ctx = Context(ast.IntuitionFile(ast.Ident("guide"), "", ()), file, text)
    spec = guide.run(ctx, decl)
    if ctx.has_errors or spec is None:
        raise ShireError(ctx.diagnostics)
    return spec


def format_guide(spec: GuideSpec) -> str:
    """The canonical text of ``spec`` after the keyword: every mechanism with every setting,
    ``prior beta 1 floor 0.1 + rollin share 0.3 continue 0.97``."""
    return " + ".join(_part(p) for p in spec.parts)


def _part(part: GuidePart) -> str:
    switches = {g.name for g in GUIDE_KINDS[part.kind] if g.switch}
    return " ".join([part.kind, *(f"{name} {number_text(v)}" for name, v in part.settings
                                  if not (name in switches and v == 0))])


def number_text(value: float) -> str:
    """The shortest text that reads back as ``value``: ``1`` for 1.0, ``0.97``, ``1e-05``."""
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def canonical_guide(text: str, file: str = "guide") -> str:
    """The canonical text of a guide given on its own (``--set guide=...``, ``shire bench
    --guide``), or a one-line ValueError with the message, the column and the hint."""
    try:
        return format_guide(parse_guide_text(text, file))
    except ShireError as exc:
        d = exc.diagnostics[0]
        hint = f" ({d.hint})" if d.hint else ""
        raise ValueError(f"{d.message} at column {d.span.column}{hint}") from None
