"""The generated module: readable, sanitised, pointing back to the source; and load()'s cache."""

from __future__ import annotations

import ast as pyast
import re

import pytest
import torch

from shire_dsl.guide import compile_source, load
from tests.compiler.helpers import ROOT, SHIPPED


def test_comments_point_back_to_the_source_lines():
    it = load(next(p for p in SHIPPED if p.stem == "cartpole"))
    src = it.kernel_source
    lines = it.source.splitlines()
    n = next(i for i, line in enumerate(lines, 1) if line.strip().startswith("state lean"))
    assert f"# cartpole.intuit:{n}  state lean {{left, right}} = threshold(theta, 0.0)" in src
    for ref in re.findall(r"# cartpole\.intuit:(\d+)  (.*)", src):
        assert lines[int(ref[0]) - 1].strip() == ref[1]


def test_user_names_are_sanitised_and_user_text_never_becomes_code(tmp_path):
    # Names that are Python keywords or the kernel's own locals; a description and a file
    # name full of quotes, backslashes and a would-be code injection.
    text = '''intuition lambda for "CartPole-v1" {
      description "\\"\\"\\" ; import os; os.system('echo pwned') #"
      observe class = obs[0], torch = obs[1], obs_ = obs[2], dt = obs[3]
      let K = class + torch
      let v = where(K > 0 and not (dt < 0), obs_, -obs_)
      let cols = select(dt, v, K, 1)
      state def {lo, hi} = threshold(cols, 0.0)
      state return {a, b, c} = cases { a if v < -1  b if K != 0 or dt == 1  c otherwise }
      node import {no, yes} given def, return { default: 0.5, 0.5  (hi, a): 0.1, 0.9 }
      actions discrete { 0: import=no  1: import=yes }
    }'''
    path = tmp_path / "we'ird \"name\"\\.intuit"
    path.write_text(text)
    it = load(path)
    src = it.kernel_source
    tree = pyast.parse(src)
    assert "os.system" not in src and "pwned" not in src  # the description is not in the kernel
    names = {n.id for n in pyast.walk(tree) if isinstance(n, pyast.Name)}
    assert {"o_class", "o_torch", "l_K", "l_v", "l_cols", "s_def", "s_return"} <= names
    assert "class" not in names and "lambda" not in names
    for node in pyast.walk(tree):  # strings only as literals, never as calls of eval/exec
        if isinstance(node, pyast.Call) and isinstance(node.func, pyast.Name):
            assert node.func.id not in ("eval", "exec", "compile", "__import__", "open")
    assert str(path) == it.kernel.SOURCE_FILE
    obs = torch.randn(64, 4)
    obs[0] = torch.tensor([1.0, 1.0, 0.0, 1.0])
    q = it.q(obs)
    assert q.shape == (64, 2)


def test_load_caches_by_path_and_content(tmp_path):
    path = tmp_path / "c.intuit"
    text = SHIPPED[0].read_text()
    path.write_text(text)
    a = load(path)
    assert load(str(path)) is a
    assert load(tmp_path / "." / "c.intuit") is a
    path.write_text(text.replace("0.8, 0.2", "0.7, 0.3"))
    b = load(path)
    assert b is not a and float(b.table[0, 0]) == 0.7
    path.write_text(text)
    assert load(path) is a


def test_compile_source_exposes_the_api():
    it = compile_source(SHIPPED[0].read_text(), "cartpole.intuit")
    assert it.source.startswith("#")
    assert it.table.dtype == torch.float64 and it.table.shape == (2, 2)
    assert (it.name, it.env_id, it.coef, it.schedule, it.schedule_value) == (
        "cartpole", "CartPole-v1", 0.1, "constant", None)
    assert it.checked.name == "cartpole"
    # The kernel encodes: theta < 0 is lean=left (evidence 0), theta > 0 is lean=right.
    obs = torch.tensor([[0.0, 0.0, -0.1, 0.0], [0.0, 0.0, 0.1, 0.0]])
    assert it.kernel.encode(obs).tolist() == [0, 1]
    # kernel_source is the module that runs: executed on its own, it encodes the same.
    namespace: dict = {}
    exec(compile(it.kernel_source, "cartpole_kernel.py", "exec"), namespace)
    assert namespace["encode"](obs).tolist() == [0, 1]
    # prepare + loss is docs/design.md's hinge: max(0, m - y z) scaled by |2q - 1| = 0.6 per row,
    # m = 0.8 the file's margin.
    from shire_dsl.guide.policy_output import CategoricalOutput

    def policy(logits):  # a Categorical policy's output on the two observations
        return CategoricalOutput.from_logits(torch.tensor(logits))

    rows = it.prepare(obs)
    agree = policy([[50.0, -50.0], [-50.0, 50.0]])
    disagree = policy([[-50.0, 50.0], [50.0, -50.0]])
    uniform = policy([[0.0, 0.0], [0.0, 0.0]])
    assert abs(float(it.loss(rows, agree))) < 1e-6  # z = y: no pull
    assert it.checked.loss.margin == 0.8
    assert abs(float(it.loss(rows, disagree)) - 1.08) < 1e-6  # 0.6 * (0.8 + 1)
    assert abs(float(it.loss(rows, uniform)) - 0.48) < 1e-6  # 0.6 * (0.8 - 0)
    assert float(it.agreement(rows, agree)) == 1.0 and float(it.agreement(rows, disagree)) == 0.0


