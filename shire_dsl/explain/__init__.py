"""Inspection: describe an intuition, trace one observation, diagnose a net, and explain a
trained run against the intuition it trained with.

Re-exports only. Names load on first use (PEP 562), so that ``shire check`` and ``shire
inspect`` reach ``describe`` and ``diagnose`` (numpy only) without importing torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = [
    "ComboStats",
    "Explanation",
    "RolloutResult",
    "action_labels",
    "evidence_names",
    "explain_run",
    "final_trust",
    "plot",
    "render",
    "rollout_intuition",
    "scoring_intuitions",
]
_WHERE = dict.fromkeys(__all__, "shire_dsl.explain.report")  # every name is the report's

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.explain.report import (
        ComboStats,
        Explanation,
        RolloutResult,
        action_labels,
        evidence_names,
        explain_run,
        final_trust,
        plot,
        render,
        rollout_intuition,
        scoring_intuitions,
    )


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'shire_dsl.explain' has no attribute {name!r}")
    return getattr(importlib.import_module(where), name)
