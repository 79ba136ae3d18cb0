"""Learning curves: median training return against steps, with an interquartile band."""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shire_dsl.bench.grid import Row
from shire_dsl.bench.tables import records_for
from shire_dsl.io import rundir
from shire_dsl.io.fsio import save_figure

COLORS = {"vanilla": "#444444", "shire": "#d1495b", "shire-notrust": "#edae49",
          "shire-detached": "#00798c"}
# Detached runs train exactly like vanilla (their loss term has no gradient), so their
# curve lies on vanilla's: dashes keep both visible.
STYLES = {"vanilla": "-", "shire": "-", "shire-notrust": "-", "shire-detached": "--"}


# A committed grid may keep its run folders as one archive (fewer files in git's tree).
RUNS_ARCHIVE = "runs.tar.gz"


class MissingRunError(FileNotFoundError):
    """A record's run directory (or its metrics) is not there: the plot would drop a run."""


def metrics_path(run_dir: Path) -> Path:
    """metrics.csv, or the metrics.csv.gz a committed grid keeps instead."""
    return rundir.log_path(run_dir, rundir.METRICS_FILE)


def _curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    path = metrics_path(run_dir)
    if not path.exists():
        archive = run_dir.parent.parent / RUNS_ARCHIVE
        hint = (f"this grid keeps its runs in {archive.name}: run `tar -xzf {archive.name}` in "
                f"{archive.parent} first" if archive.exists()
                else "restore the run directory or remove its record")
        raise MissingRunError(f"{path} does not exist: the grid's runs.jsonl records a run whose "
                              f"metrics are missing; {hint}")
    steps, rets = [], []
    import gzip

    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as fh:
        for row in csv.DictReader(fh):
            try:
                r = float(row["ep_return_mean"])
            except (KeyError, ValueError):
                continue
            if math.isfinite(r):
                steps.append(float(row["steps"]))
                rets.append(r)
    if not steps:
        return None
    return np.asarray(steps), np.asarray(rets)


def learning_curves(records: list[dict[str, Any]], rows: Sequence[Row], out: Path,
                    grid_dir: Path | None = None, points: int = 100) -> Path | None:
    """One panel per row, one line per variant; returns the PNG path (None if no data)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [r for r in rows if any(records_for(records, r, v) for v in COLORS)]
    if not panels:
        return None
    cols = min(3, len(panels))
    nrows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(5 * cols, 3.6 * nrows), squeeze=False)
    for ax, row in zip(axes.flat, panels, strict=False):
        for variant, color in COLORS.items():
            recs = records_for(records, row, variant)
            if not recs:
                continue
            budget = max(float(r["steps"]) for r in recs)
            grid = np.linspace(0, budget, points)
            ys = []
            for r in recs:
                d = Path(r["run_dir"])
                if grid_dir is not None and not d.is_absolute():  # relative to the grid dir
                    d = grid_dir / d
                c = _curve(d)
                if c is None:
                    continue
                # A run that stopped at its confirmed solve counts at the SSR from then on
                # (its evaluation reached it); an unsolved one holds its last value.
                tail = r["solved_reward"] if r.get("solved") and r.get("solved_reward") is not None \
                    else c[1][-1]
                ys.append(np.interp(grid, c[0], c[1], left=np.nan, right=tail))
            if not ys:
                continue
            curves = ys
            ys = np.stack(ys)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # columns before a run's first row
                med = np.nanmedian(ys, axis=0)
                lo, hi = np.nanpercentile(ys, 25, axis=0), np.nanpercentile(ys, 75, axis=0)
            ax.plot(grid, med, color=color, linestyle=STYLES[variant],
                    label=f"{variant} (n={len(curves)})")
            ax.fill_between(grid, lo, hi, color=color, alpha=0.2, linewidth=0)
        ssr = next((r.get("solved_reward") for r in records_for(records, row, "vanilla")
                    if r.get("solved_reward") is not None), None)
        if ssr is not None:
            ax.axhline(ssr, color="black", linestyle=":", linewidth=1)
        ax.set_title(row.label, fontsize=10)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("training return (median, IQR)")
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out
