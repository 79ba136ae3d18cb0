"""The parser built once and kept in the user's cache parses exactly as a fresh build does,
and a torn or foreign cache file costs a rebuild, never a wrong parse."""

from __future__ import annotations

from pathlib import Path

import pytest

from shire_dsl.lang import parser

INTUITIONS = sorted((Path(__file__).resolve().parents[2] / "intuitions").glob("*.intuit"))


def _parse_all(lark) -> list:
    out = []
    for path in INTUITIONS:
        comments: list = []
        token = parser._COMMENTS.set(comments)
        try:
            tree = lark.parse(path.read_text(encoding="utf-8"), start="start")
        finally:
            parser._COMMENTS.reset(token)
        out.append((tree, [(c.line, c.column, str(c)) for c in comments]))
    return out


@pytest.fixture
def cache_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    return tmp_path


def test_the_cached_parser_parses_as_a_fresh_one(cache_home):
    fresh = parser._lark.__wrapped__()  # builds, and writes the cache file
    cache = Path(parser.grammar_cache_file())
    assert cache.is_file() and cache.parent == cache_home / "shire-dsl"
    loaded = parser._lark.__wrapped__()
    assert loaded.source_path == "<deserialized>"  # it was read from the file, not built
    assert fresh.source_path != "<deserialized>"
    assert _parse_all(loaded) == _parse_all(fresh)


@pytest.mark.parametrize("content", [b"", b"0" * 64 + b"\n\x80\x04garbage", None])
def test_a_torn_or_foreign_cache_file_is_rebuilt(cache_home, content):
    reference = parser._lark.__wrapped__()
    cache = Path(parser.grammar_cache_file())
    if content is None:  # a torn write: the first half of a good file
        cache.write_bytes(cache.read_bytes()[: cache.stat().st_size // 2])
    else:
        cache.write_bytes(content)
    rebuilt = parser._lark.__wrapped__()
    assert rebuilt.source_path != "<deserialized>"
    assert _parse_all(rebuilt) == _parse_all(reference)
    assert parser._lark.__wrapped__().source_path == "<deserialized>"  # and the file is good again


def test_no_writable_cache_folder_builds_without_one(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    assert parser.grammar_cache_file() is False
    assert _parse_all(parser._lark.__wrapped__())  # still parses
