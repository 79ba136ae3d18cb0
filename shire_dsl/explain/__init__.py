"""Inspection: describe an intuition, trace one observation, diagnose a net, and explain a
trained run against the intuition it trained with. Re-exports only."""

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
