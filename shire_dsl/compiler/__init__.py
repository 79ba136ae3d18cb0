"""The compiler: a checked intuition lowered to IR, its exact table and a vectorized torch kernel.

The training-time object built on it, :class:`shire_dsl.guide.IntuitionLoss`, lives in
:mod:`shire_dsl.guide`; this package knows nothing of losses or training.
"""

from shire_dsl.compiler.build import CompiledIntuition, compile_checked
from shire_dsl.compiler.runtime import ObservationError

__all__ = ["CompiledIntuition", "ObservationError", "compile_checked"]
