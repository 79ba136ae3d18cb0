"""Inputs that once crashed or hung the front end: each is now an answer or a
``file:line:col`` error (see ``shire_dsl.lang.limits``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from shire_dsl.cli import main
from shire_dsl.lang import ShireError, check_file, check_source, format_source, limits
from shire_dsl.lang.envs import UnknownEnv

ROOT = Path(__file__).resolve().parents[2]
CARTPOLE = (ROOT / "intuitions" / "cartpole.intuit").read_text()
BAD = Path(__file__).parent / "bad"
DOC = (ROOT / "docs" / "language.md").read_text()

LET = '''intuition s for "CartPole-v1" {
  observe x = obs[0]
  let y = %s
  state a {l, r} = threshold(y, 0.0)
  node p {l, r} given a { l: 0.5, 0.5  r: 0.5, 0.5 }
  actions discrete { 0: p=l  1: p=r }
}
'''


def error(text: str) -> tuple[int, int, str]:
    with pytest.raises(ShireError) as info:
        check_source(text, "t.intuit")
    (d,) = info.value.errors
    return d.span.line, d.span.column, d.message


@pytest.mark.parametrize("expr", [
    "+".join(["x"] * 300_000),  # the sum that once ended in RecursionError: over the size limit
    "-" * 50_000 + "x",  # once a RecursionError too
    "+".join(["x"] * 5_000),
    "not " * 2_000 + "x > 0",
    "abs(" * 2_000 + "x" + ")" * 2_000,
    "(x + " * 2_000 + "x" + ")" * 2_000,
])
def test_long_and_deep_expressions_are_errors_not_crashes(expr: str):
    line, column, message = error(LET % expr)
    if len(expr) > limits.MAX_FILE_BYTES:
        assert (line, column) == (1, 1) and "more than the limit of 65536 bytes" in message
    else:
        assert line == 3 and message == "expression nests more than 100 levels deep"
    if len(expr) < 20_000:
        with pytest.raises(ShireError, match="nests more than 100 levels"):
            format_source(LET % expr, "t.intuit")


def test_deep_parentheses_alone_are_fine():
    checked = check_source(LET % ("(" * 20_000 + "x" + ")" * 20_000), "t.intuit")
    assert checked.lets[0].expr.id == "x"


@pytest.mark.parametrize("shape", ["sum", "minus", "not", "abs", "mixed"])
def test_nesting_limit_is_where_the_doc_says(shape: str):
    """docs/language.md: 100 levels, each operator, unary minus, 'not' and call one level."""
    def nested(levels: int) -> str:
        if shape == "sum":
            return " + ".join(["x"] * (levels + 1))  # a chain of `levels` operators
        if shape == "minus":
            return "-" * levels + "x"
        if shape == "not":  # a call, levels - 2 nots and a comparison
            return "where(" + "not " * (levels - 2) + "x > 0, x, 0)"
        if shape == "abs":
            return "abs(" * levels + "x" + ")" * levels
        return "-abs(" * (levels // 2) + "x" + ")" * (levels // 2)
    assert "| expression nesting | 100 levels" in DOC and limits.MAX_NESTING == 100
    checked = check_source(LET % nested(100), "t.intuit")
    assert checked.lets[0].name == "y"
    line, column, message = error(LET % nested(102 if shape == "mixed" else 101))
    assert line == 3 and message == "expression nests more than 100 levels deep"
    assert column == {"sum": 11, "minus": 111, "not": 17 + 4 * 99, "abs": 411, "mixed": 11 + 5 * 50}[shape]


def test_file_size_limit_is_exact(tmp_path: Path):
    assert "| file size | 64 KiB (65,536 bytes)" in DOC
    at = tmp_path / "at.intuit"
    at.write_bytes(CARTPOLE.encode() + b"#" * (limits.MAX_FILE_BYTES - len(CARTPOLE.encode())))
    assert at.stat().st_size == 65_536
    check_file(at)
    past = tmp_path / "past.intuit"
    past.write_bytes(at.read_bytes() + b"#")
    with pytest.raises(ShireError, match="file is 65537 bytes, more than the limit of 65536"):
        check_file(past)


def _evidence_file(first: int, second: int) -> str:
    """Two bins states of ``first`` and ``second`` states: first x second evidence rows."""
    def bins(name: str, n: int) -> str:
        states = ", ".join(f"s{i}" for i in range(n))
        edges = ", ".join(str(i) for i in range(1, n))
        return f"  state {name} {{{states}}} = bins(x, [{edges}])\n"
    return ('intuition s for "CartPole-v1" {\n  observe x = obs[0]\n' + bins("a", first)
            + bins("b", second) + "  node p {l, r} given a, b { default: 0.5, 0.5 }\n"
            "  actions discrete { 0: p=l  1: p=r }\n}\n")


def test_evidence_limit_is_exact():
    assert "| evidence combinations (rows of the compiled table) | 1,048,576 |" in DOC
    assert limits.MAX_EVIDENCE == 1024 * 1024
    check_source(_evidence_file(1024, 1024), "t.intuit")  # 1,048,576 rows: accepted
    # the smallest count past it that two bins states can make: 1024 x 1025
    with pytest.raises(ShireError) as info:
        check_source(_evidence_file(1024, 1025), "t.intuit")
    assert (5, 8, "the abstract states up to node 'p' give 1049600 evidence combinations, more "
            "than the limit of 1048576") in [(d.span.line, d.span.column, d.message)
                                             for d in info.value.errors]


def _configs_file(n: int) -> str:
    """One action node of ``n`` states: n action configurations."""
    states = ", ".join(f"c{i}" for i in range(n))
    row = ", ".join(["1"] + ["0"] * (n - 1))
    return ('intuition s for "CartPole-v1" {\n  observe x = obs[0]\n'
            "  state lean {left, right} = threshold(x, 0.0)\n"
            f"  node push {{{states}}} given lean {{ default: {row} }}\n"
            "  actions discrete { 0: push=c0  1: push=c1 }\n}\n")


def test_action_configuration_limit_is_exact():
    assert "| action configurations (its columns) | 4,096 |" in DOC and limits.MAX_CONFIGS == 4096
    check_source(_configs_file(4096), "t.intuit")
    line, column, message = error(_configs_file(4097))
    assert (line, column) == (4, 8) and message == (
        "the action nodes up to 'push' give 4097 action configurations, more than the limit "
        "of 4096")


def test_41_two_state_parents_without_default_are_refused_before_enumeration():
    # 2^41 parent combinations: refused from the cardinalities (this used to run for minutes)
    with pytest.raises(ShireError) as info:
        check_file(BAD / "table_too_large.intuit")
    messages = [(d.span.line, d.message) for d in info.value.errors]
    assert (49, "the abstract states up to node 'push' give 2199023255552 evidence "
                "combinations, more than the limit of 1048576") in messages
    assert all(line == 49 for line, _ in messages)  # at the node


def test_file_size_limit(tmp_path: Path):
    big = tmp_path / "big.intuit"
    big.write_text(CARTPOLE + "#" * limits.MAX_FILE_BYTES)
    with pytest.raises(ShireError) as info:
        check_file(big)
    (d,) = info.value.errors
    assert d.render().startswith(f"{big}:1:1: error: file is ")
    assert "more than the limit of 65536 bytes (64 KiB)" in d.message
    assert main(["fmt", str(big)]) == 1


def test_a_utf8_byte_order_mark_is_accepted(tmp_path: Path, capsys):
    path = tmp_path / "bom.intuit"
    path.write_bytes(b"\xef\xbb\xbf" + CARTPOLE.encode())
    assert check_file(path) == check_source(CARTPOLE, str(path))
    assert check_source("\ufeff" + CARTPOLE) == check_source(CARTPOLE)
    assert main(["check", str(path)]) == 0
    capsys.readouterr()
    assert main(["fmt", str(path)]) == 0
    assert capsys.readouterr().out == format_source(CARTPOLE)  # the canonical form has no BOM
    assert main(["fmt", "--check", str(path)]) == 1  # so a file with one is not canonical
    assert main(["fmt", "--write", str(path)]) == 0
    assert path.read_bytes() == format_source(CARTPOLE).encode()


def test_a_bom_leaves_positions_alone():
    text = "\ufeff" + LET % "x + nope"
    line, column, message = error(text)
    assert (line, column, message) == (3, 15, "unknown name 'nope'")


@pytest.mark.parametrize("data, offset, where", [
    (b'intuition a for "CartPole-v1" {\n  description "caf\xe9"\n}\n', 50, "2:19"),
    (b"\xff\xfeintuition", 0, "1:1"),  # UTF-16
    (b"# \xc3\n", 2, "1:3"),  # cut-off sequence
])
def test_other_encodings_are_rejected_with_the_byte_offset(tmp_path: Path, data, offset, where):
    path = tmp_path / "enc.intuit"
    path.write_bytes(data)
    with pytest.raises(ShireError) as info:
        check_file(path)
    (d,) = info.value.errors
    assert d.render().startswith(f"{path}:{where}: error: not UTF-8 text: ")
    assert f"at byte {offset} (byte 0x{data[offset]:02x})" in d.message
    assert main(["fmt", str(path)]) == 1


def test_unreadable_file_is_an_error(tmp_path: Path):
    with pytest.raises(ShireError, match="cannot read file"):
        check_file(tmp_path / "nowhere.intuit")
    with pytest.raises(ShireError, match="cannot read file"):
        check_file(tmp_path)  # a directory


def test_env_that_cannot_be_made(monkeypatch):
    from shire_dsl.lang.passes import scope

    def broken(env_id, env_kwargs=None):
        raise UnknownEnv(env_id, [], "DependencyNotInstalled: box2d is not installed")

    monkeypatch.setattr(scope, "env_spaces", broken)
    with pytest.raises(ShireError) as info:
        check_source(CARTPOLE, "c.intuit")
    assert any(d.message == "environment 'CartPole-v1' cannot be made: DependencyNotInstalled: "
               "box2d is not installed" for d in info.value.errors)
