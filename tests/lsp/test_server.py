"""``shire lsp``: diagnostics, formatting and hovers, in process and over stdio with pygls's
client (the server run as ``python -m shire_dsl lsp``, as an editor runs it)."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("pygls")
from lsprotocol import types as lsp

from shire_dsl.cli import main
from shire_dsl.lang import format_source
from shire_dsl.lsp import analysis
from shire_dsl.lsp.server import formatting_edits, hover_at, to_lsp_diagnostic

ROOT = Path(__file__).resolve().parents[2]
CARTPOLE = ROOT / "intuitions" / "cartpole.intuit"
BAD = ROOT / "tests" / "lang" / "bad"
# Misspelt parent and an unused observation; not in canonical form either.
MESSY = ('intuition c for "CartPole-v1" {\n  observe theta = obs[2],  omega = obs[3]\n'
         '  state lean {left, right} = threshold(theta, 0.0)\n'
         '  node push {left, right} given laen { left: 0.8, 0.2  right: 0.2, 0.8 }\n'
         '  actions discrete { 0: push=left  1: push=right }\n}\n')


def _check_json(capsys, path: Path) -> list[dict]:
    main(["check", "--format", "json", str(path)])
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("path", [BAD / "unknown_name.intuit", BAD / "many_errors.intuit",
                                  ROOT / "intuitions" / "lunarlander.intuit", CARTPOLE],
                         ids=lambda p: p.name)
def test_diagnostics_are_what_shire_check_json_prints(path, capsys):
    assert analysis.diagnostics(path.read_text(encoding="utf-8"), str(path)) == _check_json(capsys, path)


def test_a_diagnostic_s_range_is_its_span_zero_based():
    (found,) = analysis.diagnostics(MESSY.replace(",  omega = obs[3]", ""), "m.intuit")
    d = to_lsp_diagnostic(found, MESSY)
    assert d.range == lsp.Range(start=lsp.Position(line=3, character=32),
                                end=lsp.Position(line=3, character=36))
    assert MESSY.splitlines()[3][32:36] == "laen"
    assert d.severity == lsp.DiagnosticSeverity.Error and d.source == "shire"
    assert d.message == "unknown parent 'laen'\nhint: did you mean 'lean'?"


def test_ranges_count_utf16_units():
    line = 'description "\U0001f600 é" # x'
    assert analysis.utf16_column(line, 15) == 15  # the emoji before column 15 is two units
    assert analysis.character_column(line, 15) == 15
    assert analysis.character_column(line, 14) == 14


def test_formatting_is_one_edit_that_gives_shire_fmt_s_output():
    good = MESSY.replace("laen", "lean")
    (edit,) = formatting_edits(good, "m.intuit")
    assert _apply(good, edit) == format_source(good) != good
    assert formatting_edits(format_source(good), "m.intuit") == []  # canonical already
    assert formatting_edits("intuition {", "m.intuit") is None  # no parse: no edit


def _apply(text: str, edit: lsp.TextEdit) -> str:
    lines = text.split("\n")
    start, end = edit.range.start, edit.range.end
    head = "\n".join([*lines[: start.line], lines[start.line][: start.character]])
    tail = "\n".join([lines[end.line][end.character:], *lines[end.line + 1:]])
    return head + edit.new_text + tail


def _at(text: str, line_has: str, word: str) -> lsp.Position:
    """The position of ``word`` in the first line containing ``line_has``."""
    line = next(i for i, s in enumerate(text.splitlines()) if line_has in s)
    column = text.splitlines()[line].index(line_has) + line_has.index(word)
    return lsp.Position(line=line, character=column + 1)  # inside the word, not on its edge


@pytest.mark.parametrize(("line_has", "word", "expected"), [
    ("state lean", "lean", "state lean {left, right} = threshold(theta, 0.0)"),  # where declared
    ("given lean", "lean", "state lean {left, right}"),  # ... and where used
    ("observe theta", "theta", "`theta = obs[2]`: component 2 of the observation (CartPole-v1: Box(4,))"),
    ("threshold(theta", "theta", "`theta = obs[2]`"),  # an observation where it is used
    ("node push", "push", "**node**, given lean; 2 CPT rows"),
])
def test_hover_tells_what_a_name_is(line_has, word, expected):
    text = CARTPOLE.read_text(encoding="utf-8")
    position = _at(text, line_has, word)
    found = hover_at(text, position)
    assert found is not None and expected in found.contents.value
    r = found.range
    assert text.splitlines()[position.line][r.start.character:r.end.character] == word


@pytest.mark.parametrize(("line_has", "word"), [
    ("# Deliberate", "Deliberate"), ("= threshold", "threshold"), ('"If the pole', "pole")])
def test_no_hover_on_comments_keywords_or_strings(line_has, word):
    text = CARTPOLE.read_text(encoding="utf-8")
    assert hover_at(text, _at(text, line_has, word)) is None
    assert hover_at(text, lsp.Position(line=len(text.splitlines()) + 5, character=0)) is None


def test_hover_on_a_decoded_observation():
    text = (ROOT / "intuitions" / "taxi.intuit").read_text(encoding="utf-8")
    line = next(i for i, s in enumerate(text.splitlines()) if "decode(obs" in s)
    character = text.splitlines()[line].index("passenger")
    found = hover_at(text, lsp.Position(line=line, character=character))
    assert "digit 2" in found.contents.value and "decode(obs, [5, 5, 5, 4])" in found.contents.value


# ------------------------------------------------------------------ over stdio


def test_the_server_over_stdio(tmp_path):
    asyncio.run(_session(tmp_path))


async def _session(tmp_path: Path) -> None:
    from pygls.lsp.client import LanguageClient

    client = LanguageClient("shire-tests", "0")
    published: asyncio.Queue = asyncio.Queue()

    @client.feature(lsp.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS)
    def on_diagnostics(params: lsp.PublishDiagnosticsParams) -> None:
        published.put_nowait(params)

    await client.start_io(sys.executable, "-m", "shire_dsl", "lsp")
    try:
        await asyncio.wait_for(_exchange(client, published, tmp_path), timeout=240)
    finally:
        await asyncio.wait_for(client.shutdown_async(None), timeout=30)
        client.exit(None)
        await client.stop()


async def _exchange(client, published: asyncio.Queue, tmp_path: Path) -> None:
    result = await client.initialize_async(lsp.InitializeParams(capabilities=lsp.ClientCapabilities()))
    caps = result.capabilities
    assert caps.hover_provider and caps.document_formatting_provider
    client.initialized(lsp.InitializedParams())

    uri = (tmp_path / "m.intuit").as_uri()
    client.text_document_did_open(lsp.DidOpenTextDocumentParams(text_document=lsp.TextDocumentItem(
        uri=uri, language_id="intuit", version=1, text=MESSY)))
    got = await published.get()
    assert got.uri == uri and [d.range.start.line for d in got.diagnostics] == [3]
    assert got.diagnostics[0].range.end == lsp.Position(line=3, character=36)

    fixed = MESSY.replace("laen", "lean")  # the fix: now only the unused observation is left
    client.text_document_did_change(lsp.DidChangeTextDocumentParams(
        text_document=lsp.VersionedTextDocumentIdentifier(uri=uri, version=2),
        content_changes=[lsp.TextDocumentContentChangeWholeDocument(text=fixed)]))
    got = await published.get()
    assert [(d.severity, d.message) for d in got.diagnostics] == [
        (lsp.DiagnosticSeverity.Warning, "observation 'omega' is never used")]

    edits = await client.text_document_formatting_async(lsp.DocumentFormattingParams(
        text_document=lsp.TextDocumentIdentifier(uri=uri),
        options=lsp.FormattingOptions(tab_size=2, insert_spaces=True)))
    assert len(edits) == 1 and _apply(fixed, edits[0]) == format_source(fixed)

    hover = await client.text_document_hover_async(lsp.HoverParams(
        text_document=lsp.TextDocumentIdentifier(uri=uri), position=lsp.Position(line=3, character=34)))
    assert "state lean {left, right} = threshold(theta, 0.0)" in hover.contents.value

    good = CARTPOLE.read_text(encoding="utf-8")
    client.text_document_did_change(lsp.DidChangeTextDocumentParams(
        text_document=lsp.VersionedTextDocumentIdentifier(uri=uri, version=3),
        content_changes=[lsp.TextDocumentContentChangeWholeDocument(text=good)]))
    got = await published.get()
    assert list(got.diagnostics) == []  # a valid file: none


def test_lsp_without_pygls_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pygls", None)
    monkeypatch.setitem(sys.modules, "pygls.lsp.server", None)
    monkeypatch.delitem(sys.modules, "shire_dsl.lsp.server", raising=False)
    assert main(["lsp"]) == 2
    assert "pip install 'shire-dsl[lsp]'" in capsys.readouterr().err
