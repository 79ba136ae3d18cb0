"""The compiler: a checked intuition lowered to IR, its exact table and a vectorized torch kernel.

The training-time object built on it, :class:`shire_dsl.guide.IntuitionLoss`, lives in
:mod:`shire_dsl.guide`; this package knows nothing of losses or training.

Re-exports only. Names load on first use (PEP 562): ``ir`` and ``infer`` are numpy only, and
``shire check`` and ``shire inspect`` read the table through them without importing torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from shire_dsl._lazy import lazy_exports

_WHERE = {
    "CompiledIntuition": ".build",
    "compile_checked": ".build",
    "ObservationError": ".runtime",
}

__all__ = ["CompiledIntuition", "ObservationError", "compile_checked"]

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.compiler.build import CompiledIntuition, compile_checked
    from shire_dsl.compiler.runtime import ObservationError


__getattr__ = lazy_exports(__name__, _WHERE)