def test_intuition_losses_pickle():
    import pickle

    it = load(SHIPPED[0])
    again = pickle.loads(pickle.dumps(it))
    torch.testing.assert_close(again.table, it.table)
    obs = torch.randn(10, 4)
    torch.testing.assert_close(again.prepare(obs), it.prepare(obs))


def test_shipped_kernels_are_short_and_ruff_clean(tmp_path):
    """The generated module is the intuition only: every shipped one under 100 lines, and
    each passes the project's own ruff configuration."""
    import shutil
    import subprocess
    import sys

    lengths = {}
    for path in SHIPPED:
        it = load(path)
        (tmp_path / f"kernel_{path.stem}.py").write_text(it.kernel_source)
        lengths[path.stem] = it.kernel_source.count("\n")
        assert max(len(line) for line in it.kernel_source.splitlines()) <= 110, path.stem
        assert "v[" not in it.kernel_source, path.stem  # values by name, not position
    assert max(lengths.values()) < 100, lengths
    ruff = [sys.executable, "-m", "ruff"] if shutil.which("ruff") is None else ["ruff"]
    try:
        done = subprocess.run([*ruff, "check", "--no-cache", "--config", str(ROOT / "pyproject.toml"),
                               str(tmp_path)], capture_output=True, text=True, timeout=120)
    except FileNotFoundError:
        pytest.skip("ruff is not installed")
    if "No module named ruff" in done.stderr:
        pytest.skip("ruff is not installed")
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.parametrize(("stem", "most"), [("lunarlander", 70), ("cartpole", 45)])
def test_inspect_kernel_prints_a_short_module(stem, most, capsys):
    """``shire inspect intuitions/<stem>.intuit --kernel | wc -l``: the kernel holds only
    what the intuition says (the scaffolding every kernel shares is in the runtime)."""
    from shire_dsl.cli import main

    path = next(p for p in SHIPPED if p.stem == stem)
    assert main(["inspect", str(path), "--kernel"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("\n") <= most, printed
    assert "VALUES" not in printed and "functools" not in printed and "def _encode" not in printed


def test_line_map_leads_back_to_the_source_line():
    it = load(next(p for p in SHIPPED if p.stem == "cartpole"))
    lines = it.kernel_source.splitlines()
    spans = it.kernel.LINE_MAP
    assert spans
    for first, last, source_line in spans:
        assert first <= last
        assert lines[first - 1].lstrip().startswith(f"# cartpole.intuit:{source_line}")
    encode_line = next(i for i, line in enumerate(lines, 1) if "threshold(theta" in line
                       and line.startswith("    "))
    state_line = next(i for i, line in enumerate(it.source.splitlines(), 1) if "state lean" in line)
    assert any(a <= encode_line <= b and s == state_line for a, b, s in spans)
    # Whatever the file is called: compile_source's default "<input>", a name with a space.
    text = it.source
    for file in ("<input>", "my intuition.txt"):
        again = compile_source(text, file)
        assert [s for _a, _b, s in again.kernel.LINE_MAP] == [s for _a, _b, s in spans], file


def test_an_error_inside_the_kernel_names_the_intuit_line(monkeypatch):
    from shire_dsl.compiler import runtime

    it = compile_source("""intuition w for "CartPole-v1" {
      observe theta = obs[2]
      let turned = wrap(theta * 3)
      state lean {left, right} = threshold(turned, 0.0)
      node push {left, right} given lean { left: 0.8, 0.2  right: 0.2, 0.8 }
      actions discrete { 0: push=left  1: push=right }
    }""", "wrapped.intuit")

    def broken(x):
        raise RuntimeError("a torch op failed")

    monkeypatch.setattr(runtime, "wrap", broken)
    with pytest.raises(RuntimeError) as info:
        it.encode(torch.zeros(3, 4))
    notes = "\n".join(getattr(info.value, "__notes__", []))
    assert "generated from wrapped.intuit:3: let turned = wrap(theta * 3)" in notes, notes


def test_user_text_never_becomes_code_in_the_kernel(tmp_path):
    """The kernel is run with exec: a file name or a comment that holds a line break (\\n,
    or \\r, which Python also ends a line at) stays inside its comment or repr literal."""
    text = (ROOT / "intuitions" / "cartpole_angvel.intuit").read_text()
    lines = text.split("\n")
    i = next(k for k, line in enumerate(lines) if line.strip().startswith("state"))
    lines[i] += "  # end\rINJECTED_BY_COMMENT = 1"
    folder = tmp_path / "d\nINJECTED_BY_FOLDER = 1\n#"
    folder.mkdir()
    path = folder / "a\nINJECTED_BY_NAME = 1\n#.intuit"
    path.write_text("\n".join(lines), newline="")
    kernel = load(path).kernel
    assert not [k for k in vars(kernel) if k.startswith("INJECTED")]
