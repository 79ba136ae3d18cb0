"""The CLI's error for bad flags and arguments, in a module of its own so that the command
modules and ``vocab`` raise it without importing the parser (``cli/__init__``) that imports
them."""

from __future__ import annotations


class UsageError(Exception):
    """Bad flags or arguments: exit status 2."""
