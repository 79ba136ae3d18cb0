"""``shire lsp``: the language server for editors (stdio)."""

from __future__ import annotations

import argparse
import sys

from shire_dsl.cli.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "lsp", help="run the .intuit language server on stdin/stdout (for editors)",
        description="A Language Server Protocol server for .intuit files on stdin/stdout: "
                    "`shire check` diagnostics as you type, formatting with `shire fmt`, and "
                    "hovers on declared names. Point an editor's LSP client at `shire lsp`; "
                    "docs/editors.md has the settings. Needs pip install 'shire-dsl[lsp]'.")
    p.add_argument("--stdio", action="store_true",
                   help="talk over stdin/stdout (the default and only transport; accepted because "
                        "some clients pass it)")
    p.set_defaults(func=run_lsp)


def run_lsp(args: argparse.Namespace) -> int:
    try:
        from shire_dsl.lsp.server import build_server
        from shire_dsl.lsp.transport import start_io
    except ModuleNotFoundError as exc:
        raise UsageError(f"the language server needs {exc.name}: pip install 'shire-dsl[lsp]'") from None
    server = build_server()
    protocol_out = sys.stdout.buffer
    sys.stdout = sys.stderr  # a stray print must not corrupt the protocol stream
    start_io(server, sys.stdin.buffer, protocol_out)  # pygls's loop, made robust: lsp/transport.py
    return 0
