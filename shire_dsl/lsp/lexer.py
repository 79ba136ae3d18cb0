"""A Pygments lexer for ``.intuit`` files, registered as the ``intuit`` lexer through the
``pygments.lexers`` entry point (so ``pygmentize -l intuit``, Sphinx and MkDocs find it).

Anything the language has no token for (``@``, ``;``, a stray quote) is an ``Error`` token,
as in Pygments' own lexers; the shipped intuitions lex without one (tests/lsp).
"""

from __future__ import annotations

from typing import ClassVar

from pygments.lexer import RegexLexer, bygroups, words
from pygments.token import Comment, Error, Keyword, Name, Number, Operator, Punctuation, String, Whitespace

from shire_dsl.lsp import words as vocabulary

__all__ = ["IntuitLexer"]

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_KEYWORDS = sorted(vocabulary.keywords() - set(vocabulary.DECLARATIONS))
_FUNCTIONS, _CONSTANTS = (sorted(s) for s in vocabulary.builtins())


class IntuitLexer(RegexLexer):
    """Intuition Net files of shire-dsl."""

    name = "Intuit"
    aliases: ClassVar[list[str]] = ["intuit", "shire"]
    filenames: ClassVar[list[str]] = ["*.intuit"]
    mimetypes: ClassVar[list[str]] = ["text/x-intuit"]

    tokens: ClassVar[dict] = {
        "root": [
            (r"[ \t\f\r\n]+", Whitespace),
            (r"#[^\n]*", Comment.Single),
            (r'"([^"\\\n]|\\.)*"', String.Double),
            # declarations: the keyword, then the name it declares
            (rf"(intuition|state|node)(\s+)({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Class)),
            (rf"(let)(\s+)({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Variable)),
            (r"observe\b", Keyword.Declaration),
            # a call before the keywords: `floor(x)` is the function, `floor 0.1` a guide setting
            (words(_FUNCTIONS, suffix=r"\b(?=\s*\()"), Name.Builtin),
            (words(_KEYWORDS, suffix=r"\b"), Keyword),
            (r"obs\b", Name.Builtin.Pseudo),
            (words(_CONSTANTS, suffix=r"\b"), Name.Constant),
            (_NAME, Name),
            (r"([0-9]+\.[0-9]*|\.[0-9]+|[0-9]+[eE][+-]?[0-9]+)([eE][+-]?[0-9]+)?", Number.Float),
            (r"[0-9]+", Number.Integer),
            (r"<=|>=|==|!=|[<>=+\-*/]", Operator),
            (r"[{}()\[\],:]", Punctuation),
            (r".", Error),
        ],
    }
