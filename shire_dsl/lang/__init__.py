"""The .intuit language front end: grammar, parser, typed AST, checker, formatter."""

from shire_dsl.lang.check import check, check_file, check_source
from shire_dsl.lang.errors import Diagnostic, ShireError, Span
from shire_dsl.lang.format import format_source
from shire_dsl.lang.model import CheckedIntuition
from shire_dsl.lang.parser import parse

__all__ = [
    "CheckedIntuition",
    "Diagnostic",
    "ShireError",
    "Span",
    "check",
    "check_file",
    "check_source",
    "format_source",
    "parse",
]
