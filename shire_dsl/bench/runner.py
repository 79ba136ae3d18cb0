"""Drive a grid: skip what is recorded, run the rest, record each finished run, show progress,
then write the tables and the learning curves."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from shire_dsl.bench.executors import LocalExecutor, Outcome, RayExecutor
from shire_dsl.bench.grid import (
    ALL_ROWS,
    PAPER_ROWS,
    GridPlan,
    append_record,
    read_records,
    record_from_result,
)
from shire_dsl.bench.plots import learning_curves
from shire_dsl.bench.tables import table1, table2
from shire_dsl.io import rundir
from shire_dsl.io.fsio import append_durable, write_atomic


class GridProgress:
    """``grid: 3/12 done, 2 running, 0 failed, ETA 14m`` — one live line on a terminal,
    a plain line per event otherwise."""

    def __init__(self, total: int, skipped: int, workers: int, stream: TextIO | None = None):
        self.total, self.done, self.failed, self.running = total, skipped, 0, 0
        self.workers = max(1, workers)
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.monotonic()
        self.finished_this_session = 0
        self._last = 0.0

    def eta(self) -> str:
        left = self.total - self.done - self.failed
        if not self.finished_this_session or left <= 0:
            return "?" if left > 0 else "0s"
        # Elapsed time per finished run already reflects the pool's parallelism.
        per_run = (time.monotonic() - self.start) / self.finished_this_session
        return _duration(per_run * left)

    def line(self) -> str:
        return (f"grid: {self.done}/{self.total} done, {self.running} running, "
                f"{self.failed} failed, ETA {self.eta()}")

    def show(self, event: str = "", force: bool = False) -> None:
        now = time.monotonic()
        if self.tty:
            if force or now - self._last > 0.5:
                self.stream.write("\r\033[K" + self.line())
                self.stream.flush()
                self._last = now
            if event:
                self.stream.write("\r\033[K" + event + "\n" + self.line())
                self.stream.flush()
        elif event:
            self.stream.write(f"{event}  [{self.line()}]\n")
            self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()


def _duration(seconds: float) -> str:
    seconds = int(seconds)
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    if seconds >= 60:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds}s"


def run_grid(plan: GridPlan, executor: LocalExecutor | RayExecutor,
             stream: TextIO | None = None) -> dict[str, int]:
    """Run every unrecorded cell; returns counts of done / failed / skipped."""
    plan.out.mkdir(parents=True, exist_ok=True)
    done = read_records(plan.records_path)
    todo = [(s, plan.runs_dir / s.key) for s in plan.runs if s.key not in done]
    skipped = len(plan.runs) - len(todo)
    progress = GridProgress(len(plan.runs), skipped, executor.workers, stream)
    if skipped:
        progress.show(f"skipping {skipped} finished run(s) recorded in {plan.records_path}")
    failures = 0
    submitted = 0
    for item in executor.run(todo):
        if isinstance(item, tuple):
            if item[0] == "started":
                submitted += 1
            progress.running = min(submitted - progress.finished_this_session - failures,
                                   executor.workers)
            progress.show()
            continue
        outcome: Outcome = item
        if outcome.ok and outcome.result is not None:
            append_record(plan.records_path,
                          record_from_result(outcome.spec, outcome.run_dir, outcome.result,
                                             plan.out))
            progress.done += 1
            progress.finished_this_session += 1
            r = outcome.result
            what = (f"solved at {r.get('steps_to_solve')} steps" if r.get("solved")
                    else f"not solved in {r.get('total_steps')} steps")
            if r.get("greedy_solved") is not None:  # the greedy check, the protocol of record
                what += (f"; greedy check solved at {r.get('greedy_steps_to_solve')}"
                         if r["greedy_solved"] else "; greedy check not solved")
            event = f"done {outcome.spec.key}: {what} ({_duration(outcome.seconds)})"
        else:
            failures += 1
            progress.failed += 1
            _log_failure(plan.out, outcome)
            event = f"FAILED {outcome.spec.key}: {(outcome.error or '').splitlines()[0]}"
        progress.running = min(submitted - progress.finished_this_session - failures,
                               executor.workers)
        progress.show(event, force=True)
    progress.close()
    return {"done": progress.done - skipped, "failed": failures, "skipped": skipped}


def _log_failure(out: Path, outcome: Outcome) -> None:
    rec = {"key": outcome.spec.key, "error": outcome.error, "run_dir": str(outcome.run_dir),
           "at": time.strftime("%Y-%m-%dT%H:%M:%S")}
    append_durable(out / "failures.jsonl", json.dumps(rec) + "\n")


def write_outputs(plan: GridPlan, overhead: dict[str, float] | None) -> list[Path]:
    """table1.md, table2.md and learning_curves.png from what runs.jsonl holds: every paper
    row with records, not only this invocation's rows (a grid can be grown row by row)."""
    records = list(read_records(plan.records_path).values())
    rows = [r for r in ALL_ROWS if r in plan.rows or any(
        r.label in rec.get("rows", ()) for rec in records)]
    written = []
    t1 = plan.out / "table1.md"
    _write(t1, "# Table I: steps and minutes to solve\n\n" + table1(records, rows))
    written.append(t1)
    if overhead is not None:
        t2 = plan.out / "table2.md"
        _write(t2, "# Table II: overhead of the intuition loss per sample\n\n"
               + table2(overhead, PAPER_ROWS))  # overhead needs no runs: every row
        written.append(t2)
    png = learning_curves(records, rows, plan.out / "learning_curves.png", plan.out)
    if png is not None:
        written.append(png)
    return written


