"""``shire lsp`` over stdio against malformed input: every request gets a result or a JSON-RPC
error, the stream recovers from any bytes, and ``exit`` ends the process with stdin still open.
Each case has a 10 s limit. The cases share one server (starting one costs more than all of
them): after each, it must still answer."""

from __future__ import annotations

import json
import queue
import re
import subprocess
import sys
import threading

import pytest

pytest.importorskip("pygls")

LIMIT = 10.0
CARTPOLE = ('intuition c for "CartPole-v1" {\n  observe theta = obs[2]\n'
            '  state lean {left, right} = threshold(theta, 0.0)\n'
            '  node push {left, right} given lean { left: 0.9, 0.1  right: 0.1, 0.9 }\n'
            '  actions discrete { 0: push=left  1: push=right }\n}\n')


def frame(message) -> bytes:
    body = message if isinstance(message, bytes) else json.dumps(message).encode()
    return b"Content-Length: %d\r\n\r\n" % len(body) + body


def request(msg_id, method, params=None) -> bytes:
    return frame({"jsonrpc": "2.0", "id": msg_id, "method": method, **(
        {} if params is None else {"params": params})})


def notify(method, params=None) -> bytes:
    return frame({"jsonrpc": "2.0", "method": method, "params": params or {}})


class Server:
    """``shire lsp`` as an editor runs it, read on a thread into framed messages."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-m", "shire_dsl", "lsp"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.messages: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.send(request(1, "initialize", {"capabilities": {}}), notify("initialized"))
        assert "capabilities" in self.response(1)["result"]

    def _read(self) -> None:
        out = self.proc.stdout
        while True:
            header = b""
            while not header.endswith(b"\r\n\r\n"):
                byte = out.read(1)
                if not byte:
                    return
                header += byte
            length = int(re.search(rb"Content-Length: (\d+)", header).group(1))
            self.messages.put(json.loads(out.read(length)))

    def send(self, *chunks: bytes) -> None:
        for chunk in chunks:
            self.proc.stdin.write(chunk)
        self.proc.stdin.flush()

    def next(self):
        return self.messages.get(timeout=LIMIT)

    def response(self, msg_id):
        """The next message that answers ``msg_id`` (notifications in between are skipped)."""
        while True:
            message = self.next()
            if isinstance(message, list) or (message.get("id") == msg_id and "method" not in message):
                return message

    def error(self):
        """The next message that is an error (notifications in between are skipped)."""
        while True:
            message = self.next()
            if isinstance(message, dict) and "error" in message:
                return message

    def ping(self) -> None:
        """The server still reads and answers: a hover on a document never opened is null."""
        self.pings = getattr(self, "pings", 1000) + 1
        self.send(request(self.pings, "textDocument/hover", {
            "textDocument": {"uri": "file:///nowhere/ping.intuit"},
            "position": {"line": 0, "character": 0}}))
        assert self.response(self.pings) == {"jsonrpc": "2.0", "id": self.pings, "result": None}

    def shutdown_and_exit(self) -> None:
        self.send(request(99, "shutdown"))
        assert self.response(99) == {"jsonrpc": "2.0", "id": 99, "result": None}
        self.send(notify("exit"))  # stdin stays open: the server must leave on its own
        assert self.proc.wait(timeout=LIMIT) == 0
        assert "Traceback" not in self.proc.stderr.read().decode()


def _stop(s: Server) -> None:
    if s.proc.poll() is None:
        s.proc.kill()
        s.proc.wait()


@pytest.fixture(scope="module")
def shared():
    s = Server()
    yield s
    try:
        s.shutdown_and_exit()  # after every case: a clean exit, and no traceback on stderr
    finally:
        _stop(s)


@pytest.fixture
def server(shared):
    yield shared
    shared.ping()  # whatever the case sent, the next messages are read and answered


def test_shutdown_then_exit_ends_the_process_with_stdin_open():
    s = Server()
    try:
        s.shutdown_and_exit()
    finally:
        _stop(s)


@pytest.mark.parametrize(("method", "params", "code"), [
    ("textDocument/hover", {"bogus": 1}, -32602),
    ("textDocument/formatting", {}, -32602),
    ("textDocument/hover", None, -32602),
])
def test_a_request_with_invalid_params_gets_an_error(server, method, params, code):
    server.send(request(2, method, params))
    answer = server.response(2)
    assert answer["error"]["code"] == code and method in answer["error"]["message"]


def test_a_batch_gets_one_error_per_member(server):
    server.send(frame([{"jsonrpc": "2.0", "id": 5, "method": "shutdown"}, {"nonsense": True}]))
    answer = server.response(None)
    assert [(a["id"], a["error"]["code"]) for a in answer] == [(5, -32600), (None, -32600)]


@pytest.mark.parametrize("garbage", [
    b"Content-Type: application/json\r\n\r\n{}",  # no Content-Length
    b"Content-Length: abc\r\n\r\n{}",
    b"\x00\xff junk without any header end",  # then a header block the junk runs into
    frame(b"{not json"),
    frame(b'{"jsonrpc": "1.0", "id": 3, "method": "shutdown"}'),
    frame(b"[]"),
])
def test_the_stream_recovers_from_any_bytes(server, garbage):
    if garbage.startswith(b"\x00"):
        garbage += b"\r\n\r\n"
    server.send(garbage)
    error = server.error()
    assert error["error"]["code"] in (-32700, -32600)


def test_hover_and_formatting_on_a_document_never_opened_are_null(server):
    where = {"textDocument": {"uri": "file:///nowhere/never.intuit"}}
    server.send(request(2, "textDocument/hover", {**where, "position": {"line": 0, "character": 0}}),
                request(3, "textDocument/formatting", {**where, "options": {"tabSize": 2,
                                                                           "insertSpaces": True}}))
    assert server.response(2) == {"jsonrpc": "2.0", "id": 2, "result": None}
    assert server.response(3) == {"jsonrpc": "2.0", "id": 3, "result": None}


def test_an_opened_document_still_gets_diagnostics_and_hovers(server):
    uri = "file:///tmp/c.intuit"
    opened = notify("textDocument/didOpen", {"textDocument": {
        "uri": uri, "languageId": "intuit", "version": 1, "text": CARTPOLE}})
    # with the optional Content-Type header, as editors send it
    server.send(opened.replace(b"\r\n\r\n", b"\r\nContent-Type: application/vscode-jsonrpc; "
                                            b"charset=utf-8\r\n\r\n", 1))
    published = server.next()
    assert published["method"] == "textDocument/publishDiagnostics"
    assert published["params"]["diagnostics"] == []
    server.send(request(2, "textDocument/hover", {"textDocument": {"uri": uri},
                                                  "position": {"line": 2, "character": 9}}))
    assert "lean" in server.response(2)["result"]["contents"]["value"]
