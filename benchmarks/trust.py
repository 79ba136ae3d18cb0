"""What guidance buys, from a benchmark grid: the cost of wrong intuitions and the gain of right ones.

    python benchmarks/trust.py [--grid benchmarks/results/grid_trust] [--variant shire]
                               [--guide TEXT] [--protocol greedy|trigger] [--seeds 0-9]

Reads the grid's runs.jsonl (``shire bench`` writes it; see benchmarks/results/grid_trust/COMMANDS.md)
and prints, per row, the median steps to solve of vanilla and of the variant, the gain with
its stratified-bootstrap BCa 95 % interval, and the probability of improvement; then, as
its last line,

    worst_wrong_cost_pct=.. rows_gain_positive=N/M rows_ci_excludes_zero=K/M
    halfwrong_gain_pct=C[,M] protocol=..

- worst_wrong_cost_pct: over the control rows (deliberately wrong intuitions), the largest
  median steps-to-solve above vanilla's, in percent (an unsolved seed counts as its budget);
- rows_gain_positive: the non-control rows whose median is below vanilla's;
- rows_ci_excludes_zero: the non-control rows whose 95 % interval on the gain lies above 0;
- halfwrong_gain_pct: the gain of the CartPole half-wrong control, then, where the grid has
  it, the MountainCar half-wrong one's (``nan`` for a missing CartPole row);
- protocol: which solve the steps were read from (``mixed``: some rows each).

The protocol of record is the periodic greedy check (``greedy_steps_to_solve``), for every
row whose records all carry it; a row whose records do not (records from before the greedy
check) is read under the trigger (``steps_to_solve``). ``--protocol`` picks one for every
row: under ``greedy`` a row without greedy records is missing; ``--protocol trigger``
prints what this script printed before the greedy check, line for line, and the last line
with ``halfwrong_gain_pct`` and ``protocol`` added. Without ``--protocol trigger`` each row
also shows the paired interval (seeds both ran, resampled together), the median share of
greedy checks after the solve that still passed (``held``) and its protocol.

``--guide TEXT`` reads the runs of the grid's ``shire bench --guide TEXT`` arm (default: the
runs under each file's own guide). Rows missing from the grid are listed as missing and
count against the totals. ``--seeds`` keeps the runs of those seeds only (``0-9``,
``0 1 2``, or both: ``0-4 7``), so a grid extended to more seeds still prints the line of
the seeds it had first.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from shire_dsl.bench.grid import ALL_ROWS, canonical_guide, read_records, row_by_key
from shire_dsl.bench.tables import (
    GREEDY,
    PROTOCOLS,
    bootstrap_gain,
    carries,
    fmt_steps,
    gain_pct,
    median,
    median_held,
    n_solved,
    paired_values,
    probability_of_improvement,
    protocol_of,
    records_for,
    steps_values,
)

# The half-wrong controls, in the order halfwrong_gain_pct prints them.
HALFWRONG_ROWS = ("control_cartpole_halfwrong", "control_mountaincar_halfwrong")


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
    ap.add_argument("--guide", metavar="TEXT", default=None,
                    help="the grid's --guide arm to read (default: each file's own guide)")
    ap.add_argument("--protocol", choices=sorted(PROTOCOLS), default=None,
                    help="read every row's steps under this protocol (default: greedy where a "
                         "row's records carry it, else trigger)")
    ap.add_argument("--seeds", nargs="+", metavar="A-B", default=None,
                    help="only these seeds: ranges A-B and single seeds (default: all)")
    args = ap.parse_args(argv)
    try:
        keep = None if args.seeds is None else parse_seeds(args.seeds)
    except ValueError as e:
        ap.error(f"--seeds: {e}")
    try:
        arm = None if args.guide is None else canonical_guide(args.guide)
    except ValueError as e:
        ap.error(f"--guide {args.guide!r}: {e}")
    path = Path(args.grid) / "runs.jsonl"
    if not path.exists():
        print(f"trust.py: {path} does not exist; run the grid first (see COMMANDS.md)",
              file=sys.stderr)
        return 2
    records = [r for r in read_records(path).values() if keep is None or r["seed"] in keep]
    if keep is not None:
        print(f"seeds: {' '.join(str(s) for s in sorted(keep))}")
    if arm is not None:
        print(f"guide: {arm}")
    # --protocol trigger: the report as it was before the greedy check, column for column.
    extra = args.protocol != "trigger"

    worst = -math.inf
    positive = ci_above = total = 0
    used: set[str] = set()
    halfwrong = {row_by_key(k).label: math.nan for k in HALFWRONG_ROWS}
    print(f"{'row':55s} {'vanilla':>9s} {args.variant:>9s} {'gain %':>7s} {'95% CI':>17s} "
          f"{'P(impr)':>7s} " + (f"{'seeds':13s} {'paired CI':>17s} {'held':>5s} protocol"
                                 if extra else "seeds"))
    for row in ALL_ROWS:
        van = records_for(records, row, "vanilla")
        new = records_for(records, row, args.variant, arm)
        if not row.control:
            total += 1
        if not van or not new:
            print(f"{row.label:55s} missing")
            continue
        proto = PROTOCOLS[args.protocol] if args.protocol else protocol_of(van, new)
        if proto is GREEDY and not all(carries(r, GREEDY) for r in van + new):
            print(f"{row.label:55s} missing (records without the greedy check)")
            continue
        used.add(proto.name)
        vb, nb = steps_values(van, proto), steps_values(new, proto)
        g = gain_pct(median(vb), median(nb))
        lo, hi = bootstrap_gain(vb, nb)
        p = probability_of_improvement(vb, nb)
        ci = f"[{lo:+.1f}, {hi:+.1f}]" if math.isfinite(lo) else "–"
        solved = (f"{n_solved(van, proto)}/{len(van)} · {n_solved(new, proto)}/{len(new)}")
        line = (f"{row.label:55s} {fmt_steps(median(vb)):>9s} {fmt_steps(median(nb)):>9s} "
                f"{g:+7.1f} {ci:>17s} {p:7.2f} {solved}")
        if extra:
            plo, phi = bootstrap_gain(*paired_values(van, new, proto), paired=True)
            pci = f"[{plo:+.1f}, {phi:+.1f}]" if math.isfinite(plo) else "–"
            held = median_held(new)
            line = (f"{line:{len(line) - len(solved) + 13}s} {pci:>17s} "
                    f"{f'{held:.2f}' if math.isfinite(held) else '–':>5s} {proto.name}")
        print(line)
        if row.label in halfwrong:
            halfwrong[row.label] = g
        if row.control:
            worst = max(worst, -g)  # cost = steps above vanilla, in % of vanilla
        else:
            positive += g > 0
            ci_above += math.isfinite(lo) and lo > 0
    cost = f"{worst:.1f}" if math.isfinite(worst) else "nan"
    cartpole, mountaincar = halfwrong.values()
    hw = f"{cartpole:.1f}" + (f",{mountaincar:.1f}" if math.isfinite(mountaincar) else "")
    protocol = args.protocol or (used.pop() if len(used) == 1 else "mixed" if used else "none")
    print(f"worst_wrong_cost_pct={cost} rows_gain_positive={positive}/{total} "
          f"rows_ci_excludes_zero={ci_above}/{total} halfwrong_gain_pct={hw} protocol={protocol}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
