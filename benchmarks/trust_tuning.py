"""Trust-kind tuning runs on the tuning seeds (never the report seeds 0-9), one at a time.

    python benchmarks/trust_tuning.py run --out DIR --env CartPole-v1 --files F.intuit ... \
        --kinds off advantage gated --seeds 100 101 ...     # appends to DIR/runs.jsonl
    python benchmarks/trust_tuning.py run --out DIR --env CartPole-v1 --vanilla --seeds ...
    python benchmarks/trust_tuning.py table DIR             # median steps and solved counts

Each run is ``shire train --env ENV --seed S --steps BUDGET --stop-on-solve --set
final_eval_episodes=0`` plus the grid's overrides for the env (shire_dsl.bench.grid
GRID_OVERRIDES) and ``--intuition FILE --set intuition_trust=KIND``. A run already in
runs.jsonl is skipped; a killed one starts again from scratch. Only runs.jsonl is meant to be
committed (the run folders are not).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from shire_dsl.bench.grid import GRID_OVERRIDES

BUDGETS = {"CartPole-v1": 50_000, "MountainCar-v0": 510_000, "LunarLander-v3": 500_000,
           "Taxi-v4": 2_380_000}  # Taxi: its preset's budget


def command(env: str, seed: int, file: str | None, kind: str | None, run_dir: Path,
            extra: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "shire_dsl", "train", "--env", env, "--seed", str(seed),
           "--steps", str(BUDGETS[env]), "--stop-on-solve", "--out", str(run_dir), "-q",
           "--set", "final_eval_episodes=0"]
    for o in GRID_OVERRIDES.get(env, ()):
        cmd += ["--set", o]
    if file is not None:
        cmd += ["--intuition", file]
    if kind is not None:
        cmd += ["--set", f"intuition_trust={kind}"]
    for o in extra:
        cmd += ["--set", o]
    return cmd


def _done(path: Path) -> set[str]:
    if not path.exists():
        return set()
    return {json.loads(line)["key"] for line in path.read_text().splitlines() if line.strip()}


def run(args: argparse.Namespace) -> None:
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    log = out / "runs.jsonl"
    files = [None] if args.vanilla else args.files
    kinds = [None] if args.vanilla else args.kinds
    tag = ",".join(args.set)
    for seed in args.seeds:  # seed-major: a partial queue still covers every setting
        for file in files:
            for kind in kinds:
                name = "vanilla" if file is None else Path(file).stem
                key = f"{args.env}|{name}|{kind or '-'}|{tag}|{seed}"
                if key in _done(log):
                    continue
                run_dir = out / "runs" / key.replace("|", "__").replace("=", "-").replace(",", "+")
                if run_dir.exists():  # a killed run: start it again (a resume would not
                    shutil.rmtree(run_dir)  # replay the same episodes)
                cmd = command(args.env, seed, file, kind, run_dir, args.set)
                print(" ".join(cmd[1:]), flush=True)
                subprocess.run(cmd, check=True)
                res = json.loads((run_dir / "result.json").read_text())
                rec = {"key": key, "env": args.env, "file": name, "kind": kind, "set": tag,
                       "seed": seed, "solved": res["solved"], "steps": res["steps_to_solve"],
                       "total_steps": res["total_steps"]}
                with log.open("a") as f:
                    f.write(json.dumps(rec) + "\n")


def table(args: argparse.Namespace) -> None:
    recs = [json.loads(line) for line in (Path(args.dir) / "runs.jsonl").read_text().splitlines()
            if line.strip()]
    groups: dict[tuple, list[dict]] = {}
    for r in recs:
        groups.setdefault((r["env"], r["file"], r["kind"] or "-", r["set"]), []).append(r)
    print("| env | file | kind | settings | seeds | steps per seed (k; F: unsolved) | median | solved |")
    print("|---|---|---|---|---|---|---|---|")
    for (env, file, kind, tag), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["seed"])
        steps = [r["steps"] if r["solved"] else r["total_steps"] for r in rs]
        per = " ".join(f"{r['steps'] / 1e3:.1f}" if r["solved"] else "F" for r in rs)
        seeds = f"{rs[0]['seed']}-{rs[-1]['seed']}" if len(rs) > 1 else str(rs[0]["seed"])
        med = statistics.median(steps)
        print(f"| {env} | {file} | {kind} | {tag or '-'} | {seeds} | {per} | "
              f"{med / 1e3:.1f}k | {sum(r['solved'] for r in rs)}/{len(rs)} |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", required=True)
    r.add_argument("--env", default="CartPole-v1", choices=sorted(BUDGETS))
    r.add_argument("--files", nargs="*", default=[])
    r.add_argument("--kinds", nargs="*", default=["off", "advantage"])
    r.add_argument("--vanilla", action="store_true")
    r.add_argument("--seeds", nargs="+", type=int, required=True)
    r.add_argument("--set", nargs="*", default=[], help="extra KEY=VALUE train overrides")
    t = sub.add_parser("table")
    t.add_argument("dir")
    args = p.parse_args()
    if args.cmd == "run" and any(s < 100 for s in args.seeds):
        p.error("--seeds: tuning seeds only (100 and up); 0-9 are the report's")
    (run if args.cmd == "run" else table)(args)


if __name__ == "__main__":
    main()
