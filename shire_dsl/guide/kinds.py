"""The trust kinds: which object a run's trust is, and how its settings are resolved.

The kinds themselves live beside each other and do not know of this list: the per-row
verdict (``advantage``, ``gated``: guide/trust.py), the per-sample one (``critic``:
guide/critic.py) and the intuition judged by its return (``returns``: guide/returns.py).
"""

from __future__ import annotations

from typing import Any

from shire_dsl.guide.critic import CriticTrust
from shire_dsl.guide.returns import ReturnsTrust
from shire_dsl.guide.trust import IntuitionTrust, TrustSettings
from shire_dsl.lang.model import TRUST_KINDS

# off: a constant pull. advantage: the per-row verdict (guide/trust.py). gated: the same, but a
# row leaves its prior only as far as its evidence has been significant (``gate``, latched).
# critic: a per-sample verdict, the per-row one refined by a learned head (guide/critic.py).
# returns: the intuition judged as a policy by its return (guide/returns.py).
# The list itself is the language's (lang/model.py).
# What a loss clause without a trust option gets, chosen on CartPole's tuning seeds (right,
# partly wrong and all wrong files; benchmarks/results/returns_tuning/TUNING.md).
DEFAULT_KIND = "returns"


def make_trust(intuition: Any, settings: TrustSettings) -> IntuitionTrust | ReturnsTrust:
    """The run's trust object for ``settings.kind`` (every kind has IntuitionTrust's interface)."""
    if settings.kind == "critic":
        return CriticTrust(intuition, settings)
    if settings.kind == "returns":
        return ReturnsTrust(intuition, settings)
    return IntuitionTrust(intuition, settings)


def resolve_settings(kind: str | None, prior: float | None, rate: float | None,
                     file_kind: str | None = None, file_prior: float | None = None,
                     file_rate: float | None = None, memory: float | None = None,
                     ablate: bool | None = None, patience: float | None = None,
                     competence: float | None = None) -> TrustSettings | None:
    """The run's trust: explicit values first, then the .intuit file's, then the defaults
    (DEFAULT_KIND). None when the resolved kind is ``off``."""
    kind = kind or file_kind or DEFAULT_KIND
    if kind not in TRUST_KINDS:
        raise ValueError(f"unknown trust {kind!r}; expected one of {', '.join(TRUST_KINDS)}")
    if kind == "off":
        return None
    base = TrustSettings()

    def first(*values: float | None) -> float:
        return float(next(v for v in values if v is not None))

    return TrustSettings(kind=kind, prior=first(prior, file_prior, base.prior),
                         rate=first(rate, file_rate, base.rate),
                         memory=first(memory, base.memory),
                         ablate=base.ablate if ablate is None else bool(ablate),
                         patience=base.patience if patience is None else (patience or None),
                         competence=(base.competence if competence is None
                                     else (competence or None)))


__all__ = ["DEFAULT_KIND", "make_trust", "resolve_settings"]
