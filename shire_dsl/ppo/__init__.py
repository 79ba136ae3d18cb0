"""A minimal, fast PPO that takes an auxiliary (intuition) loss through one hook.

The training side imports nothing from ``shire_dsl.lang`` or ``shire_dsl.compiler``: any
object with the :class:`AuxiliaryLoss` methods can be passed as ``aux``. Only run planning
(``plan``, what ``shire train`` calls) loads the intuition a run names.

    from shire_dsl.ppo import resolve_config, train, load_agent
    out = train(resolve_config("CartPole-v1", overrides={"total_steps": 20_000}), aux=None,
                run_dir="runs/cp")

``algorithm`` holds PPO itself (rollout, GAE, update; no file I/O; its ``state_dict``),
``run`` the run around it (resume, checkpoints, metrics, result.json), ``solve`` the solve
protocol, ``plan`` run planning (config layering, the intuition, eval defaults).
    agent = load_agent("runs/cp"); agent.act(raw_obs); agent.distribution(raw_obs)
"""

from shire_dsl.guide.auxiliary import AuxiliaryLoss, CoefSchedule, parse_schedule
from shire_dsl.ppo.agent import Agent, load_agent
from shire_dsl.ppo.algorithm import PPO
from shire_dsl.ppo.config import SOLVED_REWARD, ConfigError, PPOConfig
from shire_dsl.ppo.config_sources import PRESETS, load_saved_config, resolve_config
from shire_dsl.ppo.run import Run, TrainOutput, train

__all__ = [
    "PPO",
    "PRESETS",
    "SOLVED_REWARD",
    "Agent",
    "AuxiliaryLoss",
    "CoefSchedule",
    "ConfigError",
    "PPOConfig",
    "Run",
    "TrainOutput",
    "load_agent",
    "load_saved_config",
    "parse_schedule",
    "resolve_config",
    "train",
]
