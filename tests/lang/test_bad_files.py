"""Table-driven: every file under tests/lang/bad states the diagnostics it must produce.

A line ``# expect: LINE:COL: TEXT`` means some error at LINE:COL whose message or hint
contains TEXT; ``# expect: N errors`` pins the count.
"""

from __future__ import annotations

import ast as pyast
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


LANG = Path(__file__).resolve().parents[2] / "shire_dsl" / "lang"
# Errors no file in bad/ can show, each tested where it can be: test_limits.py makes an
# oversized, a non-UTF-8 and an unreadable file and an env that cannot be made.
# lark's LALR parser reports a cut-off file as an unexpected end-of-file token, so the
# UnexpectedEOF branch of lang/syntax.py is a fallback.
NOT_IN_BAD_FILES = {"file is", "not UTF-8 text", "cannot read file", "environment '",
                    "unexpected end of file"}


def error_templates() -> list[tuple[str, int, re.Pattern]]:
    """Every error message the front end can produce, as (file, line, pattern), read from
    the source: the first argument of each ``error``/``misspelt``/``Diagnostic`` call and
    the message of each size limit (``over``)."""
    out = []
    for path in sorted([*LANG.glob("passes/*.py"), LANG / "parser.py", LANG / "syntax.py",
                        LANG / "limits.py"]):
        for node in pyast.walk(pyast.parse(path.read_text())):
            if not isinstance(node, pyast.Call) or not node.args:
                continue
            fn = node.func
            name = fn.attr if isinstance(fn, pyast.Attribute) else getattr(fn, "id", "")
            if name not in ("error", "misspelt", "Diagnostic", "over"):
                continue
            arg = node.args[2] if name == "over" else node.args[0]
            if isinstance(arg, pyast.Constant) and isinstance(arg.value, str):
                pattern = re.escape(arg.value)
            elif isinstance(arg, pyast.JoinedStr):
                pattern = "".join(re.escape(v.value) if isinstance(v, pyast.Constant) else ".*?"
                                  for v in arg.values)
            else:
                continue
            out.append((path.name, node.lineno, re.compile(pattern)))
    return out


def test_every_error_the_front_end_can_report_has_a_bad_file():
    messages = []
    for path in BAD:
        with pytest.raises(ShireError) as info:
            check_file(path)
        messages += [d.message for d in info.value.errors]
    templates = error_templates()
    assert len(templates) > 70  # the extraction finds the checker's calls
    missing = [f"{file}:{line}: {pattern.pattern}" for file, line, pattern in templates
               if not any(pattern.fullmatch(m) for m in messages)
               and not any(pattern.pattern.startswith(re.escape(x)) for x in NOT_IN_BAD_FILES)]
    assert not missing, "errors no file under tests/lang/bad produces:\n" + "\n".join(missing)
    exempt = [p for *_, p in templates
              if any(p.pattern.startswith(re.escape(x)) for x in NOT_IN_BAD_FILES)]
    assert len(exempt) == len(NOT_IN_BAD_FILES)  # each exemption still names a real error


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
    captured = capsys.readouterr()
    err = captured.err
    assert "Traceback" not in err and "internal error" not in err
    assert captured.out == ""  # no summary line for a file with errors
    specs, count = expectations(path)
    for line, col, text in specs:  # every expected error, with its message, on stderr
        assert f"{path}:{line}:{col}: error: " in err
        assert text in err
    n = count if count is not None else len({(ln, c) for ln, c, _ in specs})
    assert err.count(": error: ") >= n
    assert err.rstrip().endswith(f"{path}: {err.count(': error: ')} error"
                                 + ("s" if err.count(": error: ") != 1 else ""))


def test_one_subprocess_run_over_all_bad_files():
    proc = subprocess.run([sys.executable, "-m", "shire_dsl", "check", *map(str, BAD)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count(": error:") >= len(BAD)
