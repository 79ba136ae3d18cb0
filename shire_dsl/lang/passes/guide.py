"""Pass 6, guide: the guide clause's mechanisms and settings resolved against
``GUIDE_KINDS``, every setting filled in (those not written at their defaults)."""

from __future__ import annotations

from shire_dsl.lang import ast
from shire_dsl.lang.errors import Span, close_matches, did_you_mean
from shire_dsl.lang.model import GUIDE_KINDS, GUIDE_OFF, GuidePart, GuideSpec
from shire_dsl.lang.passes.context import Context, fmt


def _words(names) -> str:
    names = [f"'{n}'" for n in names]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def run(ctx: Context, decl: ast.GuideDecl | None) -> GuideSpec | None:
    """The checked clause; None without one (the trainer's default applies)."""
    if decl is None:
        return None
    parts: dict[str, GuidePart] = {}
    for term in decl.terms:
        part = _part(ctx, term)
        if part is None:
            continue
        if part.kind in parts:
            ctx.error(f"guide mechanism '{part.kind}' is given twice", term.kind.span,
                      "name each mechanism once; write all its settings there")
            continue
        parts[part.kind] = part
    off = next((t for t in decl.terms if t.kind.name == GUIDE_OFF), None)
    if off is not None and len(decl.terms) > 1:
        ctx.error("'guide off' cannot be combined with other mechanisms", off.kind.span,
                  "off means no guidance at all: drop 'off', or the mechanisms beside it")
    order = list(GUIDE_KINDS)
    return GuideSpec(tuple(sorted(parts.values(), key=lambda p: order.index(p.kind))), decl.span)


def _part(ctx: Context, term: ast.GuideTerm) -> GuidePart | None:
    kind = term.kind.name
    if kind not in GUIDE_KINDS:
        _misspelt(ctx, f"unknown guide mechanism '{kind}'", term.kind.span, kind, GUIDE_KINDS,
                  f"the mechanisms are {_words(GUIDE_KINDS)}")
        return None
    allowed = {s.name: s for s in GUIDE_KINDS[kind]}
    values: dict[str, float] = {}
    for option in term.options:
        name = option.name.name
        setting = allowed.get(name)
        if setting is None:
            _misspelt(ctx, f"guide {kind} has no setting '{name}'", option.name.span, name,
                      allowed, f"{kind}'s settings are {_words(allowed)}" if allowed
                      else f"{kind} takes no settings")
            continue
        if name in values:
            ctx.error(f"guide {kind} {name} is given twice", option.name.span,
                      "give each setting once")
            continue
        value = option.value.value
        if not setting.admits(value):
            ctx.error(f"guide {kind} {name} {fmt(value)} is out of range", option.value.span,
                      f"{setting.range_text} (default {fmt(setting.default)})")
            continue
        values[name] = value
    return GuidePart(kind, tuple((s.name, values.get(s.name, s.default)) for s in GUIDE_KINDS[kind]),
                     term.span)


def _misspelt(ctx: Context, message: str, span: Span, name: str, candidates, listing: str
              ) -> None:
    """An unknown word: the close candidates as did-you-mean, and every candidate listed."""
    close = close_matches(name, candidates)
    hint = did_you_mean(close)
    ctx.error(message, span, f"{hint} ({listing})" if hint else listing, close)
