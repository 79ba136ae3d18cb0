"""Training-time guidance: the intuition loss, trust, and the interface PPO and SB3 call.

Re-exports only. Names load on first use (PEP 562), so that importing the light protocol
(``shire_dsl.guide.auxiliary``) from ``shire_dsl.ppo`` does not import the compiler.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_WHERE = {
    "IntuitionLoss": "shire_dsl.guide.intuition",
    "compile_source": "shire_dsl.guide.intuition",
    "load": "shire_dsl.guide.intuition",
    "spec_of": "shire_dsl.guide.intuition",
    "LossSpec": "shire_dsl.guide.loss",
    "ObservationError": "shire_dsl.compiler.runtime",
    "IntuitionTrust": "shire_dsl.guide.trust",
    "AuxiliaryLoss": "shire_dsl.guide.auxiliary",
    "CoefSchedule": "shire_dsl.guide.auxiliary",
    "CategoricalOutput": "shire_dsl.guide.policy_output",
    "GaussianOutput": "shire_dsl.guide.policy_output",
    "PolicyOutput": "shire_dsl.guide.policy_output",
}

__all__ = [
    "AuxiliaryLoss",
    "CategoricalOutput",
    "CoefSchedule",
    "GaussianOutput",
    "IntuitionLoss",
    "IntuitionTrust",
    "LossSpec",
    "ObservationError",
    "PolicyOutput",
    "compile_source",
    "load",
    "spec_of",
]

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.compiler.runtime import ObservationError
    from shire_dsl.guide.auxiliary import AuxiliaryLoss, CoefSchedule
    from shire_dsl.guide.intuition import IntuitionLoss, compile_source, load, spec_of
    from shire_dsl.guide.loss import LossSpec
    from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput, PolicyOutput
    from shire_dsl.guide.trust import IntuitionTrust


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'shire_dsl.guide' has no attribute {name!r}")
    return getattr(importlib.import_module(where), name)
