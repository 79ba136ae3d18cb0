"""RL Zoo hyperparameter files: the Zoo's own entries, shire's presets, and every key that
cannot be mapped named with its file:line."""

from __future__ import annotations

from pathlib import Path

import pytest

from shire_dsl.cli import build_parser, main
from shire_dsl.cli.train_cmds import plan_train
from shire_dsl.ppo import zoo
from shire_dsl.ppo.config import FIELDS, ConfigError
from shire_dsl.ppo.config_sources import PRESETS, read_hyperparams, resolve_config, shipped_hyperparams

ZOO_FILE = Path(__file__).parent / "data" / "zoo_ppo.yml"


def plan(*argv: str):
    return plan_train(build_parser().parse_args(["train", *argv]))[0]


# What the Zoo's entries mean, written out by hand from SB3's PPO and VecNormalize arguments.
EXPECTED = {
    "CartPole-v1": dict(num_envs=8, total_steps=100_000, num_steps=32, batch_size=256, gae_lambda=0.8,
                        gamma=0.98, n_epochs=20, ent_coef=0.0, learning_rate=1e-3, anneal_lr=True,
                        clip_coef=0.2, anneal_clip=True, normalize_obs=False, normalize_reward=False),
    "MountainCar-v0": dict(num_envs=16, total_steps=1_000_000, num_steps=16, batch_size=64,
                           gae_lambda=0.98, gamma=0.99, n_epochs=4, ent_coef=0.0, learning_rate=3e-4,
                           anneal_lr=False, normalize_obs=True, normalize_reward=True),
    "Acrobot-v1": dict(num_envs=16, total_steps=1_000_000, num_steps=256, batch_size=64,
                       gae_lambda=0.94, gamma=0.99, n_epochs=4, ent_coef=0.0,
                       normalize_obs=True, normalize_reward=True),
    "LunarLander-v3": dict(num_envs=16, total_steps=1_000_000, num_steps=1024, batch_size=64,
                           gae_lambda=0.98, gamma=0.999, n_epochs=4, ent_coef=0.01, learning_rate=3e-4,
                           normalize_obs=False),
}


@pytest.mark.parametrize("env_id", sorted(EXPECTED))
def test_the_zoos_own_entries(env_id):
    config = plan("--hyperparams", str(ZOO_FILE), "--env", env_id, "--seed", "3")
    assert config.env_id == env_id and config.seed == 3
    for key, value in EXPECTED[env_id].items():
        assert getattr(config, key) == value, key


def test_the_key_is_the_env_when_no_env_is_given():
    config = plan("--hyperparams", str(ZOO_FILE), "--hyperparams-key", "Acrobot-v1")
    assert config.env_id == "Acrobot-v1" and config.num_steps == 256


def test_the_entry_replaces_the_preset_and_flags_still_win():
    # LunarLander's preset (8 envs x 128 steps, lr 5e-4) does not leak into the Zoo's entry.
    config = plan("--hyperparams", str(ZOO_FILE), "--env", "LunarLander-v3", "--set", "n_epochs=7")
    assert (config.num_envs, config.num_steps, config.learning_rate, config.n_epochs) == (16, 1024, 3e-4, 7)


def test_presets_are_the_shipped_zoo_file():
    path = shipped_hyperparams()
    assert path.is_file() and path.name == "ppo.yml"
    entries = zoo.read_entries(path.read_text(encoding="utf-8"), str(path))
    assert set(entries) == set(PRESETS)
    for env_id in PRESETS:
        assert read_hyperparams(path, env_id) == PRESETS[env_id]
        assert resolve_config(env_id) == resolve_config(env_id, preset=read_hyperparams(path, env_id))
        assert plan("--env", env_id) == plan("--env", env_id, "--hyperparams", str(path))


def test_the_lunarlander_preset_is_the_measured_setting():
    c = resolve_config("LunarLander-v3")
    assert (c.num_envs, c.num_steps, c.batch_size, c.n_epochs, c.learning_rate, c.total_steps) == (
        8, 128, 128, 10, 5e-4, 500_000)


