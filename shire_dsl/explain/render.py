"""What ``shire explain`` prints: the table of a run (or two side by side) against its
intuition, its bar chart, and the text of ``--suggest``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shire_dsl.explain.provenance import DISTRUSTED
from shire_dsl.explain.wording import share_of
from shire_dsl.io.fsio import save_figure

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.explain.report import Explanation
    from shire_dsl.explain.splits import RowSuggestion, Side
    from shire_dsl.explain.suggest import Suggestions


# How explain names each trust kind's column (trust.csv holds one number per row for all).
TRUST_KIND_NOTES = {
    "advantage": "per row",
    "gated": "per row, significance-gated",
    "critic": "per sample, the row's mean over the last rollout",
    "returns": "the whole file, judged by its return; no row is judged",
}


def _gate_words(gate: dict[str, Any]) -> str:
    """What ``trust returns`` decided for the whole file, in words."""
    if not gate["guided"]:
        return f"it did not guide: {gate['reason']}"
    if gate["withdrawn"] is None:
        return "it guided, and never withdrew the pull"
    return f"it guided, then withdrew the pull at {gate['withdrawn']:,} steps ({gate['reason']})"


def _measured_line(m: dict[str, Any]) -> str:
    """One line: what the file-level gate decided and why: the intuition's greedy return
    beside random's, the competence bar, and when the pull let go."""
    from shire_dsl.explain.guidance import gate_decision

    p, gate = m["probe"], gate_decision(m)
    line = (f"  the gate (trust returns) judges the whole file, not its rows: {_gate_words(gate)}."
            f" The intuition as a policy: greedy return {p['intuition_return']:.1f} against "
            f"random {p['random_return']:.1f} over {p['intuition']['episodes']} episodes "
            f"({p['steps']:,} env steps, counted)")
    if p.get("rows_dropped"):
        line += f"; rows dropped: {', '.join(p['rows_dropped'])}"
    c = p.get("competence")
    if c:
        line += (f"; competence bar {c['bar']:.1f} (random + {c['share']:g} x (solved "
                 f"{c['solved']:g} - random)): {'met' if c['met'] else 'not met'}, the "
                 f"teacher's lower bound {c['teacher_lower']:.1f}")
    if gate["halvings"]:
        line += f"; the pull halved {gate['halvings']} times"
    w = m.get("withdrawn")
    if w and gate["guided"] and w.get("entropy") is not None:
        line += f"; policy entropy {w['entropy']:.2f} when withdrawn"
    return line


def _fmt_dist(v: np.ndarray | None) -> str:
    return "–" if v is None else " ".join(f"{x:.2f}" for x in v)


