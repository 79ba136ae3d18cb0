"""What a run's guide did, read from the run's own files: the guide's text and settings
(config.toml, result.json), a line of numbers per mechanism and the entropy trace
(metrics.csv), the greedy-evaluation curve (result.json), per evidence row how often the
student overruled the intuition (guide.csv, written by the logit prior), and, under
``trust returns``, what the file-level gate decided and why (result.json's probe).

Early, middle and late are the first, the central and the last :data:`PHASE_SHARE` of the
run's updates.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from shire_dsl.io import runlog
from shire_dsl.io.rundir import GUIDE_FILE

PHASE_SHARE = 0.2
# guide.csv's per-row columns, as guide/prior.py names them: "prior_overruled[<row>]"
OVERRULED, SAMPLES = "prior_overruled", "prior_visits"


@dataclass(frozen=True)
class Phases:
    """A trace's mean over the first, the central and the last PHASE_SHARE of the updates
    (None where no update of the phase logged a value)."""

    early: float | None
    middle: float | None
    late: float | None
    first: float | None = None  # the first and the last value logged
    last: float | None = None


@dataclass(frozen=True)
class RowOverrule:
    """How often the student's greedy action was not the row's own, on its training samples
    in the row (membership-weighted for soft evidence), early and late."""

    e: int
    early: float | None
    late: float | None
    early_samples: float
    late_samples: float
    dropped: bool = False  # made uniform before training by the prior's row-ablation probe


@dataclass
class GuideSummary:
    text: str  # the guide's canonical text
    updates: int
    mechanisms: list[dict[str, Any]]  # per mechanism: kind, settings, what it logged
    entropy: Phases
    greedy: dict[str, Any] | None  # the greedy check's curve and solve, None if it never ran
    rows: list[RowOverrule] = field(default_factory=list)  # per evidence row (the prior's)

    def as_dict(self, states: list[list[str]] | None = None) -> dict[str, Any]:
        """As JSON; ``states``: each evidence row's states, named in its per-row entry."""
        rows = [{**({"states": states[r.e]} if states else {}), **asdict(r)} for r in self.rows]
        return {"text": self.text, "updates": self.updates, "phase_share": PHASE_SHARE,
                "mechanisms": self.mechanisms, "entropy": asdict(self.entropy),
                "greedy": self.greedy, "rows": rows}


def _number(text: str | None) -> float | None:
    try:
        v = float(text) if text not in (None, "") else None
    except ValueError:
        return None
    return v if v is not None and math.isfinite(v) else None


