"""``shire lsp``: a language server for ``.intuit`` files, on pygls.

It publishes ``shire check``'s diagnostics when a document is opened, changed or saved
(the same list ``shire check --format json`` prints, errors and warnings with their full
ranges, the hint appended to the message), formats with ``shire fmt``, and answers hovers
on declared names. The work itself is in ``shire_dsl.lsp.analysis``; this module converts
to and from the protocol's types. Needs ``pip install 'shire-dsl[lsp]'``.
"""

from __future__ import annotations

from typing import Any

from lsprotocol import types as lsp
from pygls.lsp.server import LanguageServer

from shire_dsl import __version__
from shire_dsl.lsp import analysis

__all__ = ["build_server", "to_lsp_diagnostic"]

SOURCE = "shire"
_SEVERITY = {"error": lsp.DiagnosticSeverity.Error, "warning": lsp.DiagnosticSeverity.Warning}


def _position(lines: list[str], line: int, column: int) -> lsp.Position:
    """The checker's 1-based (line, character column) as LSP's 0-based UTF-16 position."""
    if line > len(lines):  # one past the last line: the end of the document
        return lsp.Position(line=max(len(lines) - 1, 0), character=analysis.utf16_column(
            lines[-1], len(lines[-1]) + 1) if lines else 0)
    return lsp.Position(line=line - 1, character=analysis.utf16_column(lines[line - 1], column))


def to_lsp_diagnostic(found: dict[str, Any], text: str) -> lsp.Diagnostic:
    """One diagnostic of ``shire check --format json`` as the protocol's ``Diagnostic``."""
    lines = text.splitlines() or [""]
    start = _position(lines, int(found["line"]), int(found["column"]))
    end = _position(lines, int(found["end_line"]), int(found["end_column"]))
    message = str(found["message"])
    if found.get("hint"):
        message += f"\nhint: {found['hint']}"
    return lsp.Diagnostic(range=lsp.Range(start=start, end=end), message=message,
                          severity=_SEVERITY.get(str(found["severity"]), lsp.DiagnosticSeverity.Error),
                          source=SOURCE, data={"did_you_mean": list(found.get("did_you_mean") or [])})


def _publish(ls: LanguageServer, uri: str) -> None:
    doc = ls.workspace.get_text_document(uri)
    found = analysis.diagnostics(doc.source, doc.path or uri)
    ls.text_document_publish_diagnostics(lsp.PublishDiagnosticsParams(
        uri=uri, version=doc.version,
        diagnostics=[to_lsp_diagnostic(d, doc.source) for d in found]))


def formatting_edits(text: str, file: str) -> list[lsp.TextEdit] | None:
    """One edit that replaces the document with ``shire fmt``'s output; [] when it is already
    canonical, None when it does not parse (the diagnostics say why)."""
    new = analysis.formatted(text, file)
    if new is None:
        return None
    if new == text:
        return []
    lines = text.split("\n")
    end = lsp.Position(line=len(lines) - 1, character=analysis.utf16_column(lines[-1], len(lines[-1]) + 1))
    return [lsp.TextEdit(range=lsp.Range(start=lsp.Position(line=0, character=0), end=end), new_text=new)]


def hover_at(text: str, position: lsp.Position) -> lsp.Hover | None:
    """The hover for a name at an LSP position, or None."""
    lines = text.splitlines()
    if position.line >= len(lines):
        return None
    column = analysis.character_column(lines[position.line], position.character)
    found = analysis.hover(text, position.line + 1, column)
    if found is None:
        return None
    s = found.span
    return lsp.Hover(
        contents=lsp.MarkupContent(kind=lsp.MarkupKind.Markdown, value=found.markdown),
        range=lsp.Range(start=_position(lines, s.line, s.column),
                        end=_position(lines, s.end_line, s.end_column)))


def _opened(ls: LanguageServer, uri: str) -> Any:
    """The document the client opened at ``uri``, or None: a request about one it never
    opened gets a null result (pygls would read the path from disk, and fail on a missing
    one with a traceback)."""
    from urllib.parse import unquote

    return ls.workspace.text_documents.get(unquote(uri))


def build_server() -> LanguageServer:
    """The server with its features registered (``.start_io()`` runs it on stdin/stdout)."""
    server = LanguageServer("shire-lsp", __version__)

    @server.feature(lsp.TEXT_DOCUMENT_DID_OPEN)
    def did_open(ls: LanguageServer, params: lsp.DidOpenTextDocumentParams) -> None:
        _publish(ls, params.text_document.uri)

    @server.feature(lsp.TEXT_DOCUMENT_DID_CHANGE)
    def did_change(ls: LanguageServer, params: lsp.DidChangeTextDocumentParams) -> None:
        _publish(ls, params.text_document.uri)

    @server.feature(lsp.TEXT_DOCUMENT_DID_SAVE)
    def did_save(ls: LanguageServer, params: lsp.DidSaveTextDocumentParams) -> None:
        _publish(ls, params.text_document.uri)

    @server.feature(lsp.TEXT_DOCUMENT_DID_CLOSE)
    def did_close(ls: LanguageServer, params: lsp.DidCloseTextDocumentParams) -> None:
        ls.text_document_publish_diagnostics(
            lsp.PublishDiagnosticsParams(uri=params.text_document.uri, diagnostics=[]))

    @server.feature(lsp.TEXT_DOCUMENT_FORMATTING)
    def formatting(ls: LanguageServer, params: lsp.DocumentFormattingParams) -> list[lsp.TextEdit] | None:
        doc = _opened(ls, params.text_document.uri)
        return None if doc is None else formatting_edits(doc.source, doc.path or doc.uri)

    @server.feature(lsp.TEXT_DOCUMENT_HOVER)
    def hover(ls: LanguageServer, params: lsp.HoverParams) -> lsp.Hover | None:
        doc = _opened(ls, params.text_document.uri)
        return None if doc is None else hover_at(doc.source, params.position)

    return server
