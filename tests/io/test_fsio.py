"""The one atomic-write helper and the durable append every writer uses."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest

from shire_dsl.io import fsio


def _leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.endswith(".tmp"))


def test_write_atomic_creates_and_replaces(tmp_path: Path):
    path = tmp_path / "result.json"
    fsio.write_atomic(path, "first ünïcode\n")
    assert path.read_text(encoding="utf-8") == "first ünïcode\n"
    fsio.write_atomic(path, b"\x00second")
    assert path.read_bytes() == b"\x00second"
    assert _leftovers(tmp_path) == []


def test_write_atomic_keeps_the_mode_of_an_existing_file(tmp_path: Path):
    path = tmp_path / "x.intuit"
    path.write_text("old")
    os.chmod(path, 0o640)
    fsio.write_atomic(path, "new")
    assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_a_new_file_gets_the_umask_not_0600(tmp_path: Path):
    old = os.umask(0o022)
    try:
        fsio.write_atomic(tmp_path / "new.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o644


def test_a_failed_rename_leaves_the_old_file_and_no_temp(tmp_path: Path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"old")

    def boom(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(fsio.os, "replace", boom)
    with pytest.raises(OSError, match="disk on fire"):
        fsio.write_atomic(path, b"new")
    assert path.read_bytes() == b"old"
    assert _leftovers(tmp_path) == []


def test_the_data_and_the_directory_are_fsynced_before_and_after_the_rename(tmp_path, monkeypatch):
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(fsio.os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd)))
    monkeypatch.setattr(fsio.os, "replace",
                        lambda a, b: (events.append("rename"), real_replace(a, b)))
    dirs: list[Path] = []
    real_dir = fsio.fsync_dir
    monkeypatch.setattr(fsio, "fsync_dir", lambda p: (dirs.append(Path(p)), real_dir(p)))
    fsio.write_atomic(tmp_path / "a", b"data")
    assert events == ["fsync", "rename", "fsync"]  # file, rename, then the directory
    assert dirs == [tmp_path]


def test_temp_names_are_unique_so_concurrent_writers_never_collide(tmp_path: Path):
    path = tmp_path / "metrics.csv"
    payloads = [f"writer {i}\n".encode() * 1000 for i in range(8)]
    errors: list[BaseException] = []

    def write(data: bytes) -> None:
        try:
            for _ in range(20):
                fsio.write_atomic(path, data)
        except BaseException as exc:  # pragma: no cover - the failure being tested for
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(p,)) for p in payloads]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert path.read_bytes() in payloads  # one writer's whole file, never a mix
    assert _leftovers(tmp_path) == []


def test_append_durable_creates_appends_and_repairs_a_torn_line(tmp_path: Path):
    path = tmp_path / "runs.jsonl"
    fsio.append_durable(path, '{"key": "a"}\n')
    fsio.append_durable(path, b'{"key": "b"}\n')
    assert path.read_text().splitlines() == ['{"key": "a"}', '{"key": "b"}']
    with open(path, "a") as fh:
        fh.write('{"key": "c", "v')  # a writer killed mid-line
    fsio.append_durable(path, '{"key": "d"}\n')
    assert path.read_text().splitlines() == ['{"key": "a"}', '{"key": "b"}', '{"key": "c", "v',
                                             '{"key": "d"}']


def test_append_durable_fsyncs_every_append(tmp_path: Path, monkeypatch):
    synced: list[int] = []
    real = os.fsync
    monkeypatch.setattr(fsio.os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    monkeypatch.setattr(fsio, "fsync_dir", lambda p: None)
    for i in range(3):
        fsio.append_durable(tmp_path / "log", f"{i}\n")
    assert len(synced) == 3


def test_fsync_file_and_dir(tmp_path: Path):
    (tmp_path / "f").write_text("x")
    fsio.fsync_file(tmp_path / "f")
    fsio.fsync_dir(tmp_path)
    with pytest.raises(FileNotFoundError):
        fsio.fsync_file(tmp_path / "missing")


def test_append_file_writes_whole_lines_and_fsyncs_only_when_asked(tmp_path: Path, monkeypatch):
    path = tmp_path / "metrics.csv"
    path.write_text("update,x\n1,0.5\n2,0.")  # the last row torn by a kill
    synced: list[int] = []
    real = os.fsync
    monkeypatch.setattr(fsio.os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    log = fsio.AppendFile(path)
    log.append("3,0.25\n")
    log.append(b"4,0.125\n")
    assert synced == []  # appends are plain writes, visible at once
    assert path.read_text().splitlines() == ["update,x", "1,0.5", "2,0.", "3,0.25", "4,0.125"]
    log.sync()
    assert len(synced) == 1
    log.close()
    log.close()  # idempotent
    assert len(synced) == 2  # close syncs


def test_a_new_append_file_makes_its_name_durable_once(tmp_path: Path, monkeypatch):
    dirs: list[Path] = []
    monkeypatch.setattr(fsio, "fsync_dir", lambda p: dirs.append(Path(p)))
    with fsio.AppendFile(tmp_path / "new.csv") as log:
        log.append("a\n")
        log.sync()
        log.append("b\n")
    assert dirs == [tmp_path]
    assert (tmp_path / "new.csv").read_text() == "a\nb\n"


def test_save_figure_renders_in_memory_and_replaces_atomically(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = tmp_path / "plot.png"
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    fsio.save_figure(fig, out, dpi=50)
    first = out.read_bytes()
    assert first.startswith(b"\x89PNG\r\n\x1a\n")

    class Broken:  # a figure whose rendering fails half-way
        def savefig(self, buf, **_):
            buf.write(b"\x89PNG half")
            raise RuntimeError("renderer died")

    with pytest.raises(RuntimeError):
        fsio.save_figure(Broken(), out)
    assert out.read_bytes() == first  # the complete image is still there
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]  # no temp file left
    fsio.save_figure(fig, tmp_path / "plot.svg")
    assert (tmp_path / "plot.svg").read_text().lstrip().startswith("<?xml")
    plt.close(fig)
