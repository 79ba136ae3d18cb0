"""A reader that leaves early (`shire check DIR | head -1`) ends the command quietly."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_a_closed_pipe_is_not_an_internal_error():
    proc = subprocess.Popen([sys.executable, "-m", "shire_dsl", "check", str(ROOT / "tests" / "lang" / "bad"),
                             str(ROOT / "intuitions")], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = proc.stdout.readline().decode()
    proc.stdout.close()  # the reader goes away after one line
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    # the line it read was a real summary, and the bad files were reported before it left
    assert first.startswith(str(ROOT / "intuitions")) and ": ok: intuition " in first
    assert ": error: " in err
    assert "internal error" not in err and "Traceback" not in err
    assert proc.returncode == 141  # 128 + SIGPIPE, as a shell pipeline expects
