"""Tables I and II in the paper's layout, from ``runs.jsonl``, with spread over seeds.

Steps to solve of a seed that did not solve within its budget count as the budget: a lower
bound on what that seed would have needed, so medians and gains that include such seeds
are marked with ``≥``/``≤`` where that matters and the share of solved seeds is shown.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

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


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (scipy's trim_mean, 25 % each side)."""
    if not values:
        return math.nan
    from scipy import stats

    return float(stats.trim_mean(np.asarray(values, dtype=float), 0.25))


def _gain_of_medians(base, new, axis=-1):
    mb = np.median(base, axis=axis)
    return (mb - np.median(new, axis=axis)) / mb * 100.0


def bootstrap_gain(base: list[float], new: list[float], n_boot: int = 5000,
                   seed: int = 0) -> tuple[float, float]:
    """95 % interval of the gain of medians (vanilla -> SHIRE, in %).

    A stratified bootstrap (seeds resampled within each variant, ``paired=False``) with
    bias-corrected and accelerated (BCa) intervals, by ``scipy.stats.bootstrap``; where
    BCa is undefined (a degenerate resample distribution, as when every seed of a variant
    is censored at the same budget) the percentile interval of the same resamples.
    """
    if len(base) < 2 or len(new) < 2:
        return math.nan, math.nan
    import warnings

    from scipy import stats

    data = (np.asarray(base, dtype=float), np.asarray(new, dtype=float))
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap(data, _gain_of_medians, method=method, n_resamples=n_boot,
                                  paired=False, vectorized=True, rng=np.random.default_rng(seed))
        lo, hi = (float(v) for v in (res.confidence_interval.low, res.confidence_interval.high))
        if math.isfinite(lo) and math.isfinite(hi):
            return lo, hi
    return math.nan, math.nan


def probability_of_improvement(base: Sequence[float], new: Sequence[float]) -> float:
    """P(a SHIRE seed needs fewer steps than a vanilla seed), ties counting one half: the
    Mann-Whitney form of rliable's probability of improvement."""
    if not base or not new:
        return math.nan
    b = np.asarray(base, dtype=float)[:, None]
    n = np.asarray(new, dtype=float)[None, :]
    return float(((n < b) + 0.5 * (n == b)).mean())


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


def steps_values(records: list[dict[str, Any]]) -> list[float]:
    """Steps to solve per seed, an unsolved seed counting as its step budget."""
    return _values(records, "steps_to_solve")


def _stat_cell(values: list[float], censored: bool, solved: int) -> str:
    if not values:
        return "–"
    mark = "≥" if censored and solved <= len(values) // 2 else ""
    return f"{mark}{fmt_steps(median(values))} / {fmt_steps(iqm(values))}"


def _gain_cells(van: list[dict[str, Any]], sv, recs: list[dict[str, Any]]) -> tuple[str, str, str]:
    """One variant's steps cell, gain with its interval, and P(improvement) against vanilla."""
    ss = summarize(recs, "steps_to_solve")
    # A gain needs at least one solved seed on each side; between two all-censored
    # variants it would only compare budgets.
    comparable = bool(sv and ss and (sv.solved or ss.solved))
    vb, nb = steps_values(van), steps_values(recs)
    g = gain_pct(sv.median, ss.median) if comparable else math.nan
    lo, hi = bootstrap_gain(vb, nb) if comparable else (math.nan, math.nan)
    ci = f" [{_pct(lo)}, {_pct(hi)}]" if math.isfinite(lo) else ""
    p = probability_of_improvement(vb, nb) if comparable else math.nan
    return (_stat_cell(nb, bool(ss and ss.censored), ss.solved if ss else 0),
            f"{_pct(g)}{ci}", "–" if not math.isfinite(p) else f"{p:.2f}")


def table1(records: list[dict[str, Any]], rows: Sequence[Row]) -> str:
    """Markdown Table I: steps and minutes to solve, vanilla against each SHIRE variant."""
    head = (
        "| Environment | SSR/BBR | PPO steps median / IQM | SHIRE steps median / IQM | Gain (%) "
        "[95% CI] | P(improvement) | no-trust steps median / IQM | no-trust gain (%) [95% CI] | "
        "detached steps | PPO → SHIRE minutes | solved (van · shire · no-trust · det) "
        "| paper steps (PPO → SHIRE) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for row in rows:
        van = records_for(records, row, "vanilla")
        groups = {v: records_for(records, row, v)
                  for v in ("shire", "shire-notrust", "shire-detached")}
        if not any(groups.values()):  # vanilla alone compares with nothing
            continue
        sv = summarize(van, "steps_to_solve")
        ssr = next((r.get("solved_reward") for recs in (van, *groups.values()) for r in recs
                    if r.get("solved_reward")), None)
        cells = [_gain_cells(van, sv, groups[v]) for v in ("shire", "shire-notrust")]
        sd = summarize(groups["shire-detached"], "steps_to_solve")
        mv = summarize(van, "seconds_to_solve")
        ms = summarize(groups["shire"], "seconds_to_solve")
        minutes = (f"{mv.median / 60:.3g} → {ms.median / 60:.3g}" if mv and ms else "–")
        solved = " · ".join(f"{s.solved}/{s.n}" if s else "–" for s in (
            sv, *(summarize(groups[v], "steps_to_solve") for v in groups)))
        paper = (f"{fmt_steps(row.paper_vanilla_steps)} → {fmt_steps(row.paper_shire_steps)}"
                 if not row.control else "(control)")
        lines.append(
            f"| {row.label} | {ssr if ssr is not None else '–'} | "
            f"{_stat_cell(steps_values(van), bool(sv and sv.censored), sv.solved if sv else 0)} | "
            f"{cells[0][0]} | {cells[0][1]} | {cells[0][2]} | {cells[1][0]} | {cells[1][1]} | "
            f"{_cell(sd)} | {minutes} | {solved} | {paper} |"
        )
    note = (
        "\nSteps to solve over seeds: median / interquartile mean (IQM); a seed that did not "
        "solve counts as its step budget (`≥` marks a median that such seeds decide). Gain: "
        "of the medians, vanilla → variant; its 95 % interval is a stratified bootstrap "
        "(seeds resampled within each variant, 5000 resamples, BCa; scipy.stats.bootstrap). "
        "P(improvement): the probability that a seed of the variant needs fewer steps than a "
        "vanilla seed (ties count one half). `SHIRE` uses each intuition file's loss settings "
        "(trust on by default); `no-trust` is the same with a constant pull (`trust off`); "
        "`detached` adds the same loss value with its gradient cut, as the authors' released "
        "code does. Control rows run deliberately wrong intuitions (benchmarks/controls/). "
        "Minutes are wall-clock minutes to the confirmed solve, medians, on a shared 2-core "
        "machine.\n"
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