def render_explanations(explanations: list[Explanation]) -> str:
    """A text table; two explanations (vanilla and SHIRE) go side by side."""
    first = explanations[0]
    lines = []
    for ex in explanations:
        agr = "n/a" if math.isnan(ex.agreement) else f"{ex.agreement:.1%}"
        lines.append(f"{ex.run_dir}: {ex.env_id}, {ex.episodes} episodes, {ex.steps} steps, "
                     f"mean return {ex.mean_return:.1f}, agreement on confident rows {agr}; "
                     f"scored against {ex.intuition_file}: {ex.scored_against}"
                     + (f"; trust {ex.trust_kind} ({TRUST_KIND_NOTES.get(ex.trust_kind, '')})"
                        if ex.trust_kind else ""))
        if ex.measured:
            lines.append(_measured_line(ex.measured))
    lines.append(f"intuition {first.intuition_file}; distributions over: {'  '.join(first.labels)}; "
                 "policy: its probabilities (what sampling would do); greedy: what the greedy "
                 "rollout did (the share of its steps)")
    state_w = max([len("abstract states")] + [len(", ".join(c.names)) for c in first.combos])
    head = f"{'abstract states':<{state_w}}  {'intuition':<{6 * len(first.labels)}}"
    for i, ex in enumerate(explanations):
        tag = f"[{i + 1}] " if len(explanations) > 1 else ""
        head += (f"  {tag + 'visits':>12}  {tag + 'policy':<{6 * len(first.labels)}}"
                 f"  {tag + 'greedy':<{6 * len(first.labels)}}")
        if ex.has_trust:
            head += f"  {tag + 'trust':>9}"
    lines.append(head)
    for k, combo in enumerate(first.combos):
        cols = [ex.combos[k] for ex in explanations]
        if not any(c.visits for c in cols):
            continue
        intu = next((c.intuition for c in cols if c.intuition is not None), None)
        line = f"{', '.join(combo.names):<{state_w}}  {_fmt_dist(intu):<{6 * len(first.labels)}}"
        for ex, c in zip(explanations, cols, strict=True):
            share = f"{c.visits} ({c.visits / ex.steps:.0%})" if ex.steps else "0"
            line += (f"  {share:>12}  {_fmt_dist(c.policy):<{6 * len(first.labels)}}"
                     f"  {_fmt_dist(c.greedy):<{6 * len(first.labels)}}")
            if ex.has_trust:
                line += f"  {'–' if c.trust is None else f'{c.trust:.2f}':>9}"
                if c.trust is not None and c.trust < DISTRUSTED:
                    line += "  (the policy overruled the intuition here)"
        lines.append(line)
    for ex in explanations:
        if ex.guide is not None:
            lines += guide_lines(ex)
    return "\n".join(lines)


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v:.0%}"


