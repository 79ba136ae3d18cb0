"""shire-dsl: human intuition as text, compiled to a vectorized torch kernel for RL training."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.guide import IntuitionLoss


def load(path: Any) -> IntuitionLoss:
    """Parse, check and compile an ``.intuit`` file into its loss (cached by path and content)."""
    from shire_dsl.guide import load as _load

    return _load(path)


__all__ = ["__version__", "load"]