def test_taxi_uses_shire_keys_in_zoo_format():
    c = resolve_config("Taxi-v4")
    assert (c.ent_decay_steps, c.norm_adv) == (800_000, False)
    assert (c.normalize_obs, c.normalize_reward) == (False, True)


POLICY_KWARGS = '''\
Pendulum-v1:
  policy: 'MlpPolicy'
  n_envs: 4
  n_steps: 256
  normalize: "{'norm_obs': True, 'norm_reward': False, 'clip_obs': 5.0}"
  learning_rate: 1e-3
  clip_range_vf: 0.3
  policy_kwargs: "dict(log_std_init=-2,
                       ortho_init=True,
                       activation_fn=nn.Tanh,
                       net_arch=dict(pi=[32, 32], vf=[32, 32]))"
'''


def test_policy_kwargs_and_normalize_text_are_read_without_eval(tmp_path):
    f = tmp_path / "p.yml"
    f.write_text(POLICY_KWARGS)
    c = plan("--hyperparams", str(f), "--env", "Pendulum-v1")
    assert c.hidden_sizes == (32, 32) and c.log_std_init == -2.0
    assert (c.normalize_obs, c.normalize_reward, c.obs_clip) == (True, False, 5.0)
    assert c.learning_rate == 1e-3 and c.value_clip == 0.3  # 1e-3 is text to PyYAML


@pytest.mark.parametrize("text", [
    "dict(net_arch=[64, 64], activation_fn=nn.Tanh)",
    "dict(net_arch=[dict(pi=[64, 64], vf=[64, 64])])",  # SB3 before 1.8
    "{'net_arch': [64, 64]}",
])
def test_net_arch_forms(text):
    assert zoo._policy_kwargs(text) == {"hidden_sizes": (64, 64)}


def test_literal_parser_evaluates_nothing():
    for text in ("__import__('os').system('true')", "dict(**x)", "[i for i in range(3)]", "open('f')"):
        with pytest.raises(ValueError, match=r"not a (Python )?literal"):
            zoo.parse_literal(text)


BAD = [
    ("  use_sde: True\n", ":3: X-v0: the Zoo key 'use_sde' has no counterpart"),
    ("  policy: 'CnnPolicy'\n", ":3: X-v0: policy: 'CnnPolicy': shire trains an MLP policy"),
    ("  policy_kwargs: \"dict(activation_fn=nn.ReLU)\"\n",
     ":3: X-v0: policy_kwargs: activation_fn=nn.ReLU: shire's networks use tanh only"),
    ("  policy_kwargs: \"dict(net_arch=dict(pi=[64], vf=[32]))\"\n", ":3: X-v0: policy_kwargs: net_arch: pi"),
    ("  policy_kwargs: \"dict(ortho_init=False)\"\n", "ortho_init=False"),
    ("  learning_rate: lin_fast\n", ":3: X-v0: learning_rate: expected a number, got 'fast'"),
    ("  clip_range: exp_0.2\n", ":3: X-v0: clip_range: expected a number or lin_<number>"),
    ("  normalize: \"{'norm_obs': True, 'epsilon': 1e-4}\"\n", "VecNormalize argument 'epsilon'"),
    ("  n_envs: 2.5\n", ":3: X-v0: n_envs: expected a whole number"),
    ("  env_wrapper:\n    - gymnasium.wrappers.TimeAwareObservation\n", "the Zoo key 'env_wrapper'"),
]


@pytest.mark.parametrize(("line", "message"), BAD)
def test_unmappable_keys_are_one_line_errors_with_file_line(tmp_path, line, message):
    f = tmp_path / "bad.yml"
    f.write_text("X-v0:\n  n_steps: 8\n" + line)
    with pytest.raises(ConfigError) as info:
        read_hyperparams(f, "X-v0")
    text = str(info.value)
    assert "\n" not in text and text.startswith(str(f)) and message in text, text


