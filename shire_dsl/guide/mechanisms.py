"""The list of guidance mechanisms, and a run's :class:`~shire_dsl.guide.mechanism.Guide`
built from the guide's text (``prior beta 1 floor 0.1 + rollin share 0.3``).

Adding a mechanism: one module with a :class:`~shire_dsl.guide.mechanism.Mechanism`
subclass, and its line in :func:`mechanism_classes` (its settings and defaults are the language's
``GUIDE_KINDS``, so that a file, ``--set guide=...`` and this agree).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from shire_dsl.guide.mechanism import Guide, Mechanism


class HingePull(Mechanism):
    """The intuition loss (the ``loss`` clause's hinge or cross-entropy), λ and trust as
    before: a per-rollout :class:`~shire_dsl.guide.step.IntuitionStep`."""

    kind = "hinge"

    def __init__(self, intuition: Any, settings: dict[str, float], step: Any = None):
        super().__init__(intuition, settings)
        self._step = step

    @property
    def loss_step(self) -> Any | None:
        return self._step


def mechanism_classes() -> dict[str, type[Mechanism]]:
    """Each mechanism kind of the language's ``GUIDE_KINDS`` (but ``off``) and its class."""
    from shire_dsl.guide.prior import LogitPrior
    from shire_dsl.guide.rollin import RollIn
    from shire_dsl.guide.shaping import Shaping

    return {"hinge": HingePull, "prior": LogitPrior, "rollin": RollIn, "shaping": Shaping}


# What a run guides with when neither --set guide=... nor the file's guide clause says.
DEFAULT_GUIDE = "hinge"


def guide_text(config_guide: str | None, intuition: Any) -> str:
    """The run's guide: the config's (``--set guide=...``), else the file's guide clause,
    else :data:`DEFAULT_GUIDE`; in canonical text."""
    from shire_dsl.lang.guidance import format_guide, parse_guide_text

    if config_guide is not None:
        return format_guide(parse_guide_text(config_guide, "guide"))
    spec = getattr(getattr(intuition, "checked", None), "guide", None)
    return format_guide(spec) if spec is not None else DEFAULT_GUIDE


def resolve_parts(text: str) -> list[tuple[str, dict[str, float]]]:
    """The guide's text as (kind, settings with defaults filled) pairs; ``[]`` for ``off``.
    Raises ValueError naming the text for bad input (the language's own checker)."""
    from shire_dsl.lang.guidance import parse_guide_text

    spec = parse_guide_text(text)
    return [(p.kind, dict(p.settings)) for p in spec.parts if p.kind != "off"]


def build_guide(parts: Sequence[tuple[str, dict[str, float]]], intuition: Any,
                loss_step: Any = None) -> Guide | None:
    """The run's guide: one mechanism per part (the hinge's holds ``loss_step``); None
    when there are none."""
    classes = mechanism_classes()
    mechanisms: list[Mechanism] = []
    for kind, settings in parts:
        cls = classes[kind]
        mechanisms.append(HingePull(intuition, settings, loss_step) if cls is HingePull
                          else cls(intuition, settings))
    return Guide(mechanisms) if mechanisms else None


def policy_bias(text: str | None, intuition: Any, state: dict[str, Any] | None = None):
    """The logit bias a saved run's policy acts with (its guide's mechanisms that bias the
    logits, as at training, with their checkpointed ``state``), or None: what a loaded policy
    needs to act as it was trained (``shire eval``, export, explain)."""
    if text is None or intuition is None:
        return None
    guide = build_guide([p for p in resolve_parts(text) if p[0] != "hinge"], intuition)
    if guide is not None and state:
        guide.load_state_dict(state)
    return guide.logit_bias if guide is not None and guide.biases else None


__all__ = ["DEFAULT_GUIDE", "HingePull", "build_guide", "guide_text", "mechanism_classes",
           "policy_bias", "resolve_parts"]
