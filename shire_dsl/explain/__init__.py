"""Inspection: describe an intuition, trace one observation, diagnose a net, explain a trained
run against the intuition it trained with (``suggest``: where that intuition should split a
row). Re-exports only."""

from shire_dsl.explain.provenance import DISTRUSTED, Provenance, Scoring, scoring_intuitions
from shire_dsl.explain.render import plot, render_explanations, render_suggestions
from shire_dsl.explain.report import ComboStats, Explanation, action_labels, evidence_names, explain_run
from shire_dsl.explain.rollout import RolloutResult, rollout_intuition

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
