"""The server's side of the byte stream: LSP's base protocol framing, made robust.

pygls's own stdio loop goes deaf on a header block without a usable ``Content-Length`` (it
reads the body as the next header line), answers nothing to a JSON batch, to garbage JSON
or to a request whose params do not fit its method, and reads stdin on a thread that a
process exit waits for. This loop reads stdin on a daemon thread into a byte buffer and
answers every message it cannot hand to pygls with a JSON-RPC error:

- a header block without a usable ``Content-Length``: -32700 (id null); the body of unknown
  length is skipped up to the next ``Content-Length:`` header, so the stream recovers;
- a body that is not JSON: -32700 (id null);
- a JSON array (a batch, which LSP does not use): an array with one -32600 error per member;
- an object that is not a JSON-RPC 2.0 message: -32600 (its id, or null);
- a request whose params do not fit its method: -32602 (its id).

Everything else goes to pygls's ``JsonRPCProtocol.handle_message``, unchanged.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import re
import sys
import threading
from typing import Any, BinaryIO

from pygls.exceptions import JsonRpcException
from pygls.io_ import StdoutWriter

HEADER_END = b"\r\n\r\n"
_LENGTH = re.compile(rb"^content-length:[ \t]*([0-9]+)[ \t]*\r?$", re.I | re.M)
_NEXT_HEADER = re.compile(rb"content-length:", re.I)
PARSE_ERROR, INVALID_REQUEST, INVALID_PARAMS, INTERNAL_ERROR = -32700, -32600, -32602, -32603
CHUNK = 65536


class _Stream:
    """Bytes from a binary stream, read on a daemon thread (a process exit does not wait
    for a blocked read), handed to the event loop as they come."""

    def __init__(self, stdin: BinaryIO, loop: asyncio.AbstractEventLoop):
        self.buffer = b""
        self.eof = False
        self._chunks: asyncio.Queue[bytes] = asyncio.Queue()
        read = _reader(stdin)

        def pump() -> None:
            while True:
                try:
                    chunk = read(CHUNK)
                except (OSError, ValueError):
                    chunk = b""
                loop.call_soon_threadsafe(self._chunks.put_nowait, chunk)
                if not chunk:
                    return

        threading.Thread(target=pump, name="shire-lsp-stdin", daemon=True).start()

    async def more(self) -> bool:
        """Append the next chunk to ``buffer``; False at the end of the stream."""
        if self.eof:
            return False
        chunk = await self._chunks.get()
        self.eof = not chunk
        self.buffer += chunk
        return bool(chunk)

    async def until(self, pattern: re.Pattern[bytes] | bytes) -> int:
        """Read until ``pattern`` occurs in ``buffer``; its index, or -1 at the end."""
        while True:
            found = (self.buffer.find(pattern) if isinstance(pattern, bytes)
                     else (m.start() if (m := pattern.search(self.buffer)) else -1))
            if found >= 0 or not await self.more():
                return found

    async def take(self, n: int) -> bytes | None:
        """The next ``n`` bytes, or None if the stream ends first."""
        while len(self.buffer) < n:
            if not await self.more():
                return None
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out


def _reader(stdin: BinaryIO):
    """``os.read`` on the file descriptor where there is one: a daemon thread blocked in a
    buffered reader's read holds its lock, and the interpreter aborts on it at exit."""
    try:
        fd = stdin.fileno()
    except (AttributeError, OSError, ValueError):
        return getattr(stdin, "read1", stdin.read)
    return lambda n: os.read(fd, n)


def _error(msg_id: Any, code: int, message: str) -> dict[str, Any]:
    return {"jsonrpc": "2.0", "id": msg_id, "error": {"code": code, "message": message}}


def _send(writer: StdoutWriter, payload: Any) -> None:
    body = json.dumps(payload).encode("utf-8")
    writer.write(b"Content-Length: %d\r\n\r\n" % len(body) + body)


def _valid_id(obj: dict[str, Any]) -> Any:
    msg_id = obj.get("id")
    return msg_id if isinstance(msg_id, int | str) and not isinstance(msg_id, bool) else None


