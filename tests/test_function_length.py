"""No function in shire_dsl/ is longer than 60 lines, except where a comment on the line
before its ``def`` says why (``# long: ...``): a table or a grammar, never an algorithm."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "shire_dsl"
LIMIT = 60


def _long_functions(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    out = []
    for node in ast.walk(ast.parse("\n".join(lines))):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        length = node.end_lineno - node.lineno + 1
        first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
        excused = first >= 2 and lines[first - 2].strip().startswith("# long:")
        if length > LIMIT and not excused:
            out.append(f"{path.relative_to(PKG)}:{node.lineno} {node.name} ({length} lines)")
    return out


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")), ids=lambda p: str(p.relative_to(PKG)))
def test_functions_fit_on_a_screen(path: Path):
    assert not _long_functions(path)
