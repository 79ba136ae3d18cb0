"""Every command that writes a file: a missing folder is made (never an internal error), a
path that cannot be a folder is refused in one line with exit 2 before any work, and an
existing file is overwritten only with --force (fit over its own input: --in-place or
--force, with a backup kept). Also ``export -q`` is silent and its SB3 model has the run's
n_envs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shire_dsl.cli import main

CARTPOLE = "cartpole"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "cp"
    assert main(["train", "--env", "CartPole-v1", "--intuition", CARTPOLE, "--steps", "256", "-q",
                 "--num-envs", "2", "--set", "num_steps=128", "--set", "batch_size=64",
                 "--set", "n_epochs=1", "--set", "final_eval_episodes=0", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def npz(tmp_path_factory) -> Path:
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("data") / "d.npz"
    np.savez(path, obs=rng.normal(0, 0.1, (200, 4)), actions=rng.integers(0, 2, 200))
    return path


def _commands(run_dir: Path, npz: Path, intuit: Path) -> dict[str, callable]:
    """Each writer, as argv for an output path."""
    return {
        "new": lambda out: ["new", "--env", "CartPole-v1", "-o", str(out)],
        "fit": lambda out: ["fit", str(intuit), "--npz", str(npz), "-o", str(out)],
        "export": lambda out: ["export", str(run_dir), "-o", str(out.with_suffix(".pt")), "-q"],
        "explain --plot": lambda out: ["explain", str(run_dir), "--episodes", "1", "--plot",
                                       str(out.with_suffix(".png")), "-q"],
        "explain --suggest": lambda out: ["explain", str(run_dir), "--episodes", "1", "--suggest",
                                          "-o", str(out)],
    }


@pytest.fixture
def intuit(tmp_path) -> Path:
    from shire_dsl import registry

    path = tmp_path / "in.intuit"
    path.write_text(registry.resolve_intuition(CARTPOLE).read_text())
    return path


@pytest.mark.parametrize("command", ["new", "fit", "export", "explain --plot", "explain --suggest"])
def test_a_missing_folder_is_made(command, run_dir, npz, intuit, tmp_path, capsys):
    out = tmp_path / "no" / "such" / "x.intuit"
    argv = _commands(run_dir, npz, intuit)[command](out)
    assert main(argv) == 0, capsys.readouterr().err
    assert out.parent.is_dir()
    if command != "explain --suggest":  # it writes only a convincing split
        assert any(out.parent.iterdir())


@pytest.mark.parametrize("command", ["new", "fit", "export", "explain --plot", "explain --suggest"])
def test_a_path_under_a_file_is_refused_in_one_line(command, run_dir, npz, intuit, tmp_path, capsys,
                                                    monkeypatch):
    import shire_dsl.explain.suggest as suggest

    def no_analysis(*args, **kwargs):
        raise AssertionError("the output path is checked before the analysis")

    monkeypatch.setattr(suggest, "suggest_run", no_analysis)
    (tmp_path / "afile").write_text("")
    argv = _commands(run_dir, npz, intuit)[command](tmp_path / "afile" / "x.intuit")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a file, not a folder" in err and "internal error" not in err


@pytest.mark.parametrize("command", ["new", "fit", "export", "explain --plot", "explain --suggest"])
def test_an_existing_file_is_overwritten_only_with_force(command, run_dir, npz, intuit, tmp_path, capsys):
    out = tmp_path / "taken.intuit"
    argv = _commands(run_dir, npz, intuit)[command](out)
    target = Path(argv[argv.index("-o") + 1] if "-o" in argv else argv[argv.index("--plot") + 1])
    target.write_text("mine")
    assert main(argv) == 2
    assert "exists (pass --force to overwrite it)" in capsys.readouterr().err
    assert target.read_text() == "mine"
    assert main([*argv, "--force"]) == 0
    if command != "explain --suggest":
        assert target.read_bytes() != b"mine"


def test_fit_over_its_own_input_needs_in_place_and_keeps_a_backup(npz, intuit, capsys):
    written = intuit.read_text()
    assert main(["fit", str(intuit), "--npz", str(npz), "-o", str(intuit)]) == 2
    assert "is INTUIT itself: pass --in-place (or --force)" in capsys.readouterr().err
    assert intuit.read_text() == written
    assert main(["fit", str(intuit), "--npz", str(npz), "--in-place"]) == 0
    backup = intuit.with_name("in.intuit.bak")
    assert backup.read_text() == written and "samples" in intuit.read_text()
    assert f"the old file is kept as {backup}" in capsys.readouterr().err
    assert main(["fit", str(intuit), "--npz", str(npz), "-o", str(intuit), "--force"]) == 0
    assert intuit.with_name("in.intuit.bak.2").is_file()  # the first backup is not overwritten
    assert main(["fit", str(intuit), "--npz", str(npz), "--in-place", "-o", "other.intuit"]) == 2


@pytest.mark.slow  # an ONNX export, about 9 s
def test_export_quiet_says_nothing_and_sb3_gets_the_run_s_n_envs(run_dir, tmp_path, capfd):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("onnxscript")
    from stable_baselines3 import PPO

    argv = ["export", str(run_dir), "-q", "-o", str(tmp_path / "p.onnx"), "-o", str(tmp_path / "sb3")]
    assert main(argv) == 0
    out, err = capfd.readouterr()
    assert (out, err) == ("", "")
    assert PPO.load(tmp_path / "sb3" / "model.zip", device="cpu").n_envs == 2
