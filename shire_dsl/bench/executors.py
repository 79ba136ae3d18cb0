"""Where grid runs execute: a local pool of processes, or a Ray cluster.

Both run the same function, :func:`execute_run`, which starts ``shire train`` in a child
process (resuming from the run directory's checkpoint when a previous grid was killed)
and returns the run's result. The driver alone writes ``runs.jsonl``.

Children are started from pool threads, so each is started by
:func:`shire_dsl.watchdog.run_watched`: nothing runs between fork and exec, the child gets
a session of its own, and it kills itself (and its env workers) as soon as this process
is gone, however it dies; an interrupted grid kills its children first.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shire_dsl.bench.grid import RunSpec
from shire_dsl.io import rundir
from shire_dsl.watchdog import kill_children, run_watched


@dataclass
class Outcome:
    spec: RunSpec
    run_dir: Path
    ok: bool
    result: dict[str, Any] | None
    error: str | None
    seconds: float


def execute_run(spec: RunSpec, run_dir: str | Path, log_tail: int = 2000) -> Outcome:
    """Run one grid cell to completion and read its ``result.json``."""
    run_dir = Path(run_dir)
    start = time.monotonic()
    result_path = run_dir / rundir.RESULT_FILE
    if result_path.exists():  # finished earlier, but the driver died before recording it
        return Outcome(spec, run_dir, True, json.loads(result_path.read_text()), None, 0.0)
    resume = (run_dir / rundir.CHECKPOINT_FILE).exists() and (run_dir / rundir.CONFIG_FILE).exists()
    if run_dir.exists() and not resume:
        shutil.rmtree(run_dir)  # started but no checkpoint yet: nothing worth keeping
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    log_path = rundir.console_log(run_dir)
    with open(log_path, "ab") as log:
        returncode = run_watched(spec.command(run_dir, resume=resume), stdout=log,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    seconds = time.monotonic() - start
    if returncode == 0 and result_path.exists():
        return Outcome(spec, run_dir, True, json.loads(result_path.read_text()), None, seconds)
    tail = log_path.read_text(errors="replace")[-log_tail:] if log_path.exists() else ""
    return Outcome(spec, run_dir, False, None,
                   f"exit status {returncode}; log {log_path}:\n{tail}", seconds)


class LocalExecutor:
    """A pool of threads, each waiting on one ``shire train`` child process."""

    name = "local"

    def __init__(self, workers: int):
        self.workers = max(1, workers)

    def run(self, jobs: list[tuple[RunSpec, Path]]) -> Iterator[Outcome | tuple[str, RunSpec]]:
        with ThreadPoolExecutor(max_workers=self.workers) as pool:
            pending: dict[Future, RunSpec] = {}
            queue = list(jobs)
            try:
                while queue or pending:
                    while queue and len(pending) < self.workers:
                        spec, run_dir = queue.pop(0)
                        pending[pool.submit(execute_run, spec, run_dir)] = spec
                        yield ("started", spec)
                    done, _ = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                    for fut in done:
                        spec = pending.pop(fut)
                        yield fut.result()
                    if not done:
                        yield ("tick", None)
            finally:
                if pending:  # interrupted (Ctrl-C reaches only our own process group):
                    for fut in pending:  # stop the children, or the pool waits for them
                        fut.cancel()
                    kill_children()


class RayExecutor:
    """Runs each grid cell as a Ray task (one CPU each). Run directories must be on a
    filesystem every node sees (the local disk, for a single-machine Ray instance)."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        import ray

        self.ray = ray
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if address:
                kwargs["address"] = address
            elif num_cpus:
                kwargs["num_cpus"] = num_cpus
            ray.init(**kwargs)
        self._remote = ray.remote(num_cpus=1, max_retries=0)(execute_run)

    @property
    def workers(self) -> int:
        return int(self.ray.cluster_resources().get("CPU", 1))

    def run(self, jobs: list[tuple[RunSpec, Path]]) -> Iterator[Outcome | tuple[str, RunSpec]]:
        refs = {}
        for spec, run_dir in jobs:
            refs[self._remote.remote(spec, str(run_dir))] = spec
            yield ("started", spec)
        while refs:
            done, _ = self.ray.wait(list(refs), num_returns=1, timeout=1.0)
            if not done:
                yield ("tick", None)
                continue
            for ref in done:
                spec = refs.pop(ref)
                try:
                    yield self.ray.get(ref)
                except Exception as exc:  # a task that died: report it as a failed run
                    yield Outcome(spec, Path(), False, None, f"ray task failed: {exc}", 0.0)

    def shutdown(self) -> None:
        self.ray.shutdown()


def make_executor(kind: str, workers: int, address: str | None) -> LocalExecutor | RayExecutor:
    if kind == "ray":
        return RayExecutor(address, num_cpus=workers)
    return LocalExecutor(workers)

