"""Table-driven: every file under tests/lang/bad states the diagnostics it must produce.

A line ``# expect: LINE:COL: TEXT`` means some error at LINE:COL whose message or hint
contains TEXT; ``# expect: N errors`` pins the count.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from shire_dsl.cli import main
from shire_dsl.lang import ShireError, check_file

BAD = sorted((Path(__file__).parent / "bad").glob("*.intuit"))
EXPECT = re.compile(r"#\s*expect:\s*(\d+):(\d+):\s*(.*\S)\s*$")
COUNT = re.compile(r"#\s*expect:\s*(\d+) errors?\s*$")


def expectations(path: Path):
    specs, count = [], None
    for line in path.read_text().splitlines():
        if m := EXPECT.match(line):
            specs.append((int(m.group(1)), int(m.group(2)), m.group(3)))
        elif m := COUNT.match(line):
            count = int(m.group(1))
    return specs, count


def test_there_is_a_bad_file_per_error_class():
    assert len(BAD) >= 25


@pytest.mark.parametrize("path", BAD, ids=lambda p: p.stem)
def test_bad_file_reports_expected_errors(path: Path):
    specs, count = expectations(path)
    assert specs, f"{path.name} has no '# expect:' lines"
    with pytest.raises(ShireError) as info:
        check_file(path)
    errors = info.value.errors
    for line, col, text in specs:
        hits = [d for d in errors if d.span.line == line and d.span.column == col
                and (text in d.message or (d.hint and text in d.hint))]
        assert hits, f"{path.name}: no error at {line}:{col} containing {text!r}; got:\n" + "\n".join(
            f"  {d.span.line}:{d.span.column}: {d.message} (hint: {d.hint})" for d in errors)
    if count is not None:
        assert len(errors) == count
    for d in errors:  # every error renders with file, line, column, the line and a caret
        text = d.render()
        assert text.startswith(f"{path}:{d.span.line}:{d.span.column}: error: ")
        assert "^" in text


@pytest.mark.parametrize("path", BAD, ids=lambda p: p.stem)
def test_cli_check_exits_1_without_traceback(path: Path, capsys):
    assert main(["check", str(path)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    line, col, _ = expectations(path)[0][0]
    assert f"{path}:{line}:{col}: error:" in err


def test_one_subprocess_run_over_all_bad_files():
    proc = subprocess.run([sys.executable, "-m", "shire_dsl", "check", *map(str, BAD)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count(": error:") >= len(BAD)
