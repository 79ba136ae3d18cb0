"""Tables I and II in the paper's layout, from ``runs.jsonl``, with spread over seeds.

Steps to solve of a seed that did not solve within its budget count as the budget: a lower
bound on what that seed would have needed, so medians and gains that include such seeds
are marked with ``≥``/``≤`` where that matters and the share of solved seeds is shown.

Two protocols say when a run solved. The greedy check (the paper's: the greedy policy
averages the solved return over 100 evaluation episodes, checked periodically) is the
protocol of record where the records carry it; the trigger (the training episodes' mean
first, then the 100 greedy episodes) is the only one older records carry.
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
class Protocol:
    """Which solve a record's steps to solve are read from: its fields in runs.jsonl."""

    name: str
    solved: str
    steps: str
    seconds: str


TRIGGER = Protocol("trigger", "solved", "steps_to_solve", "seconds_to_solve")
GREEDY = Protocol("greedy", "greedy_solved", "greedy_steps_to_solve", "greedy_seconds_to_solve")
PROTOCOLS = {p.name: p for p in (GREEDY, TRIGGER)}


def carries(record: dict[str, Any], protocol: Protocol) -> bool:
    """Whether ``record`` says if it solved under ``protocol`` (a record from before the
    greedy check, or of a run without one, has no greedy verdict)."""
    return record.get(protocol.solved) is not None


def protocol_of(*groups: list[dict[str, Any]]) -> Protocol:
    """The protocol of record for comparing ``groups``: the greedy check's where every one
    of their records carries it, else the trigger's."""
    recs = [r for g in groups for r in g]
    return GREEDY if recs and all(carries(r, GREEDY) for r in recs) else TRIGGER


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


def summarize(records: list[dict[str, Any]], field: str,
              protocol: Protocol = TRIGGER) -> Summary | None:
    """Median and quartiles of ``field`` ("steps_to_solve" or "seconds_to_solve", read under
    ``protocol``) over ``records``."""
    if not records:
        return None
    values = _values(records, field, protocol)
    solved = n_solved(records, protocol)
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
                   seed: int = 0, paired: bool = False) -> tuple[float, float]:
    """95 % interval of the gain of medians (vanilla -> SHIRE, in %).

    A stratified bootstrap (seeds resampled within each variant, ``paired=False``) with
    bias-corrected and accelerated (BCa) intervals, by ``scipy.stats.bootstrap``; where
    BCa is undefined (a degenerate resample distribution, as when every seed of a variant
    is censored at the same budget) the percentile interval of the same resamples.
    ``paired=True``: ``base[i]`` and ``new[i]`` are one seed's, and seeds are resampled
    together (see :func:`paired_values`).
    """
    if len(base) < 2 or len(new) < 2 or (paired and len(base) != len(new)):
        return math.nan, math.nan
    import warnings

    from scipy import stats

    data = (np.asarray(base, dtype=float), np.asarray(new, dtype=float))
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap(data, _gain_of_medians, method=method, n_resamples=n_boot,
                                  paired=paired, vectorized=True, rng=np.random.default_rng(seed))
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


def n_solved(records: list[dict[str, Any]], protocol: Protocol = TRIGGER) -> int:
    return sum(1 for r in records if r.get(protocol.solved))


def _values(records: list[dict[str, Any]], field: str, protocol: Protocol = TRIGGER) -> list[float]:
    """Per-seed values of ``field`` ("steps_to_solve" or "seconds_to_solve") under
    ``protocol``; an unsolved seed gives its budget (steps) or the time it ran."""
    steps = field == "steps_to_solve"
    key = protocol.steps if steps else protocol.seconds
    out = []
    for r in records:
        if r.get(protocol.solved) and r.get(key) is not None:
            out.append(float(r[key]))
        elif steps:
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


def records_for(records: list[dict[str, Any]], row: Row, variant: str,
                guide_arm: str | None = None) -> list[dict[str, Any]]:
    """The records of ``row``'s ``variant`` by seed; of a guided variant, those of the grid's
    ``--guide`` arm ``guide_arm`` (None: the runs under each file's own guide)."""
    out = []
    for r in records:
        if r["env_id"] != row.env_id or r["variant"] != variant:
            continue
        if variant != "vanilla" and Path(str(r.get("intuition") or "")).name != row.intuition:
            continue
        if variant != "vanilla" and r.get("guide_arm") != guide_arm:
            continue
        out.append(r)
    return sorted(out, key=lambda r: r["seed"])


def guide_arms(records: list[dict[str, Any]], row: Row, variant: str = "shire") -> list[str | None]:
    """The ``--guide`` arms ``row``'s ``variant`` has records of: None (each file's own
    guide) first where there are such runs, then the texts in order."""
    arms = {r.get("guide_arm") for r in records if r["env_id"] == row.env_id
            and r["variant"] == variant
            and Path(str(r.get("intuition") or "")).name == row.intuition}
    return sorted(arms, key=lambda a: (a is not None, a or ""))