def test_cli_errors_are_one_line(tmp_path, capsys):
    f = tmp_path / "bad.yml"
    f.write_text("CartPole-v1:\n  frame_stack: 4\n")
    assert main(["train", "--env", "CartPole-v1", "--hyperparams", str(f), "--print-config"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"shire train: error: config: {f}:2: CartPole-v1: the Zoo key 'frame_stack' has no "
                   "counterpart in shire's PPO (remove it, or see docs/configuration.md)")
    assert main(["train", "--env", "Acrobat-v1", "--hyperparams", str(ZOO_FILE)]) == 2
    assert "no entry 'Acrobat-v1' (did you mean 'Acrobot-v1'?" in capsys.readouterr().err
    f.write_text("CartPole-v1:\n  n_steps: [\n")
    assert main(["train", "--env", "CartPole-v1", "--hyperparams", str(f)]) == 2
    assert f"{f}:3: not valid YAML" in capsys.readouterr().err
    assert main(["train", "--env", "CartPole-v1", "--hyperparams-key", "CartPole-v1"]) == 2
    assert "give the file" in capsys.readouterr().err


def test_config_fields_pass_through_but_not_env_id(tmp_path):
    f = tmp_path / "x.yml"
    f.write_text("CartPole-v1:\n  solve_window: 7\n  env_id: Taxi-v4\n")
    with pytest.raises(ConfigError, match=":3: CartPole-v1: the Zoo key 'env_id'"):
        read_hyperparams(f, "CartPole-v1")
    f.write_text("CartPole-v1:\n  solve_window: 7\n")
    assert read_hyperparams(f, "CartPole-v1") == {"solve_window": 7}
    assert "env_id" in FIELDS


def test_print_config_is_the_saved_format(capsys):
    assert main(["train", "--env", "LunarLander-v3", "--intuition", "default", "--stop-on-solve",
                 "--seed", "0", "--print-config"]) == 0
    out = capsys.readouterr().out
    assert "num_envs = 8\n" in out and "num_steps = 128\n" in out and "learning_rate = 0.0005\n" in out
    assert "stop_on_solve = true\n" in out


def test_the_docs_name_every_zoo_key():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "configuration.md").read_text()
    for key in zoo.ZOO_KEYS:
        assert f"`{key}" in doc, key


@pytest.mark.parametrize("env_id", [
    "CartPole-v1", "MountainCar-v0", "Acrobot-v1",
    pytest.param("LunarLander-v3", marks=pytest.mark.slow),  # one rollout is 16 x 1024 steps
])
def test_the_zoos_entries_train(env_id, tmp_path):
    import json

    run = tmp_path / "run"
    assert main(["train", "--hyperparams", str(ZOO_FILE), "--env", env_id, "--steps", "1", "--seed", "0",
                 "--out", str(run), "-q", "--set", "final_eval_episodes=0"]) == 0
    result = json.loads((run / "result.json").read_text())
    assert result["total_steps"] == EXPECTED[env_id]["num_envs"] * plan(
        "--hyperparams", str(ZOO_FILE), "--env", env_id).num_steps  # one whole rollout


@pytest.mark.parametrize(("line", "message"), [
    ("  gamma: 2\n", ":3: X-v0: gamma: Input should be less than or equal to 1 (as gamma = 2.0)"),
    ("  clip_range: lin_-0.2\n",
     ":3: X-v0: clip_range: Input should be greater than 0 (as clip_coef = -0.2)"),
    ("  solve_window: 0\n", ":3: X-v0: solve_window: Input should be greater than or equal to 1"),
])
def test_values_out_of_range_are_named_at_their_line(tmp_path, line, message):
    f = tmp_path / "bad.yml"
    f.write_text("X-v0:\n  n_steps: 8\n" + line)
    with pytest.raises(ConfigError) as info:
        read_hyperparams(f, "X-v0")
    assert str(info.value).startswith(str(f)) and message in str(info.value), str(info.value)


def test_a_batch_larger_than_the_entrys_rollout_can_be_fixed_by_a_flag(tmp_path):
    f = tmp_path / "b.yml"
    f.write_text("CartPole-v1:\n  n_envs: 1\n  n_steps: 32\n  batch_size: 64\n")
    assert read_hyperparams(f, "CartPole-v1")["batch_size"] == 64
    assert plan("--hyperparams", str(f), "--env", "CartPole-v1", "--set", "batch_size=32").batch_size == 32
