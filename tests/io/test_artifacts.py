"""The table file NAME.pt: written and read by ``compiler.artifacts`` only."""

from __future__ import annotations

import io

import pytest
import torch

from shire_dsl.cli import main
from shire_dsl.guide import load
from shire_dsl.io.artifacts import FORMAT, KEYS, CompiledTable, load_table, save_table
from tests.compiler.helpers import SHIPPED


@pytest.mark.parametrize("path", [SHIPPED[0], next(p for p in SHIPPED if p.stem == "taxi")],
                         ids=lambda p: p.stem)
def test_save_then_load_gives_back_every_field(path, tmp_path):
    it = load(path)
    expected = CompiledTable.of(it.ir, it.table)
    buffer = io.BytesIO()
    save_table(buffer, it.ir, it.table)
    buffer.seek(0)
    for got in (load_table(buffer), _via_path(tmp_path / "t.pt", it)):
        assert torch.equal(got.table, it.table) and got.table.dtype == torch.float64
        for field in ("intuition", "env_id", "source_sha256", "evidence", "configs"):
            assert getattr(got, field) == getattr(expected, field), field
        assert [(n, list(s)) for n, s in got.states] == expected.states
        assert [(n, list(s)) for n, s in got.action_nodes] == expected.action_nodes
    assert expected.intuition == it.name and len(expected.evidence) == it.ir.n_evidence
    assert not [f for f in tmp_path.iterdir() if f.name.endswith(".tmp")]  # written atomically


def _via_path(path, it) -> CompiledTable:
    save_table(path, it.ir, it.table)
    return load_table(path)


def test_shire_compile_writes_the_format(tmp_path):
    out = tmp_path / "k"
    assert main(["compile", str(SHIPPED[0]), "-o", str(out), "-q"]) == 0
    raw = torch.load(out / f"{SHIPPED[0].stem}.pt", weights_only=True)
    assert sorted(raw) == sorted(KEYS) and raw["format"] == FORMAT
    assert torch.equal(load_table(out / f"{SHIPPED[0].stem}.pt").table, load(SHIPPED[0]).table)


def test_a_file_that_is_not_a_table_file_is_refused(tmp_path):
    it = load(SHIPPED[0])
    other = tmp_path / "other.pt"
    torch.save({"format": FORMAT + 1, "table": it.table}, other)
    with pytest.raises(ValueError, match="not a shire table file of format 1"):
        load_table(other)
    torch.save({"format": FORMAT, "table": it.table}, other)
    with pytest.raises(ValueError, match="lacks intuition"):
        load_table(other)
    other.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a shire table file"):
        load_table(other)
    with pytest.raises(FileNotFoundError):
        load_table(tmp_path / "missing.pt")
