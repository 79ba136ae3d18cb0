"""A fit written back as ``.intuit`` text: the formatted file with only its CPT rows changed.

Each written row that supplied exactly one parent combination keeps its line, with the
fitted distribution and a ``# fit:`` comment giving the samples behind it; a row that
supplied several (a ``_`` wildcard or ``default``) becomes one explicit row per
combination, since their fitted distributions differ. Every other line, comments included,
is the ``shire fmt`` text byte for byte. Probabilities are rounded to ``digits`` decimals by
largest remainder, so that each row sums to 1 exactly.
"""

from __future__ import annotations

import numpy as np

from shire_dsl.fit.estimate import FitError, FitResult, NodeFit
from shire_dsl.lang import ast, check_source, format_source, radix
from shire_dsl.lang.errors import ShireError
from shire_dsl.lang.parser import parse_with_comments

MARK = "# fit:"


def rounded(probs: np.ndarray, digits: int) -> list[str]:
    """``probs`` (summing to 1) as decimal strings of ``digits`` places that sum to 1."""
    unit = 10**digits
    scaled = np.asarray(probs, dtype=np.float64) * unit
    floor = np.floor(scaled).astype(np.int64)
    short = unit - int(floor.sum())
    for i in np.argsort(-(scaled - floor), kind="stable")[:max(short, 0)]:
        floor[i] += 1
    out = []
    for u in floor:
        text = f"{int(u) // unit}.{int(u) % unit:0{digits}d}".rstrip("0")
        out.append(text + "0" if text.endswith(".") else text)
    return out


def _count_text(node: NodeFit, r: int) -> str:
    n = float(node.counts[r])
    if n <= 0:
        return f"{MARK} no data, written row kept"
    shown = f"{round(n):,}" if abs(n - round(n)) < 1e-6 else f"{n:,.1f}"
    return f"{MARK} {shown} {'expected ' if node.expected else ''}sample{'s' if shown != '1' else ''}"


def _key(node: NodeFit, r: int, cards: dict[str, int], names: dict[str, tuple[str, ...]]) -> str:
    if not node.parents:
        return "default"
    digits = [names[p][d] for p, d in
              zip(node.parents, radix.digits(r, [cards[p] for p in node.parents]), strict=True)]
    return digits[0] if len(digits) == 1 else "(" + ", ".join(digits) + ")"


def _author_comment(text: str | None) -> str:
    """A trailing comment without an earlier fit's count."""
    if text is None or not text.startswith(MARK):
        return "" if text is None else "  " + text
    rest = text.find("  #")
    return "" if rest < 0 else text[rest:]


def fitted_text(intuition, fit: FitResult, digits: int = 4) -> str:
    """The intuition's formatted text with its CPT rows replaced by ``fit``'s."""
    file = intuition.checked.file
    text = format_source(intuition.source, file)
    kwargs = intuition.checked.env_kwargs  # the env the intuition was checked against
    checked = check_source(text, file, kwargs)
    tree, comments = parse_with_comments(text, file)
    lines = text.split("\n")
    own = {c.line for c in comments if not lines[c.line - 1][:c.column - 1].strip()}
    trailing = {c.line: c.text for c in comments if c.line not in own}
    names = {s.name: s.states for s in checked.states}
    names.update({n.name: n.states for n in checked.nodes})
    cards = {k: len(v) for k, v in names.items()}
    replace: dict[int, list[str]] = {}
    for decl in tree.items:
        if not isinstance(decl, ast.NodeDecl):
            continue
        node, row_lines = fit.node(decl.name.name), checked.node(decl.name.name).row_lines
        for row in decl.rows:
            combos = [r for r, line in enumerate(row_lines) if line == row.span.line]
            if not combos:
                continue  # a row that supplies nothing (shadowed): left as written
            indent = lines[row.span.line - 1][: len(lines[row.span.line - 1]) -
                                               len(lines[row.span.line - 1].lstrip())]
            author = _author_comment(trailing.get(row.span.line))
            replace[row.span.line] = [
                f"{indent}{_key(node, r, cards, names)}: {', '.join(rounded(node.table[r], digits))}"
                f"  {_count_text(node, r)}{author if i == 0 else ''}" for i, r in enumerate(combos)]
    out = [new for i, line in enumerate(lines, start=1) for new in replace.get(i, [line])]
    result = "\n".join(out)
    try:
        check_source(result, file, kwargs)
    except ShireError as exc:  # a bug of ours, not the user's: say so plainly
        raise FitError(f"the fitted text does not check: {exc.diagnostics[0].message}") from None
    return result


def diff_text(intuition, fit: FitResult, digits: int = 4) -> str:
    """Each row's written and fitted distribution, with its sample count."""
    names = {s.name: s.states for s in intuition.checked.states}
    names.update({n.name: n.states for n in intuition.checked.nodes})
    cards = {k: len(v) for k, v in names.items()}
    out = []
    for node in fit.nodes:
        out.append(f"node {node.name} {{{', '.join(node.states)}}}:")
        for r in range(node.table.shape[0]):
            old = ", ".join(rounded(node.prior[r], digits))
            new = ", ".join(rounded(node.table[r], digits))
            out.append(f"  {_key(node, r, cards, names)}: {old} -> {new}  "
                       f"({_count_text(node, r).removeprefix(MARK).strip()})")
    return "\n".join(out)
