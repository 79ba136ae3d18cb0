"""The words an editor highlights, read from the language's own definitions.

Keywords are the quoted literals of ``lang/grammar.lark`` (``"state"``, ``"threshold"``,
the loss, schedule and trust kinds ...) and the guide clause's words (``lang/model.py``
``GUIDE_KINDS``), functions and constants are those of
``lang/functions.py``; the Pygments lexer uses these sets, and a test holds the TextMate
grammar of ``editors/vscode`` to them.
"""

from __future__ import annotations

import functools
import re
from importlib import resources

# Keywords that start a declaration, and what the name after them is.
DECLARATIONS = ("intuition", "observe", "let", "state", "node")
# Words of the grammar that are not keywords in the usual sense.
OBS = "obs"  # the raw observation


@functools.cache
def keywords() -> frozenset[str]:
    """Every word the grammar spells out (``obs`` aside), and the guide clause's words."""
    text = resources.files("shire_dsl.lang").joinpath("grammar.lark").read_text(encoding="utf-8")
    code = "\n".join(line.split("//", 1)[0] for line in text.splitlines())  # comments out
    return (frozenset(re.findall(r'"([A-Za-z_]+)"', code)) - {OBS}) | guide_words()


@functools.cache
def guide_words() -> frozenset[str]:
    """The guide clause's mechanisms and settings: names to the grammar, words to a reader
    (``floor`` is a function too: followed by ``(`` it is highlighted as one)."""
    from shire_dsl.lang.model import GUIDE_KINDS

    return frozenset(GUIDE_KINDS) | {s.name for settings in GUIDE_KINDS.values() for s in settings}


@functools.cache
def builtins() -> tuple[frozenset[str], frozenset[str]]:
    """The built-in functions and constants of expressions."""
    from shire_dsl.lang.functions import CONSTANTS, FUNCTIONS

    return frozenset(FUNCTIONS), frozenset(CONSTANTS)
