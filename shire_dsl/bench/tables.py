"""Tables I and II in the paper's layout, from ``runs.jsonl``, with spread over seeds.

Steps to solve of a seed that did not solve within its budget count as the budget: a lower
bound on what that seed would have needed, so medians and gains that include such seeds
are marked with ``≥``/``≤`` where that matters and the share of solved seeds is shown.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shire_dsl.bench.grid import Row


@dataclass(frozen=True)
class Summary:
    n: int
    solved: int
    median: float
    q1: float
    q3: float
    censored: bool  # some seeds did not solve; their values are the budget


def _quantile(values: Sequence[float], q: float) -> float:
    xs = sorted(values)
    if not xs:
        return math.nan
    pos = (len(xs) - 1) * q
    lo, hi = math.floor(pos), math.ceil(pos)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def median(values: Sequence[float]) -> float:
    return _quantile(values, 0.5)


def summarize(records: list[dict[str, Any]], field: str) -> Summary | None:
    if not records:
        return None
    values = _values(records, field)
    solved = sum(1 for r in records if r["solved"])
    return Summary(len(values), solved, median(values), _quantile(values, 0.25),
                   _quantile(values, 0.75), solved < len(values))


def gain_pct(base: float, new: float) -> float:
    return (base - new) / base * 100.0 if base and math.isfinite(base) else math.nan


def bootstrap_gain(base: list[float], new: list[float], n_boot: int = 2000,
                   seed: int = 0) -> tuple[float, float]:
    """95 % percentile interval of the gain of medians, resampling seeds in each variant."""
    if len(base) < 2 or len(new) < 2:
        return math.nan, math.nan
    rng = random.Random(seed)
    gains = []
    for _ in range(n_boot):
        b = median([rng.choice(base) for _ in base])
        s = median([rng.choice(new) for _ in new])
        gains.append(gain_pct(b, s))
    return _quantile(gains, 0.025), _quantile(gains, 0.975)


def _values(records: list[dict[str, Any]], field: str) -> list[float]:
    """Per-seed values; an unsolved seed gives its budget (steps) or the time it ran."""
    out = []
    for r in records:
        if r["solved"] and r.get(field) is not None:
            out.append(float(r[field]))
        elif field == "steps_to_solve":
            out.append(float(r.get("total_steps") or r["steps"]))
        else:
            out.append(float(r.get("wall_s") or math.nan))
    return out


def fmt_steps(v: float) -> str:
    if not math.isfinite(v):
        return "–"
    if v >= 1e6:
        return f"{v / 1e6:.3g}M"
    if v >= 1e4:
        return f"{v / 1e3:.3g}k"
    return f"{v:.0f}"


def _cell(s: Summary | None, scale: float = 1.0, steps: bool = True) -> str:
    if s is None:
        return "–"
    f = (lambda v: fmt_steps(v)) if steps else (lambda v: f"{v * scale:.3g}")
    mark = "≥" if s.censored and s.solved <= s.n // 2 else ""
    return f"{mark}{f(s.median)} [{f(s.q1)}–{f(s.q3)}]"


def _pct(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{v:+.1f}"


def records_for(records: list[dict[str, Any]], row: Row, variant: str) -> list[dict[str, Any]]:
    out = []
    for r in records:
        if r["env_id"] != row.env_id or r["variant"] != variant:
            continue
        if variant != "vanilla" and Path(str(r.get("intuition") or "")).name != row.intuition:
            continue
        out.append(r)
    return sorted(out, key=lambda r: r["seed"])


def table1(records: list[dict[str, Any]], rows: Sequence[Row]) -> str:
    """Markdown Table I: steps and minutes to solve, vanilla against SHIRE, with spread."""
    head = (
        "| Environment | SSR/BBR | PPO steps to solve | PPO minutes | SHIRE steps to solve | "
        "Gain (%) [95% CI] | SHIRE minutes | Gain (%) | detached steps | solved (van / shire / det) "
        "| paper steps (PPO → SHIRE) | paper minutes (PPO → SHIRE) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for row in rows:
        van = records_for(records, row, "vanilla")
        shi = records_for(records, row, "shire")
        det = records_for(records, row, "shire-detached")
        if not (van or shi or det):
            continue
        sv, ss, sd = (summarize(x, "steps_to_solve") for x in (van, shi, det))
        mv, ms = summarize(van, "seconds_to_solve"), summarize(shi, "seconds_to_solve")
        ssr = next((r.get("solved_reward") for r in van + shi + det if r.get("solved_reward")), None)
        # A gain needs at least one solved seed on each side; between two all-censored
        # variants it would only compare budgets.
        comparable = bool(sv and ss and sv.solved and ss.solved)
        g = gain_pct(sv.median, ss.median) if comparable else math.nan
        lo, hi = (bootstrap_gain(_values(van, "steps_to_solve"), _values(shi, "steps_to_solve"))
                  if comparable else (math.nan, math.nan))
        gm = gain_pct(mv.median, ms.median) if comparable and mv and ms else math.nan
        ci = f" [{_pct(lo)}, {_pct(hi)}]" if math.isfinite(lo) else ""
        solved = " · ".join(f"{s.solved}/{s.n}" if s else "–" for s in (sv, ss, sd))
        lines.append(
            f"| {row.label} | {ssr if ssr is not None else '–'} | {_cell(sv)} | "
            f"{_cell(mv, 1 / 60, steps=False)} | {_cell(ss)} | {_pct(g)}{ci} | "
            f"{_cell(ms, 1 / 60, steps=False)} | {_pct(gm)} | {_cell(sd)} | {solved} | "
            f"{fmt_steps(row.paper_vanilla_steps)} → {fmt_steps(row.paper_shire_steps)} | "
            f"{row.paper_vanilla_minutes:g} → {row.paper_shire_minutes:g} |"
        )
    note = (
        "\nMedian [interquartile range] over seeds; minutes are wall-clock minutes to the "
        "confirmed solve on this machine. A seed that did not solve counts as its step budget "
        "(`≥` marks a median that such seeds decide). The gain's 95 % interval is a bootstrap "
        "over seeds (2000 resamples). `detached` adds the same loss value with its gradient cut, "
        "as the authors' released code does.\n"
    )
    return head + "\n".join(lines) + "\n" + note


def table2(overhead: dict[str, float], rows: Sequence[Row]) -> str:
    """Markdown Table II: overhead per sample of each intuition, ours beside the paper's."""
    head = ("| Environment | Intuition net size | ours (µs/sample, batch 2048) | paper (µs/sample) "
            "| ratio |\n|---|---|---|---|---|\n")
    lines = []
    for row in rows:
        ours = overhead.get(row.intuition)
        if ours is None:
            ours = overhead.get(row.intuition.removesuffix(".intuit"))
        cell = f"{ours:.3f}" if ours is not None else "–"
        ratio = f"{row.paper_overhead_us / ours:,.0f}×" if ours else "–"
        lines.append(f"| {row.label} | {row.net_size} | {cell} | {row.paper_overhead_us:g} | {ratio} |")
    return head + "\n".join(lines) + "\n"
