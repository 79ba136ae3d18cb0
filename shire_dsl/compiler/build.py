"""One checked intuition compiled: its IR, its exact table and its loaded kernel module.

    CheckedIntuition --lower--> IntuitionIR --infer--> table q(c | e)
                                        \\--codegen--> kernel source --runtime--> module
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from types import ModuleType

import torch

from shire_dsl.compiler import codegen, infer, runtime
from shire_dsl.compiler.ir import IntuitionIR
from shire_dsl.compiler.lower import lower
from shire_dsl.lang.model import CheckedIntuition


@dataclass(frozen=True, eq=False)
class CompiledIntuition:
    """What the compiler makes of one intuition; guidance and inspection read it."""

    checked: CheckedIntuition
    ir: IntuitionIR
    table: torch.Tensor  # float64 [n_evidence, n_configs]
    kernel_source: str
    kernel: ModuleType
    kernel_file: str  # the module's file name, as tracebacks and linecache see it


def compile_checked(checked: CheckedIntuition) -> CompiledIntuition:
    """Lower, infer and generate: the whole compiler for one checked intuition."""
    ir = lower(checked)
    table = infer.exact_table(ir)
    generated = codegen.generate(ir, table)
    source = generated.source
    module_name = "shire_kernel_" + re.sub(r"\W", "_", checked.name)
    digest = hashlib.sha256(source.encode("utf-8")).hexdigest()[:12]
    kernel_file = f"<shire kernel {checked.name} {digest}>"
    kernel = runtime.load_kernel(source, module_name, kernel_file)  # a distinct name: linecache
    kernel.SOURCE_TEXT = checked.source
    kernel.VALUES = generated.values  # what error messages name, from the IR
    kernel.LINE_MAP = generated.line_map
    return CompiledIntuition(checked, ir, torch.from_numpy(table), source, kernel, kernel_file)
