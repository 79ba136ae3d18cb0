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

COLORS = {"vanilla": "#444444", "shire": "#d1495b", "shire-detached": "#00798c"}


def _curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    path = run_dir / "metrics.csv"
    if not path.exists():
        return None
    steps, rets = [], []
    with open(path, newline="") as fh:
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

    panels = [r for r in rows if any(records_for(records, r, v)
                                     for v in ("vanilla", "shire", "shire-detached"))]
    if not panels:
        return None
    cols = min(3, len(panels))
    nrows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(5 * cols, 3.6 * nrows), squeeze=False)
    for ax, row in zip(axes.flat, panels, strict=False):
        for variant, color in COLORS.items():
            recs = records_for(records, row, variant)
            dirs = [Path(r["run_dir"]) for r in recs]
            if grid_dir is not None:  # relative run dirs live under the grid directory
                dirs = [d if d.is_absolute() else grid_dir / d for d in dirs]
            curves = [c for d in dirs if (c := _curve(d)) is not None]
            if not curves:
                continue
            budget = max(float(r["steps"]) for r in recs)
            grid = np.linspace(0, budget, points)
            # A run that stopped on solving holds its last value to the end of the budget.
            ys = np.stack([np.interp(grid, s, y, left=np.nan, right=y[-1]) for s, y in curves])
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # columns before a run's first row
                med = np.nanmedian(ys, axis=0)
                lo, hi = np.nanpercentile(ys, 25, axis=0), np.nanpercentile(ys, 75, axis=0)
            ax.plot(grid, med, color=color, label=f"{variant} (n={len(curves)})")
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
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
