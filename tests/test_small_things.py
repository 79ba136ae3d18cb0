"""Issue 26's small things: --stop-on-solve without a Solved State Reward, `shire --version`
without torch, a file that is not an .npz, an unknown flag said by its command, and one rule
for the default rollout seed of every command that rolls out a run (shown in --help)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shire_dsl.cli import main

CARTPOLE = str(Path(__file__).resolve().parents[1] / "shire_dsl" / "intuitions" / "cartpole.intuit")


def test_stop_on_solve_without_a_solved_reward_is_refused_naming_the_flag(tmp_path, capsys):
    argv = ["train", "--env", "Pendulum-v1", "--stop-on-solve", "--steps", "64", "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "has no Solved State Reward" in err and "--solved-reward R" in err
    assert not (tmp_path / "r").exists()


def test_version_does_not_import_torch():
    code = ("import sys\nfrom shire_dsl.cli import main\ntry:\n    main(['--version'])\n"
            "except SystemExit:\n    pass\nprint('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines() == [out.stdout.split("\n")[0], "False"]
    assert out.stdout.startswith("shire-dsl ")


@pytest.mark.parametrize(("content", "said"), [
    (b"hello\n", "not an .npz file"),
    (None, "an .npy file (one array), not an .npz"),
])
def test_a_file_that_is_not_an_npz_says_so(content, said, tmp_path, capsys):
    path = tmp_path / "d.npz"
    if content is None:
        with path.open("wb") as f:
            np.save(f, np.zeros(3))
    else:
        path.write_bytes(content)
    assert main(["fit", CARTPOLE, "--npz", str(path)]) == 2
    err = capsys.readouterr().err
    assert said in err and "pickle" not in err and err.count("\n") == 1


def test_an_unknown_flag_is_said_by_its_command(capsys):
    with pytest.raises(SystemExit) as info:
        main(["fit", CARTPOLE, "--npz", "d.npz", "--bogus"])
    assert info.value.code == 2
    assert "shire fit: error: unrecognized arguments: --bogus" in capsys.readouterr().err


def _help(command: str, capsys) -> str:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    return " ".join(capsys.readouterr().out.split())


def test_every_rollout_seed_default_is_shown_in_help(capsys):
    rule = "(default: the seed of the run's final evaluation, its seed + 500,000"
    assert rule in _help("fit", capsys)
    assert rule in _help("explain", capsys)
    assert rule in _help("eval", capsys)
    rollout = _help("rollout", capsys)
    assert "no run to take one from) (default: 0)" in rollout


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "cp"
    assert main(["train", "--env", "CartPole-v1", "--intuition", "cartpole", "--steps", "256", "-q",
                 "--seed", "3", "--num-envs", "2", "--set", "num_steps=128", "--set", "batch_size=64",
                 "--set", "n_epochs=1", "--set", "final_eval_episodes=0", "--out", str(out)]) == 0
    return out


def test_fit_and_explain_default_to_the_run_s_final_evaluation_seed(run_dir, capsys, monkeypatch):
    from shire_dsl.explain import report
    from shire_dsl.ppo import agent as agent_module

    seen = []
    real_greedy, real_evaluate = report.greedy_episodes, agent_module.evaluate

    def greedy(agent, episodes, seed):
        seen.append(("explain", seed))
        return real_greedy(agent, episodes, seed)

    def evaluate(*args, **kwargs):
        seen.append(("evaluate", args[4]))  # (policy, obs_norm, env_id, episodes, seed)
        return real_evaluate(*args, **kwargs)

    monkeypatch.setattr(report, "greedy_episodes", greedy)
    monkeypatch.setattr(agent_module, "evaluate", evaluate)
    assert main(["explain", str(run_dir), "--episodes", "1", "--format", "json"]) == 0
    assert main(["fit", CARTPOLE, "--run", str(run_dir), "--episodes", "1"]) == 0
    assert main(["eval", str(run_dir), "--episodes", "1", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["seed"] == 500_003
    assert seen == [("explain", 500_003), ("evaluate", 500_003), ("evaluate", 500_003)]
