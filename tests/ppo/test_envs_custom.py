"""Any Gymnasium env: a custom env defined in this very module, named ``module:Env-vN`` in an
.intuit header and on the command line, made with env kwargs from the CLI and from TOML."""

from __future__ import annotations

import json
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from shire_dsl.cli import main
from shire_dsl.ppo import resolve_config
from shire_dsl.ppo.config_sources import config_to_toml, load_saved_config
from shire_dsl.ppo.envs import env_space_info, make_vec_env, reward_threshold

MADE_WITH: list[dict] = []  # the kwargs of every LineEnv this process made


class LineEnv(gym.Env):
    """Walk along a line to a goal: obs [goal - position], actions 0 (left) and 1 (right)."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, goal: float = 1.0, step_size: float = 0.5):
        MADE_WITH.append(dict(goal=goal, step_size=step_size))
        self.goal, self.step_size = float(goal), float(step_size)
        self.observation_space = spaces.Box(-100.0, 100.0, (1,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.position = 0.0

    def _obs(self) -> np.ndarray:
        return np.array([self.goal - self.position], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = float(self.np_random.uniform(-1.0, 1.0))
        return self._obs(), {}

    def step(self, action):
        self.position += self.step_size if int(action) == 1 else -self.step_size
        reached = abs(self.goal - self.position) < self.step_size
        return self._obs(), (0.0 if reached else -1.0), reached, False, {}


ENV_NAME = "ShireLine-v0"
ENV_ID = f"{__name__}:{ENV_NAME}"
if ENV_NAME not in gym.registry:
    gym.register(ENV_NAME, entry_point=f"{__name__}:LineEnv", max_episode_steps=50,
                 reward_threshold=-8.0)

INTUITION = f"""
intuition line_walker for "{ENV_ID}" {{
  observe to_goal = obs[0]
  state side {{behind, ahead}} = threshold(to_goal, 0.0)
  node move {{left, right}} given side {{
    behind: 0.9, 0.1
    ahead: 0.1, 0.9
  }}
  actions discrete {{
    0: move=left
    1: move=right
  }}
  loss hinge margin 1.0 coef 0.5
}}
"""


def test_module_ids_make_registered_envs_with_kwargs():
    MADE_WITH.clear()
    envs = make_vec_env(ENV_ID, 2, env_kwargs=dict(goal=7.0))
    obs, _ = envs.reset(seed=0)
    envs.close()
    assert MADE_WITH[-2:] == [dict(goal=7.0, step_size=0.5)] * 2
    assert obs.shape == (2, 1) and (obs > 5.0).all()
    assert env_space_info(ENV_ID, dict(goal=2.0)).discrete_actions
    assert reward_threshold(ENV_ID) == -8.0


def test_reward_threshold_is_the_default_solved_reward():
    assert resolve_config("Acrobot-v1").resolved_solved_reward == -100.0
    assert resolve_config(ENV_ID).resolved_solved_reward == -8.0
    assert resolve_config("Pendulum-v1").resolved_solved_reward is None  # none registered
    assert resolve_config("Acrobot-v1", overrides={"solved_reward": -90}).resolved_solved_reward == -90
    assert resolve_config("CartPole-v1").resolved_solved_reward == 500.0  # the paper's SSR first


def test_env_kwargs_round_trip_through_the_saved_toml(tmp_path):
    config = resolve_config(ENV_ID, overrides={"env_kwargs": {"goal": 3.5, "step_size": 0.25}})
    (tmp_path / "config.toml").write_text(config_to_toml(config))
    assert load_saved_config(tmp_path / "config.toml").env_kwargs == {"goal": 3.5, "step_size": 0.25}


def test_a_custom_env_trains_from_the_cli_with_its_intuition_and_env_kwargs(tmp_path):
    intuit = tmp_path / "line.intuit"
    intuit.write_text(INTUITION)
    assert main(["check", str(intuit)]) == 0
    toml = tmp_path / "run.toml"
    toml.write_text("total_steps = 512\nnum_steps = 128\nbatch_size = 64\nn_epochs = 2\n"
                    "final_eval_episodes = 4\n\n[env_kwargs]\nstep_size = 0.25\n")
    MADE_WITH.clear()
    out = tmp_path / "run"
    rc = main(["train", "--env", ENV_ID, "--intuition", str(intuit), "--config", str(toml),
               "--env-kwargs", "goal=4", "--out", str(out), "--quiet"])
    assert rc == 0
    assert MADE_WITH and all(m == dict(goal=4, step_size=0.25) for m in MADE_WITH)  # train + eval
    saved = load_saved_config(out / "config.toml")
    assert saved.env_id == ENV_ID and saved.env_kwargs == {"goal": 4, "step_size": 0.25}
    result = json.loads((out / "result.json").read_text())
    assert result["solved_reward"] == -8.0  # from the env's registration
    MADE_WITH.clear()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert MADE_WITH and all(m["goal"] == 4 for m in MADE_WITH)
    MADE_WITH.clear()  # explain rolls out on the env the run trained on, kwargs included
    assert main(["explain", str(out), "--episodes", "2"]) == 0
    assert MADE_WITH and all(m == dict(goal=4, step_size=0.25) for m in MADE_WITH)


def test_the_default_run_directory_of_a_module_id_is_one_portable_name(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from shire_dsl.ppo.plan import default_run_dir

    monkeypatch.chdir(tmp_path)
    for env_id in (ENV_ID, "ALE/Pong-v5"):
        d = default_run_dir(SimpleNamespace(env_id=env_id, intuition="line.intuit", seed=3))
        assert d.parent == Path("runs") and ":" not in d.name and "/" not in d.name
        assert d.name.startswith(env_id.replace(":", "_").replace("/", "_") + "-line-s3-")


def test_bad_env_kwargs_and_unimportable_modules_are_usage_errors(tmp_path, capsys):
    assert main(["train", "--env", "CartPole-v1", "--env-kwargs", "no-equals", "--steps", "8"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main(["train", "--env", "no_such_module_xyz:Thing-v0", "--steps", "8"]) == 2
    assert "cannot import" in capsys.readouterr().err


@pytest.mark.parametrize("env_id", ["no_such_module_xyz:Thing-v0", f"{__name__}:NoSuchEnv-v0"])
def test_check_reports_a_module_id_it_cannot_resolve(tmp_path, env_id, capsys):
    intuit = tmp_path / "bad.intuit"
    intuit.write_text(INTUITION.replace(ENV_ID, env_id))
    assert main(["check", str(intuit)]) == 1
    assert env_id in capsys.readouterr().err