def steps_values(records: list[dict[str, Any]], protocol: Protocol = TRIGGER) -> list[float]:
    """Steps to solve per seed, an unsolved seed counting as its step budget."""
    return _values(records, "steps_to_solve", protocol)


def paired_values(base: list[dict[str, Any]], new: list[dict[str, Any]],
                  protocol: Protocol = TRIGGER) -> tuple[list[float], list[float]]:
    """Steps to solve of the seeds both groups ran, aligned by seed: the input of the paired
    bootstrap (``bootstrap_gain(..., paired=True)``)."""
    by_seed = {r["seed"]: r for r in new}
    shared = [r for r in base if r["seed"] in by_seed]
    return (steps_values(shared, protocol),
            steps_values([by_seed[r["seed"]] for r in shared], protocol))


def median_held(records: list[dict[str, Any]]) -> float:
    """The median over seeds of ``greedy_held``, the share of greedy checks after the solve
    that still reached the solved return (nan where no seed has one)."""
    held = [float(r["greedy_held"]) for r in records if r.get("greedy_held") is not None]
    return median(held) if held else math.nan


def _stat_cell(values: list[float], censored: bool, solved: int) -> str:
    if not values:
        return "–"
    mark = "≥" if censored and solved <= len(values) // 2 else ""
    return f"{mark}{fmt_steps(median(values))} / {fmt_steps(iqm(values))}"


def _gain_cells(van: list[dict[str, Any]], recs: list[dict[str, Any]],
                protocol: Protocol) -> tuple[str, str, str, str]:
    """One variant's steps cell, gain with its stratified interval, the paired interval on
    the seeds both ran, and P(improvement), against vanilla under ``protocol``."""
    sv, ss = summarize(van, "steps_to_solve", protocol), summarize(recs, "steps_to_solve", protocol)
    # A gain needs at least one solved seed on each side; between two all-censored
    # variants it would only compare budgets.
    comparable = bool(sv and ss and (sv.solved or ss.solved))
    vb, nb = steps_values(van, protocol), steps_values(recs, protocol)
    g = gain_pct(sv.median, ss.median) if comparable else math.nan
    lo, hi = bootstrap_gain(vb, nb) if comparable else (math.nan, math.nan)
    ci = f" [{_pct(lo)}, {_pct(hi)}]" if math.isfinite(lo) else ""
    pb, pn = paired_values(van, recs, protocol)
    plo, phi = bootstrap_gain(pb, pn, paired=True) if comparable else (math.nan, math.nan)
    paired = "–"
    if math.isfinite(plo):
        part = f" (n={len(pb)})" if len(pb) < max(len(vb), len(nb)) else ""
        paired = f"[{_pct(plo)}, {_pct(phi)}]{part}"
    p = probability_of_improvement(vb, nb) if comparable else math.nan
    return (_stat_cell(nb, bool(ss and ss.censored), ss.solved if ss else 0),
            f"{_pct(g)}{ci}", paired, "–" if not math.isfinite(p) else f"{p:.2f}")


def _held_cell(van: list[dict[str, Any]], recs: list[dict[str, Any]]) -> str:
    hv, hs = median_held(van), median_held(recs)
    if not (math.isfinite(hv) or math.isfinite(hs)):
        return "–"
    return " · ".join("–" if not math.isfinite(h) else f"{h:.2f}" for h in (hv, hs))


def _trigger_cell(van: list[dict[str, Any]], recs: list[dict[str, Any]],
                  protocol: Protocol) -> str:
    """The trigger's steps beside a greedy row: vanilla → variant medians (gain %)."""
    if protocol is TRIGGER or not van or not recs:
        return "–"
    mv, ms = median(steps_values(van)), median(steps_values(recs))
    comparable = n_solved(van) or n_solved(recs)
    gain = f" ({_pct(gain_pct(mv, ms))})" if comparable else ""
    return f"{fmt_steps(mv)} → {fmt_steps(ms)}{gain}"


def _marked(cell: str, protocol: Protocol, row_protocol: Protocol) -> str:
    """A cell read under another protocol than its row's says which."""
    return cell if protocol is row_protocol or cell == "–" else f"{cell} ({protocol.name})"


_HEAD = (
    "| Environment | SSR/BBR | protocol | PPO steps median / IQM | SHIRE steps median / IQM "
    "| Gain (%) [95% CI] | paired 95% CI | P(improvement) | held (PPO · SHIRE) "
    "| trigger steps PPO → SHIRE (gain %) | no-trust steps median / IQM "
    "| no-trust gain (%) [95% CI] | detached steps | PPO → SHIRE minutes "
    "| solved (van · shire · no-trust · det) | paper steps (PPO → SHIRE) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
)


