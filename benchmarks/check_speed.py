"""Wall time of ``shire check intuitions/cartpole.intuit``: what an author waits for after
every edit. Each run is a fresh process of the installed console script.

One untimed run first writes what a user's installation has after its first check: the
modules' bytecode (this script lets the child write it even where PYTHONDONTWRITEBYTECODE
is set) and the built parser in the user's cache (shire_dsl.lang.parser). Then ``--runs``
timed runs; the last line is ``check_wall_s_median=<..> check_cpu_s_median=<..> runs=<n>
loadavg_1min=<..>``. On a busy machine the wall time is the CPU time stretched by the others'
share of the cores; the CPU time (user + system, of the child) is what an idle one needs.

Usage::

    python benchmarks/check_speed.py [--runs 9] [FILE]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", default=str(REPO / "intuitions" / "cartpole.intuit"))
    ap.add_argument("--runs", type=int, default=9)
    args = ap.parse_args()
    shire = shutil.which("shire") or str(Path(sys.executable).with_name("shire"))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    cmd = [shire, "check", args.file]
    subprocess.run(cmd, env=env, check=True, capture_output=True)  # warm-up, untimed
    times, cpus = [], []
    for _ in range(args.runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    for i, (t, c) in enumerate(zip(times, cpus, strict=True), 1):
        print(f"run {i}: {t:.3f} s wall, {c:.3f} s cpu")
    load = os.getloadavg()[0]
    print(f"check_wall_s_median={statistics.median(times):.3f} "
          f"check_cpu_s_median={statistics.median(cpus):.3f} runs={args.runs} loadavg_1min={load:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
