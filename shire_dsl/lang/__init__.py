"""The .intuit language front end: grammar, parser, typed AST, checker, formatter."""

from shire_dsl.lang.check import check, check_file, check_source
from shire_dsl.lang.errors import Diagnostic, ShireError, Span
from shire_dsl.lang.format import format_source
from shire_dsl.lang.guidance import format_guide, parse_guide_text
from shire_dsl.lang.model import GUIDE_KINDS, CheckedIntuition, GuidePart, GuideSetting, GuideSpec
from shire_dsl.lang.parser import parse

__all__ = [
    "GUIDE_KINDS",
    "CheckedIntuition",
    "Diagnostic",
    "GuidePart",
    "GuideSetting",
    "GuideSpec",
    "ShireError",
    "Span",
    "check",
    "check_file",
    "check_source",
    "format_guide",
    "format_source",
    "parse",
    "parse_guide_text",
]
