"""``shire compile`` and ``shire inspect`` on every shipped intuition and on bad input."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest
import torch

from shire_dsl.cli import main
from shire_dsl.compiler import runtime
from shire_dsl.explain.trace import trace
from shire_dsl.guide import load
from shire_dsl.io.bif import read_bif
from tests.compiler.helpers import ROOT, SHIPPED, TEST_NETS, obs_tensor

NET = {p.stem: p for p in TEST_NETS}
BAD = ROOT / "tests" / "lang" / "bad" / "cycle.intuit"


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    out = tmp_path_factory.mktemp("build") / "kernels"
    paths = [*SHIPPED, NET["hidden_chain"], NET["box_free"], NET["soft_cases"]]
    assert main(["compile", *map(str, paths), "-o", str(out), "-q"]) == 0
    return out, paths


def test_compile_writes_kernel_table_and_bif_for_every_file(compiled):
    out, paths = compiled
    names = sorted(f.name for f in out.iterdir())
    assert names == sorted(f"{p.stem}{ext}" for p in paths for ext in (".py", ".pt", ".bif"))
    assert not [f for f in out.parent.iterdir() if f.name.endswith(".tmp")]


@pytest.mark.parametrize("index", range(len(SHIPPED) + 3))
def test_bif_reads_back_with_the_same_cpts(compiled, index):
    out, paths = compiled
    path = paths[index]
    it = load(path)
    model = read_bif(out / f"{path.stem}.bif")
    assert model.check_model()
    for node in it.ir.nodes:
        cpd = model.get_cpds(node.name)
        assert cpd.state_names[node.name] == list(node.states)
        assert list(cpd.variables[1:]) == list(node.parents)
        values = cpd.get_values()  # [states, parent combinations], first parent most significant
        np.testing.assert_allclose(values.T, np.asarray(node.table), atol=1e-12)
    for s in it.ir.states:
        np.testing.assert_allclose(model.get_cpds(s.name).get_values(), 1 / len(s.states))


def test_table_file_and_standalone_kernel_module(compiled):
    out, _ = compiled
    for path in SHIPPED:
        it = load(path)
        data = torch.load(out / f"{path.stem}.pt", weights_only=True)
        torch.testing.assert_close(data["table"], it.table)
        assert data["evidence"][0] == it.ir.evidence_label(0)
        assert data["configs"][-1] == it.ir.config_label(it.ir.n_configs - 1)
        assert (data["intuition"], data["env_id"]) == (it.name, it.env_id)
        # The written module imports on its own and computes what the in-memory kernel does.
        spec = importlib.util.spec_from_file_location(f"kernel_{path.stem}", out / f"{path.stem}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        obs = obs_tensor(it, 100)
        torch.testing.assert_close(module.encode(obs), it.encode(obs))
        assert torch.equal(runtime.kernel_table(module), it.table)  # the printed TABLE is exact
        assert it.name == module.NAME and it.env_id == module.ENV_ID


@pytest.mark.slow
def test_big_tables_are_read_from_the_pt_file(tmp_path):
    out = tmp_path / "k"
    assert main(["compile", str(NET["functions"]), "-o", str(out), "-q"]) == 0
    spec = importlib.util.spec_from_file_location("kernel_functions", out / "functions.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.TABLE is None  # 331776 x 2 entries: not embedded
    obs = torch.randn(20, 4)
    it = load(NET["functions"])
    torch.testing.assert_close(module.encode(obs), it.encode(obs))
    torch.testing.assert_close(runtime.kernel_table(module), it.table)


def test_compile_into_an_existing_directory_keeps_other_files(tmp_path):
    out = tmp_path / "k"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["compile", str(SHIPPED[0]), "-o", str(out), "-q"]) == 0
    assert (out / "keep.txt").read_text() == "mine"
    assert (out / f"{SHIPPED[0].stem}.py").exists()


def test_failed_compile_leaves_no_half_written_outputs(tmp_path, monkeypatch, capsys):
    import shire_dsl.io.bif as bridge

    def broken(ir, path):
        path.write_text("network half {")  # partway through, then it fails
        raise OSError("disk full")

    monkeypatch.setattr(bridge, "write_bif", broken)
    for out in (tmp_path / "new", tmp_path / "existing"):
        if out.name == "existing":
            out.mkdir()
        assert main(["compile", str(SHIPPED[0]), "-o", str(out), "-q"]) == 1
        assert "disk full" in capsys.readouterr().err
        assert (not out.exists()) or list(out.iterdir()) == []
    assert sorted(f.name for f in tmp_path.iterdir()) == ["existing"]  # no temp dirs left


def test_compile_with_errors_writes_nothing_and_exits_1(tmp_path, capsys):
    out = tmp_path / "k"
    assert main(["compile", str(SHIPPED[0]), str(BAD), "-o", str(out)]) == 1
    assert not out.exists()
    err = capsys.readouterr().err
    assert "cycle.intuit:" in err and "error:" in err


def test_compile_usage_errors(tmp_path, capsys):
    assert main(["compile", str(tmp_path / "missing.intuit"), "-o", str(tmp_path / "k")]) == 2
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["compile", str(SHIPPED[0]), "-o", str(f)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_inspect_every_shipped_file(path, capsys):
    it = load(path)
    assert main(["inspect", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"intuition {it.name} for {it.env_id}" in text
    for node in it.ir.nodes:
        assert f"node {node.name}" in text
    assert "compiled table q(c | e)" in text
    assert it.ir.evidence_label(it.ir.n_evidence - 1) in text
    assert it.ir.config_label(0) in text

    assert main(["inspect", str(path), "--dot"]) == 0
    dot = capsys.readouterr().out
    assert dot.startswith("digraph") and dot.count("->") == sum(len(n.parents) for n in it.ir.nodes)

    assert main(["inspect", str(path), "--kernel"]) == 0
    assert capsys.readouterr().out.strip() == it.kernel_source.strip()

    obs = obs_tensor(it, 5)[3]
    values = str(int(obs)) if obs.dim() == 0 else ",".join(f"{float(v)!r}" for v in obs)
    assert main(["inspect", str(path), f"--obs={values}"]) == 0
    trace = capsys.readouterr().out
    assert "abstract states:" in trace and "preferred:" in trace
    for s in it.ir.states:
        assert f"  {s.name} " in trace


def test_trace_matches_the_kernel():
    it = load(next(p for p in SHIPPED if p.stem == "taxi"))
    t = trace(it, 328)
    assert t.preferred == int(it.preferred_action(torch.tensor([328]))[0])
    assert dict((n, v) for _k, n, v in t.values)["goal_row"] == 4.0
    q = it.q(torch.tensor([328]), torch.float64)[0]
    assert list(t.q.values()) == pytest.approx(q.tolist())
    swim = load(next(p for p in SHIPPED if p.stem == "swimmer"))
    row = [0.0, 0.3, -0.2, 0, 0, 0, 0, 0]
    t = trace(swim, row)
    assert t.preferred == swim.preferred_action(torch.tensor([row])).int().tolist()[0]
    soft = load(NET["soft_multi"])
    t = trace(soft, [-0.5, 0.001])
    assert len(t.evidence) > 1 and abs(sum(w for _, w in t.evidence) - 1) < 1e-9
    assert "mixture" in t.render()


def test_inspect_bad_input(capsys):
    assert main(["inspect", str(BAD)]) == 1
    assert "cycle" in capsys.readouterr().err
    cart = str(SHIPPED[0])
    for flag, message in [("--obs=1,2", "have 4 components"), ("--obs=1,a,3,4", "value 2 ('a') is not"),
                          ("--obs=1,,3,4", "comma-separated"), ("--obs=nan,0,0,0", "not a finite"),
                          ]:
        assert main(["inspect", cart, flag]) == 2
        assert message in capsys.readouterr().err
    taxi = str(next(p for p in SHIPPED if p.stem == "taxi"))
    assert main(["inspect", taxi, "--obs=1,2"]) == 2
    assert main(["inspect", taxi, "--obs=500"]) == 2
    assert main(["inspect", taxi, "--obs=2.5"]) == 2
    assert "integers 0 to 499" in capsys.readouterr().err


def test_inspect_trace_of_a_let_that_is_nan_exits_1(capsys):
    assert main(["inspect", str(NET["guarded"]), "--obs=-1,0,0.5,0"]) == 1
    assert "let 'root' is NaN" in capsys.readouterr().err


def test_console_script_runs():
    result = subprocess.run([sys.executable, "-m", "shire_dsl", "inspect", str(SHIPPED[0]), "--dot"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("digraph")
