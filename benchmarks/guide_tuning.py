"""Guidance-mechanism tuning on the tuning seeds (100 and up), by the rule in
``benchmarks/results/guide_tuning/TUNING.md``; resumable, two runs at a time.

    python benchmarks/guide_tuning.py run --out DIR --env CartPole-v1 \
        --files intuitions/cartpole_angvel.intuit ... --arms hinge "prior beta 1 floor 0.1" \
        --seeds 100-119 --workers 2                  # appends each finished run to DIR/runs.jsonl
    python benchmarks/guide_tuning.py run --out DIR --env CartPole-v1 --vanilla --seeds 100-119
    python benchmarks/guide_tuning.py table DIR     # per teacher and arm: gain vs vanilla

Each run is ``shire train --env ENV --seed S --stop-on-solve --set final_eval_episodes=0
--set solve_stop=greedy`` (the env's preset budget) with ``--intuition FILE --set guide=ARM``.
A run already in runs.jsonl is skipped; a killed one starts again from scratch. Only
runs.jsonl is meant to be committed.

The table's steps are the greedy check's (the protocol of record), an unsolved run counting
as its budget; the gain is of medians against vanilla on the same seeds, with a paired BCa
95 % interval (seeds resampled together). The last line prints the rule's verdict inputs:
``arm=... min_gain_pct=... allwrong_gain_pct=... fewer_solved=...``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

VANILLA = "vanilla"
CONTROLS = ("cartpole_angvel_swapped", "mountaincar_against")  # all-wrong controls
# Each training's fixed settings: the protocol of record, stopped at the confirmed greedy solve.
FIXED = ("final_eval_episodes=0", "solve_stop=greedy")


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def key_of(env: str, file: str, arm: str, seed: int) -> str:
    return f"{env}|{file}|{arm}|{seed}"


def _done(path: Path) -> set[str]:
    if not path.exists():
        return set()
    return {json.loads(line)["key"] for line in path.read_text().splitlines() if line.strip()}


def _one(out: Path, env: str, file: str | None, arm: str, seed: int, full: bool = False) -> dict:
    name = VANILLA if file is None else Path(file).stem
    key = key_of(env, name, arm, seed) + ("|full" if full else "")
    run_dir = out / "runs" / (key.replace("|", "__").replace(" ", "_").replace("+", "p"))
    if run_dir.exists():  # a killed run: start again (a resume would not replay the episodes)
        shutil.rmtree(run_dir)
    cmd = [sys.executable, "-m", "shire_dsl", "train", "--env", env, "--seed", str(seed),
           "--out", str(run_dir), "-q", *(() if full else ("--stop-on-solve",))]
    for o in FIXED:
        cmd += ["--set", o]
    if file is not None:
        cmd += ["--intuition", file, "--set", f"guide={arm}"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    res = json.loads((run_dir / "result.json").read_text())
    return {"key": key, "env": env, "file": name, "arm": arm, "seed": seed,
            "greedy_solved": res["greedy_solved"], "greedy_steps": res["greedy_steps_to_solve"],
            "trigger_solved": res["solved"], "trigger_steps": res["steps_to_solve"],
            "total_steps": res["total_steps"], "budget": _budget(run_dir),
            "greedy_eval_steps": res["greedy_eval_steps"], "guide": res.get("guide"),
            "probe_steps": _probe_steps(res), "greedy_held": res.get("greedy_held"),
            "full_budget": full,
            # the greedy curve, for the plot (full-budget runs only: [steps, mean, confirmed])
            **({"greedy_history": res["greedy_history"]} if full else {})}


def _budget(run_dir: Path) -> int:
    import tomllib

    cfg = tomllib.loads((run_dir / "config.toml").read_text())
    size = cfg["num_envs"] * cfg["num_steps"]
    return -(-cfg["total_steps"] // size) * size


def _probe_steps(res: dict) -> int | None:
    trust = res.get("intuition_trust") or {}
    probe = trust.get("probe") if isinstance(trust, dict) else None
    return None if not probe else probe.get("steps")


def run(args: argparse.Namespace) -> None:
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    log = out / "runs.jsonl"
    done = _done(log)
    tail = "|full" if args.full_budget else ""
    jobs = []
    for seed in args.seeds:  # seed-major: a partial queue still covers every setting
        if args.vanilla:
            if key_of(args.env, VANILLA, "-", seed) + tail not in done:
                jobs.append((None, "-", seed))
            continue
        for file in args.files:
            for arm in args.arms:
                if key_of(args.env, Path(file).stem, arm, seed) + tail not in done:
                    jobs.append((file, arm, seed))
    print(f"{len(jobs)} runs to go", flush=True)

    def go(job):
        rec = _one(out, args.env, *job, full=args.full_budget)
        with log.open("a") as f:  # one line per run, appended whole
            f.write(json.dumps(rec) + "\n")
        print(f"{rec['key']}: greedy {rec['greedy_steps']} trigger {rec['trigger_steps']}",
              flush=True)

    with ThreadPoolExecutor(args.workers) as pool:
        for _ in pool.map(go, jobs):
            pass


def steps_of(rec: dict) -> float:
    """Greedy steps to solve; an unsolved run counts as its budget."""
    return float(rec["greedy_steps"]) if rec["greedy_solved"] else float(rec["budget"])


def paired_gain(base: list[float], new: list[float], n_boot: int = 5000
                ) -> tuple[float, float, float]:
    """Gain of medians (%) and its paired BCa 95 % interval (seeds resampled together)."""
    b, n = np.asarray(base), np.asarray(new)
    gain = float((np.median(b) - np.median(n)) / np.median(b) * 100)
    if len(b) < 3:
        return gain, math.nan, math.nan
    import warnings

    from scipy import stats

    def stat(x, y, axis=-1):
        mb = np.median(x, axis=axis)
        return (mb - np.median(y, axis=axis)) / mb * 100.0

    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap((b, n), stat, paired=True, vectorized=True, method=method,
                                  n_resamples=n_boot, rng=np.random.default_rng(0))
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(lo) and math.isfinite(hi):
            return gain, lo, hi
    return gain, math.nan, math.nan


def table(args: argparse.Namespace) -> None:
    recs = [json.loads(line) for line in (Path(args.dir) / "runs.jsonl").read_text().splitlines()
            if line.strip()]
    by: dict[tuple, dict[int, dict]] = {}
    held: dict[tuple, list[float]] = {}
    for r in recs:
        if r.get("full_budget"):  # the held-competence runs: their own summary below
            if r.get("greedy_held") is not None:
                held.setdefault((r["env"], r["file"], r["arm"]), []).append(r["greedy_held"])
            continue
        by.setdefault((r["env"], r["file"], r["arm"]), {})[r["seed"]] = r
    verdict: dict[str, dict] = {}
    # the runs stop at the greedy solve, so the trigger rarely fires: its columns only where it did
    trigger = any(r["trigger_solved"] for r in recs)
    print("| env | teacher | arm | seeds | median greedy steps | solved (vanilla) | gain [95 % CI] |"
          + (" median trigger steps | trigger solved |" if trigger else ""))
    print("|---|---|---|---|---|---|---|" + ("---|---|" if trigger else ""))
    for (env, file, arm), runs in sorted(by.items()):
        if file == VANILLA:
            continue
        van = by.get((env, VANILLA, "-"), {})
        seeds = sorted(set(runs) & set(van))
        if not seeds:
            continue
        b = [steps_of(van[s]) for s in seeds]
        n = [steps_of(runs[s]) for s in seeds]
        gain, lo, hi = paired_gain(b, n)
        solved = sum(runs[s]["greedy_solved"] for s in seeds)
        v_solved = sum(van[s]["greedy_solved"] for s in seeds)
        trig = [runs[s]["trigger_steps"] for s in seeds if runs[s]["trigger_solved"]]
        cells = (f" {np.median(trig) / 1e3 if trig else math.nan:.1f}k | {len(trig)}/{len(seeds)} |"
                 if trigger else "")
        print(f"| {env} | {file} | {arm} | {len(seeds)} | {np.median(n) / 1e3:.1f}k | "
              f"{solved}/{len(seeds)} ({v_solved}) | {gain:+.1f} % [{lo:+.1f}, {hi:+.1f}] |" + cells)
        v = verdict.setdefault(arm, {"gains": [], "allwrong": [], "fewer": 0})
        (v["allwrong"] if file in CONTROLS else v["gains"]).append(gain)
        v["fewer"] += int(solved < v_solved)
    for (env, file, arm), hs in sorted(held.items()):
        print(f"held: {env} {file} {arm!r}: after the first greedy solve, later checks at the "
              f"solved return: median {np.median(hs):.0%}, worst {min(hs):.0%} "
              f"({len(hs)} full-budget runs)")
    for arm, v in verdict.items():
        print(f"arm={arm!r} min_gain_pct={min(v['gains'], default=math.nan):.1f} "
              f"mean_gain_pct={np.mean(v['gains']) if v['gains'] else math.nan:.1f} "
              f"allwrong_gain_pct={min(v['allwrong'], default=math.nan):.1f} "
              f"fewer_solved={v['fewer']}")


def curves(args: argparse.Namespace) -> None:
    """The greedy check's return against training steps, median and IQR over the seeds of
    the full-budget runs, one panel per teacher: what the greedy policy does, beside the
    steps to solve (the first confirmed check)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [json.loads(line) for line in (Path(args.dir) / "runs.jsonl").read_text().splitlines()
            if line.strip()]
    full = [r for r in recs if r.get("full_budget") and r.get("greedy_history")]
    van = [r for r in full if r["file"] == VANILLA]
    files = sorted({r["file"] for r in full} - {VANILLA})
    fig, axes = plt.subplots(1, len(files), figsize=(4 * len(files), 3.2), sharey=True,
                             squeeze=False)
    for ax, file in zip(axes[0], files, strict=True):
        for label, group in (("vanilla", van),
                             *((arm, [r for r in full if r["file"] == file and r["arm"] == arm])
                               for arm in sorted({r["arm"] for r in full if r["file"] == file}))):
            if not group:
                continue
            steps = np.asarray([h[0] for h in group[0]["greedy_history"]], float)
            vals = np.asarray([[h[1] for h in r["greedy_history"]][:len(steps)] for r in group
                               if len(r["greedy_history"]) >= len(steps)], float)
            q1, med, q3 = np.percentile(vals, [25, 50, 75], axis=0)
            ax.plot(steps / 1e3, med, label=f"{label} ({len(vals)} seeds)")
            ax.fill_between(steps / 1e3, q1, q3, alpha=0.2)
        ax.set_title(file, fontsize=9)
        ax.set_xlabel("training steps (k)")
    axes[0][0].set_ylabel("greedy return (5 episodes)")
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", required=True)
    r.add_argument("--env", default="CartPole-v1")
    r.add_argument("--files", nargs="*", default=[])
    r.add_argument("--arms", nargs="*", default=["hinge"])
    r.add_argument("--vanilla", action="store_true")
    r.add_argument("--seeds", type=parse_seeds, required=True, help="e.g. 100-119")
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--full-budget", action="store_true",
                   help="train the whole budget (no --stop-on-solve): how the greedy competence "
                        "holds after the first solve (greedy_held)")
    t = sub.add_parser("table")
    t.add_argument("dir")
    c = sub.add_parser("curves")
    c.add_argument("dir")
    c.add_argument("--out", required=True, help="a .png file")
    args = p.parse_args()
    if args.cmd == "run" and any(s < 100 for s in args.seeds):
        p.error("--seeds: tuning seeds only (100 and up); 0-19 are the report's")
    {"run": run, "table": table, "curves": curves}[args.cmd](args)


if __name__ == "__main__":
    main()
