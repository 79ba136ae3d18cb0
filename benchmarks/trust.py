"""What trust buys, from a benchmark grid: the cost of wrong intuitions and the gain of right ones.

    python benchmarks/trust.py [--grid benchmarks/results/grid_trust] [--variant shire] [--seeds 0-9]

Reads the grid's runs.jsonl (``shire bench`` writes it; see benchmarks/results/grid_trust/COMMANDS.md)
and prints, per row, the median steps to solve of vanilla and of the variant, the gain with
its stratified-bootstrap BCa 95 % interval, and the probability of improvement; then, as
its last line,

    worst_wrong_cost_pct=.. rows_gain_positive=N/M rows_ci_excludes_zero=K/M

- worst_wrong_cost_pct: over the control rows (deliberately wrong intuitions), the largest
  median steps-to-solve above vanilla's, in percent (an unsolved seed counts as its budget);
- rows_gain_positive: the non-control rows whose median is below vanilla's;
- rows_ci_excludes_zero: the non-control rows whose 95 % interval on the gain lies above 0.

Rows missing from the grid are listed as missing and count against the totals.
``--seeds`` keeps the runs of those seeds only (``0-9``, ``0 1 2``, or both: ``0-4 7``),
so a grid extended to more seeds still prints the line of the seeds it had first.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from shire_dsl.bench.grid import ALL_ROWS, read_records
from shire_dsl.bench.tables import (
    bootstrap_gain,
    fmt_steps,
    gain_pct,
    median,
    probability_of_improvement,
    records_for,
    steps_values,
)


def parse_seeds(items: list[str]) -> set[int]:
    """``["0-9", "12"]`` -> {0, ..., 9, 12}."""
    out: set[int] = set()
    for item in items:
        lo, sep, hi = item.partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ValueError(f"{item!r} is not a seed or a range A-B of seeds (say 0-9)") from None
        if b < a:
            raise ValueError(f"{item!r}: the range's end is below its start")
        out.update(range(a, b + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", default=str(Path(__file__).parent / "results" / "grid_trust"))
    ap.add_argument("--variant", default="shire", help="the variant against vanilla (default shire)")
    ap.add_argument("--seeds", nargs="+", metavar="A-B", default=None,
                    help="only these seeds: ranges A-B and single seeds (default: all)")
    args = ap.parse_args(argv)
    try:
        keep = None if args.seeds is None else parse_seeds(args.seeds)
    except ValueError as e:
        ap.error(f"--seeds: {e}")
    path = Path(args.grid) / "runs.jsonl"
    if not path.exists():
        print(f"trust.py: {path} does not exist; run the grid first (see COMMANDS.md)",
              file=sys.stderr)
        return 2
    records = [r for r in read_records(path).values() if keep is None or r["seed"] in keep]
    if keep is not None:
        print(f"seeds: {' '.join(str(s) for s in sorted(keep))}")

    worst = -math.inf
    positive = ci_above = total = 0
    print(f"{'row':55s} {'vanilla':>9s} {args.variant:>9s} {'gain %':>7s} {'95% CI':>17s} "
          f"{'P(impr)':>7s} seeds")
    for row in ALL_ROWS:
        van = records_for(records, row, "vanilla")
        new = records_for(records, row, args.variant)
        if not row.control:
            total += 1
        if not van or not new:
            print(f"{row.label:55s} missing")
            continue
        vb, nb = steps_values(van), steps_values(new)
        g = gain_pct(median(vb), median(nb))
        lo, hi = bootstrap_gain(vb, nb)
        p = probability_of_improvement(vb, nb)
        ci = f"[{lo:+.1f}, {hi:+.1f}]" if math.isfinite(lo) else "–"
        solved = f"{sum(r['solved'] for r in van)}/{len(van)} · {sum(r['solved'] for r in new)}/{len(new)}"
        print(f"{row.label:55s} {fmt_steps(median(vb)):>9s} {fmt_steps(median(nb)):>9s} "
              f"{g:+7.1f} {ci:>17s} {p:7.2f} {solved}")
        if row.control:
            worst = max(worst, -g)  # cost = steps above vanilla, in % of vanilla
        else:
            positive += g > 0
            ci_above += math.isfinite(lo) and lo > 0
    cost = f"{worst:.1f}" if math.isfinite(worst) else "nan"
    print(f"worst_wrong_cost_pct={cost} rows_gain_positive={positive}/{total} "
          f"rows_ci_excludes_zero={ci_above}/{total}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
