"""Reproduce the paper's Tables I and II over many seeds: the grid, executors, tables, plots.

Re-exports only. Names load on first use (PEP 562), so that the CLI, which reads the grid's
row keys to build its parser, does not import the runner, its tables and its plots."""

from __future__ import annotations

from typing import TYPE_CHECKING

from shire_dsl._lazy import lazy_exports

_WHERE = {
    "PAPER_ROWS": ".grid",
    "VARIANTS": ".grid",
    "GridPlan": ".grid",
    "Row": ".grid",
    "RunSpec": ".grid",
    "plan_grid": ".grid",
    "run_grid": ".runner",
    "write_outputs": ".runner",
}

__all__ = ["PAPER_ROWS", "VARIANTS", "GridPlan", "Row", "RunSpec", "plan_grid", "run_grid",
           "write_outputs"]

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.bench.grid import PAPER_ROWS, VARIANTS, GridPlan, Row, RunSpec, plan_grid
    from shire_dsl.bench.runner import run_grid, write_outputs


__getattr__ = lazy_exports(__name__, _WHERE)
