"""Terminal colours for ``shire inspect``: ``.intuit``-like text with the Intuit lexer, the
generated kernel with Pygments' Python lexer. Only where stdout is a terminal, ``NO_COLOR``
is unset and Pygments is installed; otherwise the text comes back as it was."""

from __future__ import annotations

import os
from typing import TextIO


def wants_colour(stream: TextIO) -> bool:
    """True when ``stream`` is a terminal and the user has not asked for no colour."""
    if os.environ.get("NO_COLOR") or os.environ.get("TERM") == "dumb":
        return False
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def highlight(text: str, language: str = "intuit") -> str:
    """``text`` with ANSI colours (``language``: "intuit" or "python"), or unchanged if
    Pygments is not installed."""
    try:
        from pygments import format as render
        from pygments.formatters import TerminalFormatter
        from pygments.lexers import PythonLexer
        from pygments.token import Error, Text, Whitespace
    except ModuleNotFoundError:
        return text
    from shire_dsl.lsp.lexer import IntuitLexer

    lexer = PythonLexer() if language == "python" else IntuitLexer()
    # inspect's tables mix .intuit with other marks ('->', '|'): show those plainly, not as errors.
    tokens = ((Text if kind is Error or kind in Whitespace else kind, value)
              for kind, value in lexer.get_tokens(text))
    out = render(tokens, TerminalFormatter())
    return out if text.endswith("\n") else out.removesuffix("\n")
