"""What a new user trips over (issue 35, item 6): each class of mistake is caught once, in the
code every command shares, and said in one line with exit 2 (no internal error, no raw
errno): a seed out of range, env kwargs the env rejects, a damaged checkpoint, an output
path that cannot be written. Beyond those: flags that need an intuition, --resume on a run
with nothing to resume, Ctrl-C, and the small things of the same finding list."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from shire_dsl.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--steps", "256", "-q", "--num-envs", "2", "--set", "num_steps=128", "--set", "batch_size=64",
        "--set", "n_epochs=1", "--set", "final_eval_episodes=0"]


def _train(out: Path, *extra: str) -> list[str]:
    return ["train", "--env", "CartPole-v1", *TINY, *extra, "--out", str(out)]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "cp"
    assert main(_train(out)) == 0
    return out


@pytest.fixture(scope="module")
def npz(tmp_path_factory) -> Path:
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("data") / "d.npz"
    np.savez(path, obs=rng.normal(0, 0.1, (200, 4)), actions=rng.integers(0, 2, 200))
    return path


def _one_line_usage_error(capsys, *said: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "internal error" not in err and "Errno" not in err, err
    for text in said:
        assert text in err, err
    return err


# -- seeds ---------------------------------------------------------------------------------
def _seeded(run_dir: Path, seed: str) -> dict[str, list[str]]:
    return {
        "eval": ["eval", str(run_dir), "--episodes", "1", "--seed", seed],
        "explain": ["explain", str(run_dir), "--episodes", "1", "--seed", seed],
        "fit --run": ["fit", "cartpole", "--run", str(run_dir), "--episodes", "1", "--seed", seed],
        "rollout": ["rollout", "cartpole", "--episodes", "1", "--seed", seed],
        "train": ["train", "--env", "CartPole-v1", "--seed", seed, "--print-config"],
        "bench": ["bench", "--dry-run", "--rows", "cartpole", "--seed-list", seed],
    }


@pytest.mark.parametrize("seed", ["-1", str(2**31)])
@pytest.mark.parametrize("command", ["eval", "explain", "fit --run", "rollout", "train", "bench"])
def test_a_seed_out_of_range_is_refused_in_one_line_by_every_command(command, seed, run_dir, capsys):
    assert main(_seeded(run_dir, seed)[command]) == 2
    _one_line_usage_error(capsys, seed, "seed")


def test_every_seed_flag_is_checked_by_the_one_rule():
    from shire_dsl.cli.vocab import SEED_FLAGS, SEED_MAX
    from shire_dsl.ppo.config import PPOConfig

    seeded = {a.dest for p in _subparsers().values() for a in p._actions if "seed" in a.dest
              and a.dest != "seeds"}  # bench --seeds N is a count
    assert seeded <= set(SEED_FLAGS)
    assert PPOConfig(env_id="CartPole-v1", seed=SEED_MAX).seed == SEED_MAX


# -- env kwargs the env rejects --------------------------------------------------------------
@pytest.mark.parametrize("command", ["train", "train --set", "train --config", "eval", "explain",
                                     "export", "new"])
def test_env_kwargs_the_env_rejects_are_one_diagnostic(command, run_dir, tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text('env_id = "CartPole-v1"\n[env_kwargs]\nfoo = 1\n')
    argv = {
        "train": _train(tmp_path / "r", "--env-kwargs", "foo=1"),
        "train --set": _train(tmp_path / "r", "--set", "env_kwargs={foo = 1}"),
        "train --config": ["train", "--config", str(config), *TINY, "--out", str(tmp_path / "r")],
        "eval": ["eval", str(run_dir), "--episodes", "1", "--env-kwargs", "foo=1"],
        "explain": ["explain", str(run_dir), "--episodes", "1", "--env-kwargs", "foo=1"],
        "export": ["export", str(run_dir), "-o", str(tmp_path / "p.pt"), "--env-kwargs", "foo=1"],
        "new": ["new", "--env", "CartPole-v1", "--env-kwargs", "foo=1"],
    }[command]
    assert main(argv) == 2
    _one_line_usage_error(capsys, "CartPole-v1", "'foo'", "cannot be made with env kwargs")
    assert not (tmp_path / "r").exists() and not (tmp_path / "p.pt").exists()


# -- a damaged checkpoint --------------------------------------------------------------------
@pytest.fixture
def damaged(run_dir, tmp_path) -> Path:
    out = tmp_path / "damaged"
    shutil.copytree(run_dir, out)
    (out / "result.json").unlink()  # a run killed mid-copy: --resume would continue it
    ckpt = out / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    return out


@pytest.mark.parametrize("command", ["eval", "explain", "fit --run", "export", "train --resume"])
def test_a_damaged_checkpoint_is_said_to_be_damaged(command, damaged, npz, tmp_path, capsys):
    argv = {
        "eval": ["eval", str(damaged), "--episodes", "1"],
        "explain": ["explain", str(damaged), "--episodes", "1"],
        "fit --run": ["fit", "cartpole", "--run", str(damaged), "--episodes", "1"],
        "export": ["export", str(damaged), "-o", str(tmp_path / "p.pt")],
        "train --resume": ["train", "--resume", str(damaged), "-q"],
    }[command]
    assert main(argv) == 2
    _one_line_usage_error(capsys, "checkpoint.pt", "damaged or incomplete")


def test_the_checkpoint_reader_says_damaged_for_any_cut(run_dir, tmp_path):
    from shire_dsl.io.fsio import DamagedFile
    from shire_dsl.io.runlog import load_checkpoint

    data = (run_dir / "checkpoint.pt").read_bytes()
    for cut in (0, 10, len(data) // 3, len(data) - 1):
        path = tmp_path / f"c{cut}.pt"
        path.write_bytes(data[:cut])
        with pytest.raises(DamagedFile, match="damaged or incomplete"):
            load_checkpoint(path)
    with pytest.raises(FileNotFoundError):  # absent is not damaged: callers say "no checkpoint"
        load_checkpoint(tmp_path / "none.pt")


# -- output paths, before any work -----------------------------------------------------------
@pytest.mark.parametrize("command", ["train under a file", "train onto a file", "compile", "bench"])
def test_an_output_path_that_cannot_be_a_folder_is_refused_before_any_work(command, tmp_path, capsys,
                                                                          monkeypatch):
    from shire_dsl.ppo import run as run_module

    def no_work(*args, **kwargs):
        raise AssertionError("the output path is checked before any work")

    monkeypatch.setattr(run_module.Run, "__init__", no_work)
    afile = tmp_path / "README.md"
    afile.write_text("mine")
    argv = {
        "train under a file": _train(afile / "x"),
        "train onto a file": _train(afile),
        "compile": ["compile", "cartpole", "-o", str(afile / "x")],
        "bench": ["bench", "--rows", "cartpole", "--seeds", "1", "-o", str(afile / "x")],
    }[command]
    assert main(argv) == 2
    _one_line_usage_error(capsys, str(afile))
    assert afile.read_text() == "mine"


def test_explain_plot_checks_its_format_before_the_analysis(run_dir, tmp_path, capsys, monkeypatch):
    import shire_dsl.explain as explain

    def no_analysis(*args, **kwargs):
        raise AssertionError("the plot's format is checked before the analysis")

    monkeypatch.setattr(explain, "explain_run", no_analysis)
    assert main(["explain", str(run_dir), "--plot", str(tmp_path / "p.txt")]) == 2
    _one_line_usage_error(capsys, "p.txt", ".png")


# -- flags that need an intuition ------------------------------------------------------------
@pytest.mark.parametrize("flag", [["--intuition-coef", "0.5"], ["--intuition-detach"],
                                  ["--intuition-schedule", "linear:1000"]])
def test_intuition_flags_without_an_intuition_are_refused(flag, tmp_path, capsys):
    assert main(["train", "--env", "CartPole-v1", *flag, "--print-config"]) == 2
    _one_line_usage_error(capsys, flag[0], "--intuition")
    assert main(["train", "--env", "CartPole-v1", *flag, "--intuition", "cartpole",
                 "--print-config"]) == 0


# -- --resume with nothing to resume ---------------------------------------------------------
def test_resume_of_a_finished_run_says_there_is_nothing_to_resume(run_dir, capsys):
    before = (run_dir / "result.json").read_bytes()
    assert main(["train", "--resume", str(run_dir)]) == 2
    _one_line_usage_error(capsys, "finished", "nothing to resume")
    assert (run_dir / "result.json").read_bytes() == before


def test_resume_of_a_folder_with_only_its_config_says_it_starts_from_the_beginning(run_dir, tmp_path,
                                                                                  capsys):
    out = tmp_path / "only-config"
    out.mkdir()
    shutil.copy(run_dir / "config.toml", out / "config.toml")
    assert main(["train", "--resume", str(out)]) == 0
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "from step 0" in err
    assert (out / "result.json").is_file()


# -- Ctrl-C ----------------------------------------------------------------------------------
def test_ctrl_c_checkpoints_then_says_where_it_stopped_and_how_to_resume(tmp_path, capsys, monkeypatch):
    from shire_dsl.io.runlog import load_checkpoint
    from shire_dsl.ppo.algorithm import PPO

    real = PPO.iterate
    calls = []

    def iterate(self):
        calls.append(1)
        if len(calls) == 2:  # Ctrl-C in the middle of the second update
            os.kill(os.getpid(), signal.SIGINT)
        return real(self)

    monkeypatch.setattr(PPO, "iterate", iterate)
    out = tmp_path / "r"
    argv = ["train", "--env", "CartPole-v1", "--steps", "1024", "--num-envs", "2", "--set",
            "num_steps=64", "--set", "batch_size=64", "--set", "n_epochs=1", "--set",
            "final_eval_episodes=0", "--set", "checkpoint_every=100", "--out", str(out), "-q"]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "stopped at update 2 (256 steps)" in err, err
    assert f"shire train --resume {out}" in err
    assert load_checkpoint(out / "checkpoint.pt")["update"] == 2  # the update it was in finished
    assert not (out / "result.json").exists()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    monkeypatch.setattr(PPO, "iterate", real)
    assert main(["train", "--resume", str(out), "-q"]) == 0
    assert json.loads((out / "result.json").read_text())["updates"] == 8


# -- help, usage and names -------------------------------------------------------------------
def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return dict(next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices)


def test_every_argument_has_help_text():
    for name, parser in _subparsers().items():
        for action in parser._actions:
            assert action.help, (name, action.dest)


def test_compile_usage_shows_out_as_required():
    usage = _subparsers()["compile"].format_usage()
    assert " -o DIR " in usage and "[-o DIR]" not in usage


def test_fit_takes_a_shipped_name(npz, capsys):
    assert main(["fit", "cartpole_angvel", "--npz", str(npz)]) == 0
    assert "intuition cartpole_angvel" in capsys.readouterr().out


def test_fit_in_place_is_refused_on_a_shipped_name(npz, capsys):
    from shire_dsl import registry

    shipped = registry.resolve_intuition("cartpole")
    before = shipped.read_bytes()
    assert main(["fit", "cartpole", "--npz", str(npz), "--in-place"]) == 2
    _one_line_usage_error(capsys, "shipped")
    assert shipped.read_bytes() == before


def test_bench_refuses_a_set_value_as_train_does(capsys):
    assert main(["train", "--env", "CartPole-v1", "--set", "n_epochs=abc", "--print-config"]) == 2
    said = capsys.readouterr().err
    assert main(["bench", "--dry-run", "--rows", "cartpole", "--set", "CartPole-v1:n_epochs=abc"]) == 2
    err = _one_line_usage_error(capsys, "CartPole-v1:n_epochs=abc")
    assert said.split("config: ")[1] in err  # the same words as train's


def test_a_shipped_file_has_one_path_whichever_way_it_is_named(run_dir, capsys):
    from shire_dsl import registry

    names = {registry.resolve_intuition(n) for n in
             ("cartpole_angvel", "cartpole_angvel.intuit", "intuitions/cartpole_angvel.intuit")}
    names.add(registry.default_intuition("CartPole-v1"))
    names.add(registry.resolve_intuition("default", "CartPole-v1"))
    assert len(names) == 1
    assert main(["explain", str(run_dir), "--episodes", "1"]) == 0  # scored against the default
    assert f"intuition {names.pop()};" in capsys.readouterr().out


def test_compile_s_old_spelling_still_meets_the_required_out(tmp_path, capsys):
    assert main(["compile", "cartpole", "--output", str(tmp_path / "k"), "-q"]) == 0
    with pytest.raises(SystemExit) as info:
        main(["compile", "cartpole"])
    assert info.value.code == 2
    assert "-o/--out" in capsys.readouterr().err
