"""Children started from threads: own session, nothing run before exec, dead with the parent."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from shire_dsl import watchdog

pytestmark = pytest.mark.skipif(os.name != "posix", reason="sessions and pipes are POSIX")

ROOT = Path(__file__).resolve().parents[2]

# A child that installs the watchdog as `python -m shire_dsl` does, reports, then sleeps.
CHILD = textwrap.dedent("""
    import os, sys, time
    from shire_dsl.watchdog import PARENT_FD_ENV, watch_parent_from_env
    had_fd = PARENT_FD_ENV in os.environ
    watch_parent_from_env()
    # one write(2) per line: the children share the parent's pipe, and print() under
    # PYTHONUNBUFFERED issues a write per item, which other children's lines can split
    line = f"{os.getpid()} {os.getsid(0)} {int(had_fd)} {int(PARENT_FD_ENV in os.environ)}\\n"
    os.write(1, line.encode())
    time.sleep(120)
""")

# A parent that starts children from several threads at once, then waits forever.
PARENT = textwrap.dedent("""
    import sys, threading, time
    from shire_dsl.watchdog import run_watched
    cmd = [sys.executable, "-c", sys.argv[1]]
    for _ in range(int(sys.argv[2])):
        threading.Thread(target=run_watched, args=(cmd,), kwargs={"stdout": sys.stdout},
                         daemon=True).start()
    time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead; it waits only for init to reap it.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return not Path("/proc").is_dir()


def _start_parent(children: int) -> tuple[subprocess.Popen, list[list[int]]]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen([sys.executable, "-c", PARENT, CHILD, str(children)],
                              stdout=subprocess.PIPE, text=True, env=env)
    rows = [[int(x) for x in parent.stdout.readline().split()] for _ in range(children)]
    return parent, rows


def test_a_killed_parent_takes_every_child_with_it():
    parent, rows = _start_parent(children=4)
    try:
        pids = [r[0] for r in rows]
        assert all(sid == pid for pid, sid, _had, _left in rows)  # each leads its own session
        assert all(had == 1 and left == 0 for _p, _s, had, left in rows)  # fd given, not passed on
        assert all(_alive(p) for p in pids)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(p) for p in pids)
    finally:
        for p in rows:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p[0], signal.SIGKILL)
        parent.kill()


def test_run_watched_returns_the_exit_status_and_closes_its_pipe():
    before = len(os.listdir("/proc/self/fd")) if Path("/proc/self/fd").is_dir() else None
    assert watchdog.run_watched([sys.executable, "-c", "import sys; sys.exit(7)"]) == 7
    assert watchdog.run_watched([sys.executable, "-c", "pass"]) == 0
    if before is not None:
        assert len(os.listdir("/proc/self/fd")) == before  # no descriptor leaked
    assert not watchdog._live


def test_kill_children_stops_a_running_child_and_its_group():
    code: list[int] = []
    t = threading.Thread(target=lambda: code.append(
        watchdog.run_watched([sys.executable, "-c", "import time; time.sleep(60)"])))
    t.start()
    deadline = time.monotonic() + 10
    while not watchdog._live and time.monotonic() < deadline:
        time.sleep(0.01)
    watchdog.kill_children()
    t.join(10)
    assert code == [-signal.SIGKILL]


def test_without_the_variable_the_watchdog_is_a_no_op(monkeypatch):
    monkeypatch.delenv(watchdog.PARENT_FD_ENV, raising=False)
    watchdog.watch_parent_from_env()
    monkeypatch.setenv(watchdog.PARENT_FD_ENV, "not a number")
    watchdog.watch_parent_from_env()
    assert watchdog.PARENT_FD_ENV not in os.environ
    before = threading.active_count()
    with open(os.devnull) as fh:  # a descriptor, but not a pipe: not ours to watch
        monkeypatch.setenv(watchdog.PARENT_FD_ENV, str(fh.fileno()))
        watchdog.watch_parent_from_env()
    assert threading.active_count() == before


def test_no_pre_exec_hook_in_the_package():
    hits = subprocess.run(["git", "grep", "-n", "preexec_fn", "--", "shire_dsl/"], cwd=ROOT,
                          capture_output=True, text=True)
    if hits.returncode not in (0, 1):
        pytest.skip("not a git checkout")
    assert hits.stdout == ""


def _children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_shire_train_child_dies_with_its_grid(tmp_path):
    # The real path: `python -m shire_dsl train` installs the watchdog before anything else.
    train = [sys.executable, "-m", "shire_dsl", "train", "--env", "CartPole-v1", "--steps",
             "100000000", "--out", str(tmp_path / "run"), "-q"]
    script = textwrap.dedent("""
        import json, sys, threading, time
        from shire_dsl.watchdog import run_watched
        threading.Thread(target=run_watched, args=(json.loads(sys.argv[1]),), daemon=True).start()
        time.sleep(120)
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen([sys.executable, "-c", script, json.dumps(train)], env=env)
    children: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "run" / "metrics.csv").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        children = _children_of(parent.pid)
        assert len(children) == 1 and _alive(children[0])
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 10
        while _alive(children[0]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(children[0])
    finally:
        parent.kill()
        for pid in children:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_the_overhead_benchmark_ships_in_the_package():
    # shire bench runs it as a module: found after a plain install, no walk up the tree
    import importlib.util
    import inspect

    from shire_dsl.cli import bench_cmds

    assert importlib.util.find_spec("shire_dsl.bench.overhead") is not None
    assert '"benchmarks"' not in inspect.getsource(bench_cmds)
