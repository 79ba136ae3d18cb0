"""Reproduce the paper's Tables I and II over many seeds: the grid, executors, tables, plots.

Re-exports only. Names load on first use (PEP 562), so that the CLI, which reads the grid's
row keys to build its parser, does not import the runner, its tables and its plots."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_WHERE = {
    "PAPER_ROWS": "shire_dsl.bench.grid",
    "VARIANTS": "shire_dsl.bench.grid",
    "GridPlan": "shire_dsl.bench.grid",
    "Row": "shire_dsl.bench.grid",
    "RunSpec": "shire_dsl.bench.grid",
    "plan_grid": "shire_dsl.bench.grid",
    "run_grid": "shire_dsl.bench.runner",
    "write_outputs": "shire_dsl.bench.runner",
}

__all__ = ["PAPER_ROWS", "VARIANTS", "GridPlan", "Row", "RunSpec", "plan_grid", "run_grid",
           "write_outputs"]

if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.bench.grid import PAPER_ROWS, VARIANTS, GridPlan, Row, RunSpec, plan_grid
    from shire_dsl.bench.runner import run_grid, write_outputs


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'shire_dsl.bench' has no attribute {name!r}")
    return getattr(importlib.import_module(where), name)