def _slices(n: int) -> tuple[slice, slice, slice]:
    k = max(1, round(n * PHASE_SHARE))
    mid = max(0, (n - k) // 2)
    return slice(0, k), slice(mid, mid + k), slice(max(0, n - k), n)


def phases(values: list[float | None]) -> Phases:
    """The early/middle/late means of a per-update trace (see :data:`PHASE_SHARE`)."""
    def mean(vs: list[float | None]) -> float | None:
        vs = [v for v in vs if v is not None]
        return sum(vs) / len(vs) if vs else None

    seen = [v for v in values if v is not None]
    early, middle, late = (mean(values[s]) for s in _slices(len(values)))
    return Phases(early, middle, late, seen[0] if seen else None, seen[-1] if seen else None)


def _read_csv(run_dir: str | Path, name: str) -> list[dict[str, str]]:
    text = runlog.read_log(run_dir, name)
    return [] if text is None else list(csv.DictReader(io.StringIO(text)))


def _column(rows: list[dict[str, str]], name: str) -> list[float | None]:
    return [_number(r.get(name)) for r in rows]


def _mechanism(kind: str, settings: dict[str, Any], metrics: list[dict[str, str]],
               config: Any) -> dict[str, Any]:
    """One mechanism's entry: its kind and settings, and the traces it logged."""
    out: dict[str, Any] = {"kind": kind, "settings": settings}
    if kind == "prior":
        out["overruled"] = asdict(phases(_column(metrics, "prior_overruled")))
    elif kind == "rollin":
        out["rollin_share"] = asdict(phases(_column(metrics, "rollin_share")))
    elif kind == "shaping":
        lam = _column(metrics, "shaping_lambda")
        out["lambda"] = asdict(phases(lam))
        steps = _column(metrics, "steps")
        out["lambda_one_at"] = next((int(s) for s, v in zip(steps, lam, strict=True)
                                     if v is not None and v >= 1.0 and s is not None), None)
    elif kind == "hinge":
        out["coef"] = asdict(phases(_column(metrics, "intuition_coef")))
        out["agreement"] = asdict(phases(_column(metrics, "agreement")))
        out["trust"] = getattr(config, "intuition_trust", None)
    return out


def _greedy(result: dict[str, Any], metrics: list[dict[str, str]]) -> dict[str, Any] | None:
    history = result.get("greedy_history")
    if history is None:  # a run still training: the curve from metrics.csv
        history = [[int(s), m, None] for s, m in zip(_column(metrics, "steps"),
                                                      _column(metrics, "greedy_return"),
                                                      strict=True) if m is not None]
    if not history:
        return None
    best = max(history, key=lambda h: h[1])
    return {"checks": len(history), "interval": result.get("greedy_interval"),
            "episodes": result.get("greedy_episodes"),
            "eval_steps": result.get("greedy_eval_steps"),
            "curve": asdict(phases([h[1] for h in history])),
            "best_check": {"steps": best[0], "mean": best[1]},
            "best_confirmed": result.get("greedy_best"),
            "steps_to_solve": result.get("greedy_steps_to_solve"),
            "held": result.get("greedy_held")}


def _pooled(shares: list[float | None], samples: list[float | None]
            ) -> tuple[float | None, float]:
    """Per-update shares pooled by their samples, and the samples in all."""
    pairs = [(s, n or 0.0) for s, n in zip(shares, samples, strict=True) if s is not None]
    n = sum(n for _, n in pairs)
    return (sum(s * k for s, k in pairs) / n if n > 0 else None,
            sum(k or 0.0 for k in samples))


def row_overrules(run_dir: str | Path, labels: list[str], dropped: tuple[str, ...] = ()
                  ) -> list[RowOverrule]:
    """Per evidence row (``labels``, the intuition's ``evidence_label`` order), the share of
    the student's samples in it whose greedy action was not the row's own, over the first
    and the last PHASE_SHARE of the updates; [] where guide.csv has no such columns, or
    columns of other rows (another intuition's). ``dropped``: the rows' labels the prior
    made uniform (result.json), marked so."""
    rows = _read_csv(run_dir, GUIDE_FILE)
    if not rows or any(f"{OVERRULED}[{lab}]" not in rows[0] for lab in labels):
        return []
    early, _, late = _slices(len(rows))
    out = []
    for e, lab in enumerate(labels):
        share, samples = _column(rows, f"{OVERRULED}[{lab}]"), _column(rows, f"{SAMPLES}[{lab}]")
        (e_share, e_n), (l_share, l_n) = (_pooled(share[part], samples[part])
                                          for part in (early, late))
        out.append(RowOverrule(e, e_share, l_share, e_n, l_n, lab in dropped))
    return out


def guide_summary(run_dir: str | Path, config: Any, labels: list[str] | None
                  ) -> GuideSummary | None:
    """What the run's guide did (see the module docstring); None for a vanilla run.
    ``labels``: the evidence rows of the intuition the run is scored against where that is
    its own (the per-row overrules are read only then), else None."""
    from shire_dsl.guide.mechanisms import DEFAULT_GUIDE, resolve_parts

    if not getattr(config, "intuition", None):
        return None
    result = runlog.read_json(Path(run_dir) / runlog.RESULT_FILE) or {}
    # what ran: result.json's, else the config's; runs from before ``guide`` pulled (hinge)
    text = result.get("guide") or getattr(config, "guide", None) or DEFAULT_GUIDE
    metrics = _read_csv(run_dir, runlog.METRICS_FILE)
    reports = result.get("guide_report")
    if reports:  # the mechanisms as the run reported them, settings and what they measured
        parts = [(r["kind"], {k: v for k, v in r.items() if k != "kind"}) for r in reports]
    else:  # a run still training: its config's text
        parts = [(kind, dict(settings)) for kind, settings in resolve_parts(text)]
    mechanisms = [_mechanism(kind, settings, metrics, config) for kind, settings in parts]
    dropped = tuple(lab for kind, settings in parts if kind == "prior"
                    for lab in settings.get("rows_dropped") or ())
    rows = row_overrules(run_dir, labels, dropped) if labels is not None else []
    return GuideSummary(text, len(metrics), mechanisms, phases(_column(metrics, "entropy")),
                        _greedy(result, metrics), rows)


def gate_decision(measured: dict[str, Any]) -> dict[str, Any]:
    """What ``trust returns`` decided for the whole file (result.json's ``intuition_trust``):
    ``guided`` (bool), ``withdrawn`` (steps, or None), ``reason``, and the halvings."""
    w = measured.get("withdrawn")
    never = bool(w) and int(w.get("steps") or 0) == 0
    return {"kind": "returns", "guided": not never,
            "withdrawn": None if not w or never else int(w["steps"]),
            "reason": None if not w else w.get("reason"),
            "halvings": len(measured.get("halvings") or [])}


__all__ = ["GuideSummary", "Phases", "RowOverrule", "gate_decision", "guide_summary", "phases",
           "row_overrules"]
