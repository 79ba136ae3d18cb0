"""Print the tables of benchmarks/results/fit/README.md from the loop's records.

    python benchmarks/fit_summary.py

Reads what benchmarks/fit_loop.sh wrote: the written and fitted .intuit files (how far each
CPT row moved, in total variation), the rollouts (greedy return of each file against
random, 100 episodes), and each run's result.json (steps to the confirmed solved state).
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

import numpy as np

import shire_dsl

ROOT = Path(__file__).resolve().parents[1]
R = ROOT / "benchmarks" / "results" / "fit"
LOOPS = {"cartpole": ROOT / "intuitions" / "cartpole.intuit",
         "cartpole_angvel": ROOT / "intuitions" / "cartpole_angvel.intuit",
         "acrobot": R / "acrobot.intuit"}


def moves(tag: str) -> list[str]:
    written, fitted = shire_dsl.load(LOOPS[tag]), shire_dsl.load(R / f"{tag}_fitted.intuit")
    out = []
    for node in written.checked.nodes:
        a = np.array(node.table)
        b = np.array(fitted.checked.node(node.name).table)
        tv = 0.5 * np.abs(a - b).sum(axis=1)
        out.append(f"{tag}: node {node.name}: row moves (total variation) "
                   f"{', '.join(f'{x:.3f}' for x in tv)}; largest {tv.max():.3f}")
    return out


def rollouts(tag: str) -> list[str]:
    path = R / f"{tag}_rollout.jsonl"
    if not path.exists():
        return [f"{tag}: no rollout yet"]
    out = []
    for line in path.read_text().splitlines():
        r = json.loads(line)
        out.append(f"{tag}: {Path(r['file']).name}: greedy {r['intuition_mean']:.1f} "
                   f"(std {r['intuition_std']:.1f}), random {r['random_mean']:.1f}, "
                   f"{r['episodes']} episodes from seed {r['seed']}")
    return out


def runs(tag: str) -> list[str]:
    table: dict[str, dict[int, int | None]] = {}
    for f in sorted((R / "runs").glob(f"{tag}-*-s[0-9]*.json")):
        arm, seed = f.stem.removeprefix(f"{tag}-").rsplit("-s", 1)
        r = json.loads(f.read_text())
        table.setdefault(arm, {})[int(seed)] = r["steps_to_solve"] if r["solved"] else None
    out = []
    for arm, by_seed in table.items():
        cells = ", ".join(f"s{s}: {v if v is not None else 'unsolved'}" for s, v in sorted(by_seed.items()))
        solved = [v for v in by_seed.values() if v is not None]
        med = f"median {statistics.median(solved):,.0f}" if solved else "none solved"
        out.append(f"{tag} {arm}: {cells} ({med} over {len(solved)}/{len(by_seed)} solved)")
    return out


def main() -> int:
    for tag in LOOPS:
        if (R / f"{tag}_fitted.intuit").exists():
            print("\n".join([*moves(tag), *rollouts(tag), *runs(tag)]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
