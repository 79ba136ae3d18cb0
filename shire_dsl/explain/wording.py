"""Phrases that explain's analysis (the ``why`` of a suggestion) and its printing
(``render``) both write: defined here, below both, so that nothing that computes imports
from what prints."""

from __future__ import annotations


def share_of(share: float, n: int) -> str:
    """A share of ``n`` trials as a count: ``share_of(0.9, 200)`` is ``"180 of 200"``."""
    return f"{round(share * n)} of {n}"
