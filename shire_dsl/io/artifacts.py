"""The compiled table file ``NAME.pt`` that ``shire compile`` writes beside the kernel
module: its format, its writer and its reader, in one place.

The file is a ``torch.save`` of a plain dict (read back with ``weights_only=True``, so it
holds tensors, strings and lists, never code): ``format`` (:data:`FORMAT`) and one key per
field of :class:`CompiledTable`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import pickle
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING

import torch

from shire_dsl.io.fsio import write_atomic

if TYPE_CHECKING:  # the IR is only a type here: io sits below the compiler
    from shire_dsl.compiler.ir import IntuitionIR

FORMAT = 1


@dataclass(frozen=True)
class CompiledTable:
    """What ``NAME.pt`` holds: the table q(c | e) and the names of its rows and columns."""

    intuition: str
    env_id: str
    source_sha256: str  # of the .intuit text it was compiled from
    table: torch.Tensor  # float64 [n_evidence, n_configs]
    evidence: list[str]  # row labels, ``IntuitionIR.evidence_label``
    configs: list[str]  # column labels, ``IntuitionIR.config_label``
    states: list[tuple[str, list[str]]]  # abstract states (the evidence), in order
    action_nodes: list[tuple[str, list[str]]]  # action nodes (the configurations), in order

    @classmethod
    def of(cls, ir: IntuitionIR, table: torch.Tensor) -> CompiledTable:
        return cls(
            intuition=ir.name,
            env_id=ir.env_id,
            source_sha256=hashlib.sha256(ir.checked.source.encode("utf-8")).hexdigest(),
            table=table.detach().to("cpu", torch.float64).clone(),
            evidence=[ir.evidence_label(e) for e in range(ir.n_evidence)],
            configs=[ir.config_label(c) for c in range(ir.n_configs)],
            states=[(s.name, list(s.states)) for s in ir.states],
            action_nodes=[(n.name, list(n.states)) for n in ir.action_nodes],
        )


KEYS = ("format", *(f.name for f in dataclasses.fields(CompiledTable)))

PathOrFile = str | os.PathLike[str] | IO[bytes]


def save_table(target: PathOrFile, ir: IntuitionIR, table: torch.Tensor) -> None:
    """Write the table file of ``ir`` and its exact ``table``: to a path atomically and
    durably (``fsio.write_atomic``), or into an open binary file."""
    compiled = CompiledTable.of(ir, table)
    record = {"format": FORMAT,
              **{f.name: getattr(compiled, f.name) for f in dataclasses.fields(CompiledTable)}}
    if isinstance(target, (str, os.PathLike)):
        buffer = io.BytesIO()
        torch.save(record, buffer)
        write_atomic(target, buffer.getvalue())
    else:
        torch.save(record, target)


def load_table(source: PathOrFile) -> CompiledTable:
    """Read a table file; ``ValueError`` if it is not one (or of another format)."""
    name = os.fspath(source) if isinstance(source, (str, os.PathLike)) else "table file"
    try:
        data = torch.load(source, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError) as exc:
        raise ValueError(f"{name}: not a shire table file ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{name}: not a shire table file of format {FORMAT} (format: {found!r})")
    missing = [k for k in KEYS if k not in data]
    if missing:
        raise ValueError(f"{name}: table file lacks {', '.join(missing)}")
    table = data["table"]
    if not isinstance(table, torch.Tensor) or table.dim() != 2:
        raise ValueError(f"{name}: its table is not a 2-d tensor")
    fields = {k: data[k] for k in KEYS if k != "format"}
    fields["table"] = table.to(torch.float64)
    return CompiledTable(**fields)
