"""The competence tuning table and its rule (benchmarks/results/returns_tuning/TUNING.md).

    python benchmarks/returns_competence.py [returns_tuning folder]

Reads the tuning runs of ``trust returns`` (``runs.jsonl``: C = 0, the kind before the bar;
``competence/runs.jsonl``: C = 0.5 and 1) and prints, per file, the median steps to solve
and solved seeds under each C, then one line per C: whether it is eligible by the rule (every
right file solves as often as under C = 0, within 5 % of its median) and its worst cost on
the other files.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

BUDGET = {"CartPole-v1": 50_000, "LunarLander-v3": 500_000}
# (env, file, right): the files the bar was chosen on
FILES = [("CartPole-v1", "cartpole_angvel", True), ("CartPole-v1", "cartpole_angvel_halfwrong", False),
         ("CartPole-v1", "cartpole_angvel_swapped", False), ("LunarLander-v3", "lunarlander_lander", True),
         ("LunarLander-v3", "lunarlander", False)]
CS = ["0", "0.5", "1.0"]


def load(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def select(base: list[dict], comp: list[dict], env: str, file: str | None, c: str | None) -> list[dict]:
    """The runs of ``file`` (None: vanilla) on ``env`` under competence ``c``."""
    if file is None:
        return [r for r in base + comp if r["env"] == env and r["file"] in (None, "vanilla")
                and r["kind"] in (None, "-", "vanilla")]
    if c == "0":  # before the bar: CartPole's from the returns tuning (patience 0.05)
        src = base if env == "CartPole-v1" else comp
        setting = "intuition_trust_patience=0.05" if env == "CartPole-v1" else ""
        return [r for r in src if r["env"] == env and r["file"] == file and r["kind"] == "returns"
                and r["set"] == setting]
    return [r for r in comp if r["env"] == env and r["file"] == file
            and r["set"] == f"intuition_trust_competence={c}"]


def summary(runs: list[dict], env: str) -> tuple[float | None, int, int]:
    """(median steps to solve, an unsolved run counting as the budget; solved; runs)."""
    steps = [r["steps"] if r["solved"] else BUDGET[env] for r in runs]
    return (statistics.median(steps) if steps else None), sum(bool(r["solved"]) for r in runs), len(runs)


def main(argv: list[str]) -> int:
    folder = Path(argv[0]) if argv else Path(__file__).parent / "results" / "returns_tuning"
    base, comp = load(folder / "runs.jsonl"), load(folder / "competence" / "runs.jsonl")
    print("| file | vanilla | " + " | ".join(f"C = {c}" for c in CS) + " |")
    print("|---|---|" + "---|" * len(CS))
    res = {}
    for env, f, right in FILES:
        vm, vs, vn = summary(select(base, comp, env, None, None), env)
        cells = []
        for c in CS:
            m, s, n = summary(select(base, comp, env, f, c), env)
            res[(f, c)] = (m, s, n, vm)
            cost = "" if right or vm is None or m is None else f" ({100 * (m / vm - 1):+.1f} %)"
            cells.append("–" if m is None else f"{m / 1e3:.1f}k, {s}/{n}{cost}")
        print(f"| {f} | {vm / 1e3:.1f}k, {vs}/{vn} | " + " | ".join(cells) + " |")
    print()
    for c in CS:
        eligible = all(res[(f, c)][1] >= res[(f, "0")][1] and res[(f, c)][0] is not None
                       and res[(f, c)][0] <= 1.05 * res[(f, "0")][0] for _, f, right in FILES if right)
        worst = max(100 * (res[(f, c)][0] / res[(f, c)][3] - 1)
                    for _, f, right in FILES if not right and res[(f, c)][0] is not None)
        unsolved = sum(res[(f, c)][2] - res[(f, c)][1] for _, f, _ in FILES)
        runs = sum(res[(f, c)][2] for _, f, _ in FILES)
        print(f"C={c}: eligible={eligible} worst_cost={worst:+.1f}% unsolved={unsolved} runs={runs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
