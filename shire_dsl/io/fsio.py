"""Durable file writes, shared by every layer (this module imports nothing of ours).

Three primitives, and every file shire writes goes through one of them:

- :func:`write_atomic` replaces a whole file: the bytes go to a uniquely named temporary
  file in the target's directory, are flushed and fsynced, the temporary file is renamed
  over the target, and the directory is fsynced so the rename itself survives a crash.
  A reader (or a crash at any instant) sees the old file or the new one, never a mix.
- :func:`append_durable` adds bytes to the end of a log (``runs.jsonl``, ``failures.jsonl``)
  with one ``O_APPEND`` write and an fsync. If an earlier writer was killed mid-line, the
  new data starts on a fresh line, so a torn line never swallows a whole record.
- :class:`AppendFile` is the same append held open, fsynced when the caller says: for
  ``metrics.csv``, whose rows must be durable before the checkpoint that claims them, not
  one fsync per row (an fsync costs 0.3 to 7 ms on a busy disk, an update tens of ms).

:func:`save_figure` renders a matplotlib figure in memory and writes it with
:func:`write_atomic`.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import secrets
from pathlib import Path
from typing import Any

__all__ = ["AppendFile", "DamagedFile", "append_durable", "fsync_dir", "fsync_file", "save_figure",
           "write_atomic"]

# Filesystems that cannot fsync a directory say so with one of these; nothing is lost
# by skipping it there (the rename is as durable as that filesystem makes it).
_DIR_FSYNC_UNSUPPORTED = {errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EBADF}


class DamagedFile(ValueError):
    """A file shire wrote that cannot be read back: cut short (a killed copy, a full disk)
    or overwritten by something else. Its message is one line that names the file and says
    what to do; the CLI reports it with exit 2, whichever command read the file."""

    def __init__(self, path: str | os.PathLike[str], what: str, remedy: str) -> None:
        path = Path(path)
        size = path.stat().st_size if path.exists() else 0
        super().__init__(f"{path}: damaged or incomplete ({size:,} bytes that are not a whole "
                         f"{what}); {remedy}")
        self.path = path


def _as_bytes(data: bytes | str) -> bytes:
    return data.encode("utf-8") if isinstance(data, str) else bytes(data)


def _write_all(fd: int, payload: bytes) -> None:
    view = memoryview(payload)
    while view:
        view = view[os.write(fd, view):]


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """Fsync a directory, so that renames and new names inside it are on disk."""
    if os.name != "posix":  # Windows cannot open a directory; NTFS journals renames
        return
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in _DIR_FSYNC_UNSUPPORTED:
            raise
    finally:
        os.close(fd)


def fsync_file(path: str | os.PathLike[str]) -> None:
    """Fsync a file that something else (a library's writer) has written and closed."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _create_temp(target: Path) -> tuple[int, Path]:
    # Mode 0o666 lets the umask decide the permissions, as open(path, "w") would
    # (tempfile.mkstemp would make every written file 0o600).
    while True:
        tmp = target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0),
                         0o666)
        except FileExistsError:  # pragma: no cover - 32 random bits collided
            continue
        return fd, tmp


def write_atomic(path: str | os.PathLike[str], data: bytes | str) -> None:
    """Replace ``path`` with ``data`` (str is written as UTF-8) atomically and durably.

    An existing file keeps its permission bits. On any error the temporary file is
    removed and ``path`` is left as it was.
    """
    target = Path(path)
    payload = _as_bytes(data)
    fd, tmp = _create_temp(target)
    try:
        try:
            _write_all(fd, payload)
            os.fsync(fd)
        finally:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):  # a new file keeps the umask's mode
            os.chmod(tmp, target.stat().st_mode & 0o7777)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(target.parent)


class AppendFile:
    """An append-only file held open, for a log written often whose durability point is
    elsewhere (metrics rows, made durable just before the checkpoint that claims them).

    Each :meth:`append` is one ``O_APPEND`` write, so a killed process leaves whole lines
    (the kernel has them); :meth:`sync` fsyncs everything appended so far, and the
    directory too if the file was new; :meth:`close` syncs, then closes. If the file did
    not end in a newline (a writer was killed mid-line), the first append starts with one.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT
                           | getattr(os, "O_BINARY", 0), 0o666)
        try:
            size = os.fstat(self._fd).st_size
            self._new = size == 0  # its name may not be durable yet
            self._prefix = b""
            if size:
                os.lseek(self._fd, size - 1, os.SEEK_SET)  # reading only: writes append
                if os.read(self._fd, 1) != b"\n":
                    self._prefix = b"\n"
        except BaseException:
            os.close(self._fd)
            raise

    def append(self, data: bytes | str) -> None:
        _write_all(self._fd, self._prefix + _as_bytes(data))
        self._prefix = b""

    def sync(self) -> None:
        os.fsync(self._fd)
        if self._new:
            fsync_dir(self.path.parent)
            self._new = False

    def close(self) -> None:
        if self._fd < 0:
            return
        try:
            self.sync()
        finally:
            os.close(self._fd)
            self._fd = -1

    def __del__(self) -> None:  # not closed by its owner: release the descriptor, no fsync
        if getattr(self, "_fd", -1) >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> AppendFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def save_figure(fig: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> None:
    """A matplotlib figure written to ``path`` through :func:`write_atomic`: rendered in
    memory (in the format the suffix names, as ``savefig`` would pick), then put in place,
    so a killed process never leaves half an image where a complete one was."""
    target = Path(path)
    fmt = target.suffix.lstrip(".").lower() or "png"
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, **savefig_kwargs)
    write_atomic(target, buf.getvalue())


def append_durable(path: str | os.PathLike[str], data: bytes | str) -> None:
    """Append ``data`` to ``path`` (created if missing) in one write, then fsync: for a
    record that must be on disk before anything else happens (a ``runs.jsonl`` line).

    If the file does not end in a newline (a writer was killed mid-line), a newline is
    written first, so the torn line stays one bad line and ``data`` starts whole.
    """
    with AppendFile(path) as log:
        log.append(data)
