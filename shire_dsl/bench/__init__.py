"""Reproduce the paper's Tables I and II over many seeds: the grid, executors, tables, plots."""

from shire_dsl.bench.grid import PAPER_ROWS, VARIANTS, GridPlan, Row, RunSpec, plan_grid
from shire_dsl.bench.runner import run_grid, write_outputs

__all__ = ["PAPER_ROWS", "VARIANTS", "GridPlan", "Row", "RunSpec", "plan_grid", "run_grid",
           "write_outputs"]
