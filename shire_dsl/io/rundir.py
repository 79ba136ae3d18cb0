"""A run directory's layout: the file names and where to find them (no torch, so that the
commands that only look at a run, and the checker's CLI, start without it).

Layout::

    RUN/config.toml      the resolved config (re-run it with --config)
    RUN/metrics.csv      one row per update
    RUN/trust.csv        per update, the trust of every evidence row (runs with trust)
    RUN/guide.csv        per update, the guide's own columns (guide/mechanism.py ``labels``)
    RUN/result.json      solved or not, steps and seconds to solve, final evaluation
    RUN/checkpoint.pt    the latest checkpoint, replaced atomically
    RUN/tb/              TensorBoard logs, when enabled
    RUN.log              the console output, beside RUN (runs a grid starts)

A committed grid keeps ``metrics.csv`` and ``trust.csv`` as ``.gz`` (``shire bench
--pack``); :func:`log_path` finds whichever is there. These names are defined here only;
:mod:`shire_dsl.io.runlog` writes and reads the files.
"""

from __future__ import annotations

from pathlib import Path

CONFIG_FILE = "config.toml"
METRICS_FILE = "metrics.csv"
TRUST_FILE = "trust.csv"  # per update: the trust of every evidence row (runs with trust)
GUIDE_FILE = "guide.csv"  # per update: the guide's mechanisms' columns (e.g. per-row overrules)
RESULT_FILE = "result.json"
CHECKPOINT_FILE = "checkpoint.pt"
BEST_FILE = "best.pt"  # the best confirmed greedy policy (ppo/solve.py's GreedyCheck)
PACKED_SUFFIX = ".gz"  # metrics.csv / trust.csv as a packed grid keeps them


def log_path(run_dir: str | Path, name: str) -> Path:
    """RUN/NAME, or RUN/NAME.gz where only the packed copy is there."""
    plain = Path(run_dir) / name
    packed = plain.with_name(name + PACKED_SUFFIX)
    return packed if not plain.exists() and packed.exists() else plain


def read_log(run_dir: str | Path, name: str) -> str | None:
    """The text of RUN/NAME (or its packed copy), None if neither is there."""
    path = log_path(run_dir, name)
    if not path.exists():
        return None
    if path.suffix == PACKED_SUFFIX:
        import gzip

        return gzip.decompress(path.read_bytes()).decode("utf-8")
    return path.read_text(encoding="utf-8")


def console_log(run_dir: str | Path) -> Path:
    """Where a grid writes a run's console output: RUN.log, beside the run directory."""
    run_dir = Path(run_dir)
    return run_dir.parent / f"{run_dir.name}.log"
