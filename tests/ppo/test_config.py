"""Run configs: presets, layering, and one-line errors that name the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shire_dsl.cli import main
from shire_dsl.ppo import CoefSchedule, ConfigError, PPOConfig, parse_schedule, resolve_config
from shire_dsl.ppo.config import FIELDS, make_config
from shire_dsl.ppo.config_sources import config_to_toml, load_saved_config, parse_override, read_config_file
from tests.profiles import examples

ROOT = Path(__file__).resolve().parents[2]


def test_presets_follow_the_zoo_and_the_grid():
    c = resolve_config("CartPole-v1")
    assert (c.num_envs, c.num_steps, c.batch_size, c.n_epochs) == (8, 32, 256, 20)
    assert (c.gamma, c.gae_lambda, c.learning_rate) == (0.98, 0.8, 1e-3)
    m = resolve_config("MountainCar-v0")
    assert (m.num_envs, m.num_steps, m.n_epochs, m.gamma, m.gae_lambda) == (16, 16, 4, 0.99, 0.98)
    assert m.normalize_obs
    lunar = resolve_config("LunarLander-v3")  # the grid's setting, not the Zoo's 16 x 1024
    assert (lunar.num_envs, lunar.num_steps, lunar.batch_size, lunar.ent_coef) == (8, 128, 128, 0.01)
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


AWKWARD = 'quote " apostrophe \' back\\slash\nnew line\ttab \x00\x1f\x7f ünïcödé 🚀 \u2028 """ \'\'\''

# A value for every field, each different from its default, strings as awkward as TOML gets.
EVERY_FIELD: dict[str, object] = {
    "env_id": "Cart" + AWKWARD, "total_steps": 2**53 + 1, "seed": 2**31 - 1,
    "num_envs": 3, "num_steps": 7, "vector_env": "async",
    "batch_size": 5, "n_epochs": 2, "learning_rate": 0.1 + 0.2, "anneal_lr": True,
    "adam_eps": 5e-324, "gamma": 0.999999999999, "gae_lambda": 0.0, "clip_coef": 1e300,
    "anneal_clip": True, "value_clip": 0.3, "ent_coef": 1 / 3, "ent_decay_steps": 800_000, "vf_coef": 0.25,
    "max_grad_norm": 2.5, "target_kl": 0.015, "norm_adv": False,
    "normalize_obs": True, "normalize_reward": True, "obs_clip": 5.5, "reward_clip": 7.25,
    "hidden_sizes": (17, 3, 9), "log_std_init": -0.5,
    "intuition": "path with \"quotes\"\nand a newline/ünï 🚀.intuit", "intuition_coef": 0.0,
    "intuition_schedule": "until_reward:-195.5", "intuition_detach": True,
    "intuition_trust": "advantage", "intuition_trust_prior": 0.25, "intuition_trust_rate": 2.5,
    "intuition_trust_memory": 5000.0,
    "intuition_trust_ablate": True,
    "intuition_trust_patience": 0.2,
    "intuition_trust_competence": 0.5,
    "fused_update": False,
    "solved_reward": -110.0, "solve_window": 10, "solve_eval_episodes": 3,
    "solve_recheck_episodes": 4, "stop_on_solve": True, "eval_deterministic": False,
    "final_eval_episodes": 0, "checkpoint_every": 0, "tensorboard": True,
    "guide": "prior beta 2 floor 0.2", "greedy_every": 4096, "greedy_episodes": 3,
    "solve_stop": "greedy",
}
if "env_kwargs" in FIELDS:  # added for custom envs: a table, with awkward keys and values
    EVERY_FIELD["env_kwargs"] = {"gravity": -9.81, "title": AWKWARD, "key with \"quote\"": [1, 2]}


def test_every_field_round_trips_through_toml(tmp_path):
    assert set(EVERY_FIELD) == FIELDS, "give every config field a non-default value here"
    config = make_config(EVERY_FIELD)
    defaults = PPOConfig(env_id="x")
    assert all(getattr(config, k) != getattr(defaults, k) for k in FIELDS)
    path = tmp_path / "config.toml"
    path.write_text(config_to_toml(config), encoding="utf-8")
    tomllib.loads(path.read_text(encoding="utf-8"))  # valid TOML
    back = load_saved_config(path)
    assert back == config
    assert back.env_id == "Cart" + AWKWARD and back.intuition == EVERY_FIELD["intuition"]
    assert back.adam_eps == 5e-324 and back.total_steps == 2**53 + 1


def test_unset_fields_round_trip_as_comments(tmp_path):
    config = PPOConfig(env_id="CartPole-v1")
    text = config_to_toml(config)
    assert "# solved_reward = (unset)" in text and "# target_kl = (unset)" in text
    path = tmp_path / "config.toml"
    path.write_text(text)
    assert load_saved_config(path) == config


@given(st.text(alphabet=st.characters(blacklist_categories=("Cs",)), min_size=1))
@settings(max_examples=examples(200), deadline=None)
def test_any_string_round_trips(text):
    config = make_config({"env_id": text, "intuition": text})
    assert make_config(tomllib.loads(config_to_toml(config))) == config


NON_FINITE = ["nan", "inf", "-inf", "+inf", "1e400", "-1e999"]


