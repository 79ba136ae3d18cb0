"""Inspection: describe an intuition, trace one observation, diagnose a net, explain a trained
run against the intuition it trained with (``suggest``: where that intuition should split a
row).

Re-exports only. Names load on first use (PEP 562), so that ``shire check`` and ``shire
inspect`` reach ``describe`` and ``diagnose`` (numpy only) without importing torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from shire_dsl._lazy import lazy_exports

_WHERE = {
    "DISTRUSTED": ".provenance", "Provenance": ".provenance", "Scoring": ".provenance",
    "scoring_intuitions": ".provenance",
    "plot": ".render", "render_explanations": ".render", "render_suggestions": ".render",
    "ComboStats": ".report", "Explanation": ".report", "action_labels": ".report",
    "evidence_names": ".report", "explain_run": ".report",
    "RolloutResult": ".rollout", "rollout_intuition": ".rollout",
}
__all__ = [
    "DISTRUSTED",
    "ComboStats",
    "Explanation",
    "Provenance",
    "RolloutResult",
    "Scoring",
    "action_labels",
    "evidence_names",
    "explain_run",
    "plot",
    "render_explanations",
    "render_suggestions",
    "rollout_intuition",
    "scoring_intuitions",
]

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.explain.provenance import DISTRUSTED, Provenance, Scoring, scoring_intuitions
    from shire_dsl.explain.render import plot, render_explanations, render_suggestions
    from shire_dsl.explain.report import (
        ComboStats,
        Explanation,
        action_labels,
        evidence_names,
        explain_run,
    )
    from shire_dsl.explain.rollout import RolloutResult, rollout_intuition


__getattr__ = lazy_exports(__name__, _WHERE)