def table1(records: list[dict[str, Any]], rows: Sequence[Row]) -> str:
    """Markdown Table I: steps and minutes to solve, vanilla against each SHIRE variant,
    one line per row and ``--guide`` arm of its ``shire`` runs."""
    lines = []
    for row in rows:
        van = records_for(records, row, "vanilla")
        others = {v: records_for(records, row, v) for v in ("shire-notrust", "shire-detached")}
        arms = guide_arms(records, row) or [None]
        if not any(others.values()) and not any(records_for(records, row, "shire", a)
                                                 for a in arms):
            continue  # vanilla alone compares with nothing
        for i, arm in enumerate(arms):
            lines.append(_table1_line(row, arm, van, records_for(records, row, "shire", arm),
                                      others if i == 0 else {v: [] for v in others}))
    note = (
        "\nSteps to solve over seeds: median / interquartile mean (IQM); a seed that did not "
        "solve counts as its step budget (`≥` marks a median that such seeds decide). "
        "Protocol: `greedy` where every record of the comparison carries the periodic greedy "
        "check (the paper's solved: the greedy policy averages the solved return over 100 "
        "evaluation episodes; its evaluation steps are not counted), else `trigger` (the "
        "training episodes' mean first, then the 100 greedy episodes: the only protocol of "
        "records from before the greedy check); a cell read under another protocol than its "
        "line names it. The trigger column gives a greedy line's medians under the trigger. "
        "Gain: of the medians, vanilla → variant; its 95 % interval is a stratified bootstrap "
        "(seeds resampled within each variant, 5000 resamples, BCa; scipy.stats.bootstrap); "
        "the paired interval resamples the seeds both ran together (`n=` where that is not "
        "every seed). P(improvement): the probability that a seed of the variant needs fewer "
        "steps than a vanilla seed (ties count one half). Held: the median over seeds of the "
        "share of greedy checks after the greedy solve that still reached the solved return "
        "(competence that training erodes shows below 1). `SHIRE` uses each intuition file's "
        "own guide and loss settings; a line `· guide TEXT` runs the grid's `--guide TEXT` "
        "instead, and the no-trust and detached columns sit on a row's first line. "
        "`no-trust` is the same with a constant pull (`trust off`); `detached` adds the same "
        "loss value with its gradient cut, as the authors' released code does. Control rows "
        "run deliberately wrong intuitions (benchmarks/controls/). Minutes are wall-clock "
        "minutes to the solve, medians, on a shared 2-core machine.\n"
    )
    return _HEAD + "\n".join(lines) + "\n" + note


def _table1_line(row: Row, arm: str | None, van: list[dict[str, Any]],
                 shire: list[dict[str, Any]], others: dict[str, list[dict[str, Any]]]) -> str:
    proto = protocol_of(van, shire) if shire else protocol_of(van)
    notrust, detached = others["shire-notrust"], others["shire-detached"]
    pn, pd = protocol_of(van, notrust), protocol_of(van, detached)
    sv = summarize(van, "steps_to_solve", proto)
    ssr = next((r.get("solved_reward") for recs in (van, shire, *others.values()) for r in recs
                if r.get("solved_reward")), None)
    main = _gain_cells(van, shire, proto)
    nt = _gain_cells(van, notrust, pn)
    sd = summarize(detached, "steps_to_solve", pd)
    mv = summarize(van, "seconds_to_solve", proto)
    ms = summarize(shire, "seconds_to_solve", proto)
    minutes = (f"{mv.median / 60:.3g} → {ms.median / 60:.3g}" if mv and ms else "–")
    solved = " · ".join(
        "–" if not recs else _marked(f"{n_solved(recs, p)}/{len(recs)}", p, proto)
        for recs, p in ((van, proto), (shire, proto), (notrust, pn), (detached, pd)))
    paper = (f"{fmt_steps(row.paper_vanilla_steps)} → {fmt_steps(row.paper_shire_steps)}"
             if not row.control else "(control)")
    label = row.label if arm is None else f"{row.label} · guide {arm}"
    van_cell = _stat_cell(steps_values(van, proto), bool(sv and sv.censored),
                          sv.solved if sv else 0)
    return (
        f"| {label} | {ssr if ssr is not None else '–'} | {proto.name} | {van_cell} | "
        f"{main[0]} | {main[1]} | {main[2]} | {main[3]} | {_held_cell(van, shire)} | "
        f"{_trigger_cell(van, shire, proto)} | {_marked(nt[0], pn, proto)} | "
        f"{_marked(nt[1], pn, proto)} | {_marked(_cell(sd), pd, proto)} | {minutes} | "
        f"{solved} | {paper} |"
    )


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