@pytest.mark.parametrize("raw", NON_FINITE)
@pytest.mark.parametrize("key", ["solved_reward", "learning_rate", "intuition_coef", "log_std_init",
                                 "target_kl", "gae_lambda"])
def test_non_finite_numbers_are_rejected_naming_the_key(tmp_path, key, raw):
    with pytest.raises(ConfigError, match=f"^{key}: .*finite"):  # --set
        parse_override(f"{key}={raw}")
    path = tmp_path / "run.toml"  # a config file
    path.write_text(f"{key} = {raw}\n")
    with pytest.raises(ConfigError, match=f"^{key}: .*finite"):
        resolve_config("CartPole-v1", read_config_file(path))
    with pytest.raises(ConfigError, match=f"^{key}: .*finite"):  # a saved config.toml
        load_saved_config(path)
    with pytest.raises(ConfigError, match=f"^{key}: .*finite"):  # text that reaches the model
        resolve_config("CartPole-v1", overrides={key: raw.replace("1e400", "inf")})


def test_non_finite_inside_a_list_names_the_position():
    with pytest.raises(ConfigError, match=r"^hidden_sizes\[1\]: must be a finite number"):
        resolve_config("CartPole-v1", {"hidden_sizes": [64, float("nan")]})


def test_lone_surrogates_are_rejected_not_crashed_on():
    with pytest.raises(ConfigError, match=r"^env_id: not valid text"):
        make_config({"env_id": "bad \ud800"})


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
    assert parse_schedule("constant") == ("constant", None, None)
    assert parse_schedule("linear:1000") == ("linear", 1000.0, None)
    assert parse_schedule("until_reward:195.5") == ("until_reward", 195.5, 10)
    assert parse_schedule("until_reward:195.5:100") == ("until_reward", 195.5, 100)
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


def test_defaults_are_complete_and_are_sb3s():
    required = [k for k, f in PPOConfig.model_fields.items() if f.is_required()]
    assert required == ["env_id"]  # every other field has a default
    c = PPOConfig(env_id="Anything-v0")
    assert all(getattr(c, k) == f.default for k, f in PPOConfig.model_fields.items() if k != "env_id")
    # Stable-Baselines3's PPO defaults, field by field.
    assert (c.num_steps, c.batch_size, c.n_epochs, c.learning_rate) == (2048, 64, 10, 3e-4)
    assert (c.gamma, c.gae_lambda, c.clip_coef, c.value_clip) == (0.99, 0.95, 0.2, None)
    assert (c.ent_coef, c.vf_coef, c.max_grad_norm, c.target_kl) == (0.0, 0.5, 0.5, None)
    assert (c.norm_adv, c.hidden_sizes, c.log_std_init, c.num_envs) == (True, (64, 64), 0.0, 1)
    assert c.resolved_solved_reward is None  # not a paper env: no SSR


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
        ("solved_reward = nan\n", [], "solved_reward: must be a finite number (got nan)"),
        ("gamma = inf\n", [], "gamma: must be a finite number (got inf)"),
        ("", ["--set", "solved_reward=nan"], "solved_reward: must be a finite number"),
        ("", ["--solved-reward", "nan"], "solved_reward: must be a finite number"),
        ("", ["--intuition-coef", "inf"], "intuition_coef: must be a finite number"),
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
    from shire_dsl.ppo.config_sources import read_config_file

    monkeypatch.chdir(tmp_path)  # relative intuition paths fall back to the repo root
    examples = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.toml"))
    assert examples
    for path in examples:
        values = read_config_file(path)
        config = resolve_config(None, values)
        if config.intuition:
            assert resolve_intuition_path(config.intuition, config.env_id).is_file()


def test_until_reward_window_is_one_definition_from_the_file_or_the_flag():
    from shire_dsl.guide import compile_source
    from shire_dsl.ppo.run import resolve_intuition

    until = CoefSchedule(1.0, "until_reward", 100.0, window=3)
    assert until.recent_mean([]) is None
    assert until.recent_mean([500.0, 10.0, 20.0, 30.0]) == 20.0  # the last 3, not all 4
    assert until.recent_mean([7.0]) == 7.0
    base = resolve_config("CartPole-v1")
    text = (ROOT / "intuitions" / "cartpole_angvel.intuit").read_text()
    for loss, flag, window in [("schedule until_reward 90 over 30 episodes", None, 30),
                               ("schedule until_reward 90", None, 10),
                               ("schedule until_reward 90", "until_reward:80:40", 40)]:
        aux = compile_source(_with_loss(text, loss), "x.intuit")
        cfg = base.model_copy(update={"intuition_schedule": flag})
        config, schedule = resolve_intuition(cfg, aux)
        assert (schedule.kind, schedule.window) == ("until_reward", window)
        assert parse_schedule(config.intuition_schedule)[2] == window  # saved with the run


def _with_loss(text: str, clause: str) -> str:
    lines = [ln for ln in text.splitlines() if not ln.strip().startswith("loss ")]
    end = max(i for i, ln in enumerate(lines) if ln.strip() == "}")
    return "\n".join([*lines[:end], f"  loss hinge {clause}", *lines[end:]]) + "\n"