def _write(path: Path, text: str) -> None:
    write_atomic(path, text)


def load_overhead(path: Path) -> dict[str, float] | None:
    """Per-intuition µs/sample at batch 2048 from ``python -m shire_dsl.bench.overhead --json``."""
    if not path.exists():
        return None
    data: Any = json.loads(path.read_text())
    if isinstance(data, dict) and "ours_us_per_sample" in data:
        data = data["ours_us_per_sample"]
    return {str(k): float(v) for k, v in data.items() if isinstance(v, int | float)}


# A packed metrics file keeps at most this many update rows, evenly spaced, and the last:
# twice the 100 points the learning curves are drawn at (it was 400; packing again thins
# a run packed with more).
PACKED_ROWS = 200


def _round_csv(text: str, digits: int = 7, max_rows: int = PACKED_ROWS) -> str:
    """A metrics CSV for committing: every float at ``digits`` significant digits (integers
    as they are) and at most ``max_rows`` update rows, evenly spaced, the last kept; the
    learning curves are drawn at 100 points and need no more."""
    def fmt(cell: str) -> str:
        if not cell or cell.lstrip("-").isdigit():
            return cell
        try:
            return f"{float(cell):.{digits}g}"
        except ValueError:
            return cell

    lines = text.splitlines()
    if not lines:
        return text
    rows = lines[1:]
    if len(rows) > max_rows:
        step = len(rows) / max_rows
        keep = sorted({int(i * step) for i in range(max_rows)} | {len(rows) - 1})
        rows = [rows[i] for i in keep]
    body = [",".join(fmt(c) for c in line.split(",")) for line in rows]
    return "\n".join([lines[0], *body]) + "\n"


def pack_grid(out: Path) -> tuple[int, int]:
    """Make a grid directory fit for committing: each recorded run keeps its config and
    result, its metrics, trust and guide logs as metrics.csv.gz, trust.csv.gz and
    guide.csv.gz (floats at 7 significant digits, at most PACKED_ROWS updates; what the plots
    read; a run packed before, with more rows, is thinned to that), and no checkpoint (nor
    best.pt) nor console log (``runs/<key>.log``: what it says of a finished run is in its
    result.json and metrics). Paths inside the checkout (the working directory) are written
    relative to it in config.toml and result.json (as runs.jsonl names the intuition), so
    a committed grid names no machine's folders. Returns (runs packed, bytes removed). Runs
    not recorded are left alone (they may still be running)."""
    import gzip

    records = read_records(out / "runs.jsonl")
    root = str(Path.cwd().resolve()) + "/"
    packed = removed = 0
    for rec in records.values():
        d = Path(rec["run_dir"])
        d = d if d.is_absolute() else out / d
        for name in (rundir.CONFIG_FILE, rundir.RESULT_FILE):
            f = d / name
            if f.exists() and root in (text := f.read_text(encoding="utf-8")):
                write_atomic(f, text.replace(root, "").encode())
        for log in (d / rundir.METRICS_FILE, d / rundir.TRUST_FILE, d / rundir.GUIDE_FILE):
            gz = log.with_name(log.name + rundir.PACKED_SUFFIX)
            if log.exists():
                text = _round_csv(log.read_text(encoding="utf-8"))
                write_atomic(gz, gzip.compress(text.encode(), mtime=0))
                removed += log.stat().st_size
                log.unlink()
            elif gz.exists():  # packed before: thinned again if PACKED_ROWS has come down
                before = gzip.decompress(gz.read_bytes()).decode()
                if (text := _round_csv(before)) != before:
                    size = gz.stat().st_size
                    write_atomic(gz, gzip.compress(text.encode(), mtime=0))
                    removed += size - gz.stat().st_size
        for extra in (d / rundir.CHECKPOINT_FILE, d / rundir.BEST_FILE, rundir.console_log(d)):
            if extra.exists():
                removed += extra.stat().st_size
                extra.unlink()
        packed += 1
    return packed, removed
