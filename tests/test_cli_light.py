"""The commands an author runs after every edit (check, fmt, new, inspect without --kernel or
--obs, the language server, --version) import neither torch nor the training stack: each
runs in a fresh interpreter, which then lists what it loaded."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "shire_dsl.guide", "shire_dsl.ppo", "shire_dsl.sb3", "stable_baselines3",
         "shire_dsl.compiler.build", "shire_dsl.compiler.runtime", "shire_dsl.io.runlog")

# Each runs through shire_dsl.cli.main, the console script's entry point, and prints the
# exit status and the heavy modules it loaded as JSON on the last line.
_CLI = """
import contextlib, io, json, sys
from shire_dsl.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
    try:
        status = main(sys.argv[1:])
    except SystemExit as exc:  # --version exits from argparse
        status = exc.code
print(json.dumps([status, [m for m in HEAVY if m in sys.modules], len(out.getvalue())]))
"""

_LSP = """
import json, sys
from shire_dsl.lsp import analysis, server
server.build_server()
found = analysis.diagnostics(open(sys.argv[1]).read(), sys.argv[1])
analysis.formatted(open(sys.argv[1]).read(), sys.argv[1])
analysis.hover(open(sys.argv[1]).read(), 1, 12)
print(json.dumps([len(found), [m for m in HEAVY if m in sys.modules], 1]))
"""


def _run(code: str, *args: str) -> tuple[int, list[str], int]:
    prelude = f"HEAVY = {HEAVY!r}\n"
    proc = subprocess.run([sys.executable, "-c", prelude + code, *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return tuple(json.loads(proc.stdout.strip().splitlines()[-1]))


LUNAR = str(ROOT / "intuitions" / "lunarlander.intuit")  # its check infers the table (a warning)
CARTPOLE = str(ROOT / "intuitions" / "cartpole.intuit")
BAD = str(ROOT / "tests" / "lang" / "bad")


@pytest.mark.parametrize("argv", [
    ["check", CARTPOLE],
    ["check", LUNAR],
    ["check", "--format", "json", BAD],
    ["fmt", CARTPOLE],
    ["new", "--env", "CartPole-v1"],
    ["inspect", LUNAR],
    ["inspect", "--dot", CARTPOLE],
    ["--version"],
], ids=lambda a: " ".join(Path(x).name for x in a))
def test_the_command_does_not_import_the_training_stack(argv):
    status, heavy, printed = _run(_CLI, *argv)
    assert status == (1 if BAD in argv else 0)
    assert printed > 0  # it did its work (and said so on stdout)
    assert heavy == []


def test_the_language_server_does_not_import_the_training_stack():
    pytest.importorskip("pygls")
    warnings, heavy, _ = _run(_LSP, LUNAR)
    assert warnings >= 1  # the unreachable-configurations warning: the table was inferred
    assert heavy == []


def test_inspect_with_kernel_still_builds_it():
    # The one inspect view that needs the kernel gets it: the check is not vacuous.
    status, heavy, printed = _run(_CLI, "inspect", "--kernel", CARTPOLE)
    assert status == 0 and printed > 0
    assert "torch" in heavy