def _num(v: float | None, digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _mechanism_line(m: dict[str, Any]) -> str:
    kind = m["kind"]
    if kind == "prior":
        o = m["overruled"]
        line = (f"  prior: the student overruled the prior on {_pct(o['early'])} of its "
                f"clearly-leaning samples early, {_pct(o['late'])} late")
        probe = m["settings"].get("probe")
        if probe:
            dropped = ", ".join(m["settings"].get("rows_dropped") or ()) or "none"
            line += (f"; rows made uniform by its row-ablation probe: {dropped} "
                     f"({probe['steps']:,} env steps, counted)")
        return line
    if kind == "rollin":
        r = m["rollin_share"]
        return (f"  rollin: the intuition acted {_pct(r['early'])} of the env steps early, "
                f"{_pct(r['middle'])} in the middle, {_pct(r['late'])} late")
    if kind == "shaping":
        lam, at = m["lambda"], m["lambda_one_at"]
        teacher = m["settings"].get("teacher_return")
        return (f"  shaping: λ {_num(lam['first'])} at the start, {_num(lam['last'])} at the end"
                + (f" (1 from {at:,} steps)" if at is not None else "")
                + (f"; h from the intuition's episodes (return {teacher:.1f})"
                   if teacher is not None else ""))
    if kind == "hinge":
        c, a, trust = m["coef"], m["agreement"], m["trust"]
        return (f"  hinge: λ {_num(c['early'])} early, {_num(c['late'])} late; agreement with "
                f"the intuition {_pct(a['early'])} early, {_pct(a['late'])} late; trust "
                f"{trust or 'off'}")
    return f"  {kind}"


def _greedy_line(g: dict[str, Any] | None) -> str:
    if g is None:
        return "  greedy check: none ran"
    c = g["curve"]
    every = f" every {g['interval']:,} steps" if g.get("interval") else ""
    cost = (f", {g['eval_steps']:,} env steps, not counted" if g.get("eval_steps") is not None
            else "")
    solve = ("first solve: none" if g["steps_to_solve"] is None
             else f"first solve at {g['steps_to_solve']:,} steps")
    held = "" if g["held"] is None else f", held in {g['held']:.0%} of the later checks"
    best = g["best_confirmed"]
    best_text = (f"best confirmed {best['mean']:.1f} at {best['steps']:,} steps" if best
                 else f"best check {g['best_check']['mean']:.1f} at "
                      f"{g['best_check']['steps']:,} steps (none confirmed)")
    checks = f"{g['checks']} check" + ("s" if g["checks"] != 1 else "")
    return (f"  greedy check: {checks}{every}{cost}; mean {_num(c['early'], 1)} early, "
            f"{_num(c['middle'], 1)} middle, {_num(c['late'], 1)} late; {solve}{held}; "
            f"{best_text}")


def guide_lines(ex: Explanation) -> list[str]:
    """What the run's guide did: its text, a line per mechanism, the entropy trace, the
    greedy check, and per row how often the student overruled the intuition."""
    from shire_dsl.explain.guidance import PHASE_SHARE

    g = ex.guide
    share = f"{PHASE_SHARE:.0%}"
    updates = f"{g.updates} update" + ("s" if g.updates != 1 else "")
    out = ["", f"guide of {ex.run_dir}: {g.text} ({updates}; early, middle and late: "
               f"the first, central and last {share} of them)"]
    out += [_mechanism_line(m) for m in g.mechanisms]
    e = g.entropy
    out.append(f"  entropy: {_num(e.early)} early, {_num(e.middle)} middle, {_num(e.late)} late")
    out.append(_greedy_line(g.greedy))
    if not g.rows:
        return out
    out.append("  per row, how often the student overruled the intuition (its greedy action "
               "not the row's own, share of its training samples in the row):")
    names = [", ".join(c.names) for c in ex.combos]
    w = max(len("abstract states"), *(len(n) for n in names))
    out.append(f"  {'abstract states':<{w}}  {'early':>16}  {'late':>16}")

    def cell(share: float | None, n: float) -> str:
        return "–" if share is None else f"{share:.0%} of {n:,.0f}"

    for r in g.rows:
        if r.early_samples or r.late_samples:
            out.append(f"  {names[r.e]:<{w}}  {cell(r.early, r.early_samples):>16}  "
                       f"{cell(r.late, r.late_samples):>16}"
                       + ("  (made uniform by the probe)" if r.dropped else ""))
    return out


def plot(explanations: list[Explanation], out: Path) -> Path:
    """Bar chart: per visited combination, the probability of the intuition's preferred
    action under the intuition and under each policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = explanations[0]
    idx = [k for k, c in enumerate(first.combos)
           if any(ex.combos[k].visits for ex in explanations)]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(idx) + 2), 4))
    width = 0.8 / (1 + len(explanations))
    xs = np.arange(len(idx))
    intu_vals, pols = [], [[] for _ in explanations]
    for k in idx:
        intu = next(ex.combos[k].intuition for ex in explanations if ex.combos[k].intuition is not None)
        j = int(np.argmax(intu))
        intu_vals.append(intu[j])
        for e, ex in enumerate(explanations):
            pol = ex.combos[k].policy
            pols[e].append(float(pol[j]) if pol is not None else 0.0)
    ax.bar(xs, intu_vals, width, label="intuition", color="#888888")
    for e, ex in enumerate(explanations):
        ax.bar(xs + (e + 1) * width, pols[e], width, label=f"policy: {Path(ex.run_dir).name}")
    ax.set_xticks(xs + width * len(explanations) / 2)
    ax.set_xticklabels([", ".join(first.combos[k].names) for k in idx], rotation=30, ha="right",
                       fontsize=8)
    ax.set_ylabel("P(intuition's preferred action)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title(f"{first.env_id}: policy vs intuition by abstract state")
    fig.tight_layout()
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out


def _side_line(name: str, op: str, t: float, s: Side) -> str:
    verdict = "helped" if s.gap > 0 else "hurt"
    return (f"    {name} {op} {_fmt(t)}: {s.n} samples, following {verdict} (D {s.gap:+.2f}); "
            f"{s.helped:.0%} of its samples helped (sign test p {s.p_sign:.2g})")


def _fmt(v: float, digits: int | None = None) -> str:
    """``v`` as written in the .intuit text (positional), or to ``digits`` significant ones."""
    if digits is None:
        return np.format_float_positional(v, trim="-")
    return np.format_float_positional(v, precision=digits, fractional=False, trim="-")


def _row_lines(r: RowSuggestion, s: Suggestions) -> list[str]:
    trust = "no per-row trust recorded" if r.trust is None else (
        f"trust {r.trust:.2f}" + (" (distrusted)" if r.distrusted else ""))
    out = [f"row {r.label}: {trust}; {r.samples} samples, following the intuition: D {r.gap:+.2f}"]
    if r.value is None:
        return [*out, f"  no split is convincing: {r.why}"]
    out += [f"  best split: {r.value} ({r.kind}) at {_fmt(r.threshold)}",
            _side_line(r.value, "<", r.threshold, r.below),
            _side_line(r.value, ">=", r.threshold, r.above)]
    band = "" if r.band is None else (f", thresholds {_fmt(r.band[0], 3)} to "
                                      f"{_fmt(r.band[1], 3)} (5-95 %)")
    out.append(f"  bootstrap over the {s.episodes} episodes (seed {s.seed}): both sides keep their "
               f"signs in {share_of(r.keep, r.resamples)} resamples; the refit best split agrees with "
               f"it in {share_of(r.stable, r.resamples)} and is on {r.value} in "
               f"{share_of(r.same, r.resamples)}{band}")
    if not r.convincing:
        return [*out, f"  no split is convincing: {r.why}"]
    if r.skipped:
        out.append(f"  not split: {', '.join(r.skipped)} (it reads another node or only some of "
                   "the row's states, so a split there would reach other rows; split it by hand)")
    if r.text is None:
        return [*out, "  no node reads exactly the row's states: nothing to paste"]
    keep, drop = ("<", ">=") if r.below.gap > 0 else (">=", "<")
    out.append(f"  suggestion: keep the row where {r.value} {keep} {_fmt(r.threshold)}, and let it "
               f"say nothing (uniform) where {r.value} {drop} {_fmt(r.threshold)}. In "
               f"{s.intuition_file}, add the state after the last state line and replace the "
               "nodes:")
    return [*out, "", *["      " + ln if ln else "" for ln in (r.text or "").splitlines()], ""]


def _quiet_line(r: RowSuggestion) -> str:
    trust = "" if r.trust is None else f"trust {r.trust:.2f}, "
    head = f"  {r.label}: {trust}{r.samples} samples, D {r.gap:+.2f}"
    if r.value is None:
        return f"{head}; {r.why}"
    return (f"{head}; best split {r.value} < {_fmt(r.threshold)} (D {r.below.gap:+.2f} | "
            f"{r.above.gap:+.2f}): signs kept in {share_of(r.keep, r.resamples)} resamples, refit "
            f"agrees in {share_of(r.stable, r.resamples)}")


def render_suggestions(s: Suggestions) -> str:
    """The text ``shire explain RUN --suggest`` prints."""
    out = [f"{s.run_dir}: {s.env_id}, intuition {s.intuition_file}",
           f"rolled out the run's stochastic policy: {s.episodes} episodes from seed {s.seed}, "
           f"{s.samples} samples, mean return {s.mean_return:.1f}",
           f"advantages: GAE with the run's value function (gamma {s.gamma:g}, lambda "
           f"{s.gae_lambda:g}), normalised; D is the advantage of following the intuition in "
           "units of their std (the trust's estimator), > 0 where following helped", ""]
    judged = any(r.trust is not None for r in (*s.rows, *s.quiet))  # a per-row trust's verdict
    if not s.rows:
        out.append("no row was distrusted and no row's verdict flips convincingly inside it"
                   if judged else "no row's verdict flips convincingly inside it")
    for r in s.rows:
        out += _row_lines(r, s)
    if s.quiet:
        out.append("trusted rows with no convincing flip:" if judged
                   else "rows with no convincing flip:")
        out += [_quiet_line(r) for r in s.quiet]
    return "\n".join(out).rstrip("\n")
