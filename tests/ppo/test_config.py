"""Run configs: presets, layering, and one-line errors that name the key."""

from __future__ import annotations

import pytest

from shire_dsl.cli import main
from shire_dsl.ppo import CoefSchedule, ConfigError, PPOConfig, parse_schedule, resolve_config
from shire_dsl.ppo.config import config_to_toml, load_saved_config, parse_override


def test_presets_follow_the_zoo():
    c = resolve_config("CartPole-v1")
    assert (c.num_envs, c.num_steps, c.batch_size, c.n_epochs) == (8, 32, 256, 20)
    assert (c.gamma, c.gae_lambda, c.learning_rate) == (0.98, 0.8, 1e-3)
    m = resolve_config("MountainCar-v0")
    assert (m.num_envs, m.num_steps, m.n_epochs, m.gamma, m.gae_lambda) == (16, 16, 4, 0.99, 0.98)
    assert m.normalize_obs
    lunar = resolve_config("LunarLander-v3")
    assert (lunar.num_envs, lunar.num_steps, lunar.batch_size, lunar.ent_coef) == (16, 1024, 64, 0.01)
    s = resolve_config("Swimmer-v5")
    assert (s.num_envs, s.num_steps, s.batch_size, s.learning_rate, s.gamma) == (
        4, 1024, 256, 6e-4, 0.9999)
    assert s.normalize_obs
    assert not resolve_config("Taxi-v4").normalize_obs  # one-hot observations
    assert resolve_config("Pendulum-v1").num_steps == 2048  # SB3 defaults elsewhere


def test_layering_file_then_overrides():
    c = resolve_config("CartPole-v1", {"n_epochs": 5, "seed": 3}, {"seed": 7})
    assert (c.n_epochs, c.seed, c.num_envs) == (5, 7, 8)
    assert c.resolved_solved_reward == 500.0
    assert resolve_config("CartPole-v1", overrides={"solved_reward": 50}).resolved_solved_reward == 50


def test_saved_config_round_trips(tmp_path):
    c = resolve_config("Swimmer-v5", overrides={"target_kl": 0.02, "intuition_schedule": "linear:5000"})
    path = tmp_path / "config.toml"
    path.write_text(config_to_toml(c))
    assert load_saved_config(path) == c


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"n_epoch": 3}, "unknown key 'n_epoch' (did you mean 'n_epochs'?)"),
        ({"num_envs": 0}, "num_envs:"),
        ({"gamma": 1.5}, "gamma:"),
        ({"learning_rate": -1.0}, "learning_rate:"),
        ({"batch_size": 10_000}, "batch_size: 10000 is larger than a rollout"),
        ({"vector_env": "threads"}, "vector_env:"),
        ({"intuition_schedule": "linear"}, "intuition_schedule:"),
        ({"seed": "abc"}, "seed:"),
        ({"hidden_sizes": [64, 0]}, "hidden_sizes:"),
    ],
)
def test_bad_values_name_the_key(values, needle):
    with pytest.raises(ConfigError) as err:
        resolve_config("CartPole-v1", file_values=values)
    assert needle in str(err.value)
    assert "\n" not in str(err.value)


def test_schedules():
    assert parse_schedule("constant") == ("constant", None)
    assert parse_schedule("linear:1000") == ("linear", 1000.0)
    assert parse_schedule("until_reward:195.5") == ("until_reward", 195.5)
    for bad in ("linear", "linear:-3", "until_reward:x", "cosine:3", "constant:1"):
        with pytest.raises(ValueError):
            parse_schedule(bad)
    lin = CoefSchedule(2.0, "linear", 100.0)
    assert [lin(s, None) for s in (0, 50, 100, 200)] == [2.0, 1.0, 0.0, 0.0]
    until = CoefSchedule(1.0, "until_reward", 100.0)
    assert until(0, None) == 1.0 and until(10, 99.0) == 1.0
    assert until(20, 100.0) == 0.0
    assert until(30, 5.0) == 0.0  # latched off for good


def test_parse_override_reads_toml_values():
    assert parse_override("n_epochs=4") == ("n_epochs", 4)
    assert parse_override("normalize_obs=true") == ("normalize_obs", True)
    assert parse_override("hidden_sizes=[32, 32]") == ("hidden_sizes", [32, 32])
    assert parse_override("env_id=CartPole-v1") == ("env_id", "CartPole-v1")
    assert parse_override("target_kl=none") == ("target_kl", None)


def test_defaults_are_complete():
    PPOConfig(env_id="Anything-v0")  # every field but env_id has a default


def _cli(capsys, argv):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.mark.parametrize(
    ("toml", "extra", "needle"),
    [
        ("n_epochs = 4\nbogus = 1\n", [], "unknown key 'bogus'"),
        ("num_steps = 0\n", [], "num_steps:"),
        ("gamma = = 2\n", [], "invalid TOML"),
        ("", ["--set", "clip_coef=-1"], "clip_coef:"),
        ("", ["--set", "nope=1"], "unknown key 'nope'"),
        ("", ["--set", "justtext"], "expected key=value"),
        ("", ["--intuition-schedule", "sometimes"], "intuition_schedule:"),
        ("", ["--steps", "0"], "total_steps:"),
    ],
)
def test_cli_bad_config_exits_2_with_one_line(tmp_path, capsys, toml, extra, needle):
    cfg = tmp_path / "run.toml"
    cfg.write_text(toml)
    code, _out, err = _cli(capsys, ["train", "--env", "CartPole-v1", "--config", str(cfg),
                                    "--out", str(tmp_path / "run"), "-q", *extra])
    assert code == 2
    assert needle in err
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_cli_usage_errors(tmp_path, capsys):
    code, _, err = _cli(capsys, ["train", "--env", "NoSuchEnv-v9", "-q"])
    assert code == 2 and "env_id: unknown environment 'NoSuchEnv-v9'" in err
    code, _, err = _cli(capsys, ["train", "-q"])
    assert code == 2 and "no environment" in err
    code, _, err = _cli(capsys, ["train", "--env", "Pendulum-v1", "--intuition", "default", "-q"])
    assert code == 2 and "no default intuition for 'Pendulum-v1'" in err
    code, _, err = _cli(capsys, ["train", "--env", "CartPole-v1", "--intuition",
                                 str(tmp_path / "missing.intuit"), "-q"])
    assert code == 2 and "no such file" in err
    code, _, err = _cli(capsys, ["train", "--resume", str(tmp_path), "--seed", "3"])
    assert code == 2 and "drop --seed" in err
    code, _, err = _cli(capsys, ["train", "--resume", str(tmp_path)])
    assert code == 2 and "not a run directory" in err
    code, _, err = _cli(capsys, ["eval", str(tmp_path)])
    assert code == 2 and "not a run directory" in err
    code, _, err = _cli(capsys, ["train", "--env", "Taxi-v4", "--set", "normalize_obs=true",
                                 "--out", str(tmp_path / "taxi"), "-q"])
    assert code == 2 and "normalize_obs" in err and "Traceback" not in err


def test_example_run_configs_are_valid(monkeypatch, tmp_path):
    from pathlib import Path

    from shire_dsl.cli.train_cmds import resolve_intuition_path
    from shire_dsl.ppo.config import read_config_file

    monkeypatch.chdir(tmp_path)  # relative intuition paths fall back to the repo root
    examples = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.toml"))
    assert examples
    for path in examples:
        values = read_config_file(path)
        config = resolve_config(None, values)
        if config.intuition:
            assert resolve_intuition_path(config.intuition, config.env_id).is_file()
