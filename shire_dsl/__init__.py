"""shire-dsl: human intuition as text, compiled to a vectorized torch kernel for RL training."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.guide import IntuitionLoss


def load(path: Any, env_kwargs: dict[str, Any] | None = None) -> IntuitionLoss:
    """Parse, check and compile an ``.intuit`` file into its loss (cached by path and content),
    checked against the env ``gymnasium.make(env_id, **env_kwargs)`` makes."""
    from shire_dsl.guide import load as _load

    return _load(path, env_kwargs=env_kwargs)


__all__ = ["__version__", "load"]