def _is_message(obj: Any) -> bool:
    """A JSON-RPC 2.0 request, notification or response, by its shape."""
    if not isinstance(obj, dict) or obj.get("jsonrpc") != "2.0":
        return False
    if "method" in obj:
        return isinstance(obj["method"], str) and ("id" not in obj or _valid_id(obj) is not None)
    return "id" in obj and ("result" in obj or "error" in obj)


def _structured(protocol: Any, obj: dict[str, Any]) -> Any:
    """pygls's typed message for ``obj``; the traceback pygls logs when it does not fit is
    left out (the client gets the error, the log one line)."""
    log = logging.getLogger(protocol.structure_message.__module__)
    was, log.disabled = log.disabled, True
    try:
        return protocol.structure_message(obj)
    finally:
        log.disabled = was


def dispatch(protocol: Any, writer: StdoutWriter, body: bytes) -> None:
    """One message body: to pygls, or answered here with the error it deserves."""
    try:
        obj = json.loads(body)
    except (ValueError, UnicodeDecodeError) as exc:
        _send(writer, _error(None, PARSE_ERROR, f"Parse error: the body is not JSON ({exc})"))
        return
    if isinstance(obj, list):
        errors = [_error(_valid_id(m) if isinstance(m, dict) else None, INVALID_REQUEST,
                         "Invalid Request: the Language Server Protocol has no batches; "
                         "send one message at a time") for m in obj]
        _send(writer, errors or _error(None, INVALID_REQUEST, "Invalid Request: an empty batch"))
        return
    if not _is_message(obj):
        msg_id = _valid_id(obj) if isinstance(obj, dict) else None
        _send(writer, _error(msg_id, INVALID_REQUEST,
                             'Invalid Request: not a JSON-RPC 2.0 message ({"jsonrpc": "2.0", '
                             '"id": ..., "method": ..., "params": ...})'))
        return
    try:
        message = _structured(protocol, obj)
    except JsonRpcException as exc:
        print(f"shire lsp: invalid params for {obj.get('method')} (id {obj.get('id')})", file=sys.stderr)
        if "method" in obj and "id" in obj:  # a request: its answer; a notification gets none
            _send(writer, _error(obj["id"], INVALID_PARAMS,
                                 f"Invalid params for {obj['method']}: {exc.message}"))
        return
    try:
        protocol.handle_message(message)
    except Exception as exc:  # pygls answers its handlers' errors; this one is its own
        print(f"shire lsp: {type(exc).__name__}: {exc}", file=sys.stderr)
        if "method" in obj and "id" in obj:
            _send(writer, _error(obj["id"], INTERNAL_ERROR, f"Internal error: {type(exc).__name__}"))


async def _serve(protocol: Any, writer: StdoutWriter, stdin: BinaryIO) -> None:
    stream = _Stream(stdin, asyncio.get_running_loop())
    while True:
        end = await stream.until(HEADER_END)
        if end < 0:
            return  # the client closed the stream
        header, stream.buffer = stream.buffer[:end], stream.buffer[end + len(HEADER_END):]
        length = _LENGTH.search(header)
        if length is None:
            _send(writer, _error(None, PARSE_ERROR, "Parse error: a header block without a "
                                 "Content-Length: N header; skipped to the next message"))
            start = await stream.until(_NEXT_HEADER)
            stream.buffer = stream.buffer[start:] if start >= 0 else b""
            continue
        body = await stream.take(int(length.group(1)))
        if body is None:
            return
        dispatch(protocol, writer, body)


def start_io(server: Any, stdin: BinaryIO, stdout: BinaryIO) -> None:
    """Run ``server`` (a pygls ``LanguageServer``) on ``stdin``/``stdout`` with this loop until
    the client sends ``exit`` (pygls then exits the process) or closes the stream."""
    writer = StdoutWriter(stdout)
    server.protocol.set_writer(writer)
    try:
        asyncio.run(_serve(server.protocol, writer, stdin))
    except BrokenPipeError:  # the client went away
        print("shire lsp: the client closed the connection", file=sys.stderr)
    finally:
        server.shutdown()
