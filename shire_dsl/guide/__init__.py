"""Training-time guidance: the intuition loss, trust, and the interface PPO and SB3 call.

Re-exports only. Names load on first use (PEP 562), so that importing the light protocol
(``shire_dsl.guide.auxiliary``) from ``shire_dsl.ppo`` does not import the compiler.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from shire_dsl._lazy import lazy_exports

_WHERE = {
    "IntuitionLoss": ".intuition",
    "compile_source": ".intuition",
    "load": ".intuition",
    "spec_of": ".intuition",
    "LossSpec": ".loss",
    "ObservationError": "shire_dsl.compiler.runtime",
    "IntuitionTrust": ".trust",
    "AuxiliaryLoss": ".auxiliary",
    "CoefSchedule": ".auxiliary",
    "CategoricalOutput": ".policy_output",
    "GaussianOutput": ".policy_output",
    "PolicyOutput": ".policy_output",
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


__getattr__ = lazy_exports(__name__, _WHERE)
