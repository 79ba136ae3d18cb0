"""``--env-kwargs`` wherever an env is made: the checker validates the spaces of the env the
kwargs make (FrozenLake-v1 has 16 states, 64 with ``map_name=8x8``), and check, inspect,
rollout, train, explain and export all take the flag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import shire_dsl
from shire_dsl.cli import main
from shire_dsl.lang import ShireError, check_file
from shire_dsl.lang.envs import env_spaces

FROZEN = Path(__file__).parent / "data" / "frozenlake_8x8.intuit"
EIGHT = ["--env-kwargs", "map_name=8x8"]
DECODE_ERROR = "decode radices multiply to 64, but FrozenLake-v1's observation is Discrete(16)"


def test_the_checker_reads_the_spaces_the_kwargs_give():
    assert env_spaces("FrozenLake-v1").obs_n == 16
    assert env_spaces("FrozenLake-v1", {"map_name": "8x8"}).obs_n == 64
    assert check_file(FROZEN, {"map_name": "8x8"}).env.obs_n == 64
    with pytest.raises(ShireError) as info:
        check_file(FROZEN)
    assert [d.message for d in info.value.errors] == [DECODE_ERROR]


def test_load_is_cached_per_kwargs():
    assert shire_dsl.load(FROZEN, env_kwargs={"map_name": "8x8"}).ir.n_evidence == 2
    with pytest.raises(ShireError, match="Discrete\\(16\\)"):
        shire_dsl.load(FROZEN)


def test_check(capsys):
    assert main(["check", str(FROZEN), *EIGHT]) == 0
    assert "ok: intuition frozen_8x8 for FrozenLake-v1" in capsys.readouterr().out
    assert main(["check", str(FROZEN)]) == 1
    assert DECODE_ERROR in capsys.readouterr().err
    assert main(["check", str(FROZEN), "--format", "json", "--env-kwargs", "map_name=9x9"]) == 1
    (diag,) = json.loads(capsys.readouterr().out)
    assert diag["message"] == ("environment 'FrozenLake-v1' cannot be made with env kwargs "
                               "{'map_name': '9x9'}: KeyError: '9x9'")
    assert main(["check", str(FROZEN), "--env-kwargs", "map-name=8x8"]) == 2
    assert "expected KEY=VALUE with KEY a Python name" in capsys.readouterr().err


def test_inspect_obs(capsys):
    assert main(["inspect", str(FROZEN), "--obs", "15", *EIGHT]) == 0  # top-right corner
    assert "preferred: env action 1 (move=down)" in capsys.readouterr().out
    assert main(["inspect", str(FROZEN), "--obs", "64", *EIGHT]) == 2
    assert "integers 0 to 63" in capsys.readouterr().err
    assert main(["inspect", str(FROZEN), "--obs", "15"]) == 1


def test_rollout(capsys):
    argv = ["rollout", str(FROZEN), "--episodes", "2", "--json", *EIGHT, "--env-kwargs", "is_slippery=false"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["intuition_mean"] == 1.0  # right, then down: the goal
    assert main(["rollout", str(FROZEN), "--episodes", "1"]) == 1


def test_train_checks_the_intuition_against_the_kwargs_env(capsys):
    assert main(["train", "--env", "FrozenLake-v1", "--intuition", str(FROZEN), "--print-config"]) == 2
    assert DECODE_ERROR in capsys.readouterr().err
    assert main(["train", "--intuition", str(FROZEN), *EIGHT, "--print-config"]) == 0
    out = capsys.readouterr().out
    assert 'env_id = "FrozenLake-v1"' in out and '[env_kwargs]\nmap_name = "8x8"' in out


@pytest.fixture(scope="module")
def frozen_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("frozen") / "run"
    assert main(["train", "--env", "FrozenLake-v1", "--intuition", str(FROZEN), *EIGHT, "--steps", "256",
                 "--seed", "1", "--out", str(run), "-q", "--set", "num_steps=128", "--set", "num_envs=2",
                 "--set", "batch_size=64", "--set", "final_eval_episodes=0"]) == 0
    return run


def test_explain_uses_the_runs_kwargs_and_takes_more(frozen_run, capsys):
    assert main(["explain", str(frozen_run), "--episodes", "2", "--json"]) == 0
    (ex,) = json.loads(capsys.readouterr().out)
    assert ex["env_id"] == "FrozenLake-v1" and ex["steps"] > 0
    assert main(["explain", str(frozen_run), "--episodes", "1", "--env-kwargs", "is_slippery=false"]) == 0
    capsys.readouterr()
    assert main(["explain", str(frozen_run), "--env-kwargs", "map_name=4x4"]) == 2
    assert "the policy does not fit FrozenLake-v1 made with env kwargs" in capsys.readouterr().err


def test_eval_takes_kwargs(frozen_run, capsys):
    assert main(["eval", str(frozen_run), "--episodes", "2", "--env-kwargs", "is_slippery=false"]) == 0
    assert "FrozenLake-v1: return" in capsys.readouterr().out
    assert main(["eval", str(frozen_run), "--env-kwargs", "map_name=4x4"]) == 2
    assert "does not fit" in capsys.readouterr().err


def test_export_takes_kwargs(frozen_run, tmp_path, capsys):
    assert main(["export", str(frozen_run), "-o", str(tmp_path / "p.pt"),
                 "--env-kwargs", "is_slippery=false"]) == 0
    assert (tmp_path / "p.pt").is_file()
    assert main(["export", str(frozen_run), "-o", str(tmp_path / "q.pt"),
                 "--env-kwargs", "map_name=4x4"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not fit" in err


def test_env_kwargs_add_up_across_the_layers(tmp_path, capsys):
    zoo = tmp_path / "z.yml"
    zoo.write_text("FrozenLake-v1:\n  n_steps: 64\n  env_kwargs:\n    map_name: 8x8\n    is_slippery: true\n")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[env_kwargs]\nis_slippery = false\nsuccess_rate = 0.5\n')
    assert main(["train", "--env", "FrozenLake-v1", "--hyperparams", str(zoo), "--config", str(cfg),
                 "--env-kwargs", "success_rate=0.9", "--intuition", str(FROZEN), "--print-config"]) == 0
    out = capsys.readouterr().out
    assert '[env_kwargs]\nmap_name = "8x8"\nis_slippery = false\nsuccess_rate = 0.9\n' in out


def test_sb3_policy_takes_env_kwargs(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from shire_dsl.sb3 import IntuitionPolicy

    venv = DummyVecEnv([lambda: gym.make("FrozenLake-v1", map_name="8x8")])
    kw = dict(intuition=str(FROZEN), env_kwargs={"map_name": "8x8"})
    model = PPO(IntuitionPolicy, venv, policy_kwargs=kw, n_steps=64, batch_size=64, device="cpu")
    model.save(tmp_path / "m.zip")
    assert PPO.load(tmp_path / "m.zip", device="cpu").policy.env_kwargs == {"map_name": "8x8"}
    with pytest.raises(ShireError, match="Discrete\\(16\\)"):
        PPO(IntuitionPolicy, venv, policy_kwargs=dict(intuition=str(FROZEN)), device="cpu")


def test_one_parser_reads_json_and_key_value_everywhere(tmp_path, capsys):
    from shire_dsl.cli import env_kwargs

    assert env_kwargs.parse(["map_name=8x8", '{"is_slippery": false}']) == {
        "map_name": "8x8", "is_slippery": False}
    assert main(["check", str(FROZEN), "--env-kwargs", '{"map_name": "8x8"}']) == 0
    out = tmp_path / "c.intuit"
    assert main(["new", "--env", "CartPole-v1", "--env-kwargs", "sutton_barto_reward=true",
                 "-o", str(out)]) == 0
    assert "sutton_barto_reward" in out.read_text()
    capsys.readouterr()
    for bad in ('{"map-name": 1}', "[1]", "{1"):
        assert main(["check", str(FROZEN), "--env-kwargs", bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("shire check: error: --env-kwargs") and "Traceback" not in err


WITH = FROZEN.read_text().replace('for "FrozenLake-v1"',
                                  'for "FrozenLake-v1" with map_name = "8x8", is_slippery = false')


def test_an_intuition_declares_its_env_kwargs_and_every_command_reads_them(tmp_path, capsys):
    from shire_dsl.lang import format_source
    from shire_dsl.lsp import analysis

    path = tmp_path / "f.intuit"
    path.write_text(WITH)
    checked = check_file(path)
    assert checked.env.obs_n == 64 and checked.env_kwargs == {"map_name": "8x8", "is_slippery": False}
    assert format_source(WITH) == WITH  # fmt keeps the clause as written
    assert analysis.diagnostics(WITH, str(path)) == []  # the language server checks against 8x8
    assert main(["check", str(path)]) == 0
    assert main(["rollout", str(path), "--episodes", "2", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["intuition_mean"] == 1.0  # 8x8, not slippery
    assert main(["train", "--intuition", str(path), "--print-config"]) == 0
    assert '[env_kwargs]\nmap_name = "8x8"\nis_slippery = false' in capsys.readouterr().out
    assert main(["train", "--intuition", str(path), "--env-kwargs", "is_slippery=true",
                 "--print-config"]) == 0
    assert 'is_slippery = true' in capsys.readouterr().out  # the flag is laid over the file's
    assert main(["check", str(path), "--env-kwargs", "map_name=4x4"]) == 1


def test_new_with_env_kwargs_prints_a_next_command_that_works(tmp_path, capsys, monkeypatch):
    import shlex

    out = tmp_path / "n.intuit"
    assert main(["new", "--env", "FrozenLake-v1", "--env-kwargs", '{"map_name": "8x8"}', "-o", str(out)]) == 0
    assert 'for "FrozenLake-v1" with map_name = "8x8" {' in out.read_text()
    listed = [out, tmp_path / "m.intuit"]
    assert main(["new", "--env", "FrozenLake-v1", "--env-kwargs", '{"desc": ["SFF", "FHF", "FFG"]}',
                 "-o", str(listed[1])]) == 0  # a list has no .intuit spelling: the flag goes along
    for line in capsys.readouterr().err.splitlines():
        commands = line.split("next: ", 1)[1].split(" && ")
        for command in commands:
            argv = shlex.split(command)
            assert argv[0] == "shire" and main(argv[1:]) == 0, command


def test_fit_reads_the_runs_env_kwargs_and_takes_the_flag(frozen_run, tmp_path, capsys):
    out = tmp_path / "fitted.intuit"
    assert main(["fit", str(FROZEN), "--run", str(frozen_run), "--episodes", "2", "-o", str(out)]) == 0
    assert main(["check", str(out), *EIGHT]) == 0
    rng = np.random.default_rng(0)
    npz = tmp_path / "d.npz"
    np.savez(npz, obs=rng.integers(0, 64, 50), actions=rng.integers(0, 4, 50))
    assert main(["fit", str(FROZEN), "--npz", str(npz)]) == 2  # the 16-state map: decode fails
    assert main(["fit", str(FROZEN), "--npz", str(npz), *EIGHT]) == 0
