"""The competence tuning table and its rule (benchmarks/results/returns_tuning/TUNING.md):

    python benchmarks/returns_competence.py [returns_tuning folder]
"""
import json, statistics, sys
from pathlib import Path
T = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent / "results" / "returns_tuning")
def load(p):
    p = Path(p)
    return [json.loads(l) for l in p.read_text().splitlines() if l.strip()] if p.exists() else []
base = load(T / "runs.jsonl")
comp = load(T / "competence" / "runs.jsonl")
BUDGET = {"CartPole-v1": 50_000, "LunarLander-v3": 500_000}
def runs(env, f, C):
    if f is None:
        return [r for r in base + comp if r["env"] == env and r["file"] in (None, "vanilla") and r["kind"] in (None, "-", "vanilla")]
    if C == "0":
        src = base if env == "CartPole-v1" else comp
        s = "intuition_trust_patience=0.05" if env == "CartPole-v1" else ""
        return [r for r in src if r["env"] == env and r["file"] == f and r["kind"] == "returns" and r["set"] == s]
    return [r for r in comp if r["env"] == env and r["file"] == f and r["set"] == f"intuition_trust_competence={C}"]
def summ(rs, env):
    st = [r["steps"] if r["solved"] else BUDGET[env] for r in rs]
    return (statistics.median(st) if st else None), sum(bool(r["solved"]) for r in rs), len(rs)
files = [("CartPole-v1", "cartpole_angvel", True), ("CartPole-v1", "cartpole_angvel_halfwrong", False),
         ("CartPole-v1", "cartpole_angvel_swapped", False), ("LunarLander-v3", "lunarlander_lander", True),
         ("LunarLander-v3", "lunarlander", False)]
Cs = ["0", "0.5", "1.0"]
print("| file | vanilla | " + " | ".join(f"C = {c}" for c in Cs) + " |")
print("|---|---|" + "---|" * len(Cs))
res = {}
for env, f, right in files:
    vm, vs, vn = summ(runs(env, None, None), env)
    cells = []
    for c in Cs:
        m, s, n = summ(runs(env, f, c), env)
        res[(f, c)] = (m, s, n, vm)
        cells.append("–" if m is None else f"{m/1e3:.1f}k, {s}/{n}" + ("" if right or vm is None else f" ({100*(m/vm-1):+.1f} %)"))
    print(f"| {f} | {vm/1e3:.1f}k, {vs}/{vn} | " + " | ".join(cells) + " |")
print()
for c in Cs:
    elig = all(res[(f, c)][1] >= res[(f, "0")][1] and res[(f, c)][0] is not None and res[(f, c)][0] <= 1.05 * res[(f, "0")][0]
               for _, f, right in files if right)
    worst = max(100 * (res[(f, c)][0] / res[(f, c)][3] - 1) for _, f, right in files if not right if res[(f, c)][0] is not None)
    unsolved = sum(res[(f, c)][2] - res[(f, c)][1] for _, f, _r in files)
    print(f"C={c}: eligible={elig} worst_cost={worst:+.1f}% unsolved={unsolved} runs={sum(res[(f, c)][2] for _, f, _r in files)}")
