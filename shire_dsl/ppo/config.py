"""Every PPO hyperparameter in one pydantic model, validated (where the values come from,
presets, Zoo files, TOML and ``--set``: :mod:`shire_dsl.ppo.config_sources`).

Layering, lowest first: the model's defaults (Stable-Baselines3's PPO defaults), the preset
for the environment (an entry of the shipped ``hyperparams/ppo.yml``, or of the RL Zoo file
given with ``--hyperparams``), a ``--config run.toml`` file, then command-line overrides. Every
mistake (unknown key, wrong type, out-of-range value, a NaN or infinity anywhere) is a
:class:`ConfigError` whose message is one line naming the key. Saved configs are written
with tomli-w, so any string (quotes, newlines, any Unicode) reads back as it was.
"""

from __future__ import annotations

import math
import typing
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from shire_dsl.guide.auxiliary import parse_schedule
from shire_dsl.lang.model import TRUST_KINDS
from shire_dsl.registry import SOLVED_REWARD


class ConfigError(ValueError):
    """A bad run configuration; the message is one line a person can act on."""


# The paper's Solved State Rewards (and best-baseline rewards): the registry's.

# The per-env presets are shire_dsl/hyperparams/ppo.yml (RL Zoo format, read as a Zoo file
# is): the settings the benchmark grid runs. PRESETS is read from it below.


class PPOConfig(BaseModel):
    """One run's hyperparameters. Defaults are Stable-Baselines3's PPO defaults."""

    # allow_inf_nan=False: a NaN or infinity in any float field ("nan", "inf" too) is an
    # error; _finite_everywhere also catches them inside containers (lists, tables).
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False)

    env_id: str = Field(min_length=1, description="a Gymnasium id, or module:Env-vN")
    env_kwargs: dict[str, Any] = Field({}, description="keyword arguments of gymnasium.make")
    total_steps: int = Field(100_000, ge=1, description="rounded up to whole rollouts")
    seed: int = Field(0, ge=0, lt=2**31)

    # Rollouts
    num_envs: int = Field(1, ge=1, le=1024)
    num_steps: int = Field(2048, ge=1, description="steps per env per rollout")
    vector_env: Literal["sync", "async"] = "sync"

    # Update
    batch_size: int = Field(64, ge=1, description="minibatch size")
    n_epochs: int = Field(10, ge=1)
    learning_rate: float = Field(3e-4, gt=0, le=1)
    anneal_lr: bool = False
    adam_eps: float = Field(1e-5, gt=0)
    gamma: float = Field(0.99, gt=0, le=1)
    gae_lambda: float = Field(0.95, ge=0, le=1)
    clip_coef: float = Field(0.2, gt=0)
    anneal_clip: bool = False
    value_clip: float | None = Field(None, gt=0, description="None: no value clipping")
    ent_coef: float = Field(0.0, ge=0)
    ent_decay_steps: int | None = Field(
        None, gt=0, description="None: constant; else ent_coef falls linearly to 0 over N steps")
    vf_coef: float = Field(0.5, ge=0)
    max_grad_norm: float = Field(0.5, gt=0)
    target_kl: float | None = Field(None, gt=0, description="None: no early stop")
    norm_adv: bool = True
    fused_update: bool = Field(
        True, description="a Categorical policy's loss and gradient in closed form (ppo/head.py), "
        "and the networks' backward too, without autograd (ppo/backprop.py); "
        "false: plain autograd, the same numbers to the last bit")

    # Normalisation (the auxiliary loss always reads the raw observations)
    normalize_obs: bool = False
    normalize_reward: bool = False
    obs_clip: float = Field(10.0, gt=0)
    reward_clip: float = Field(10.0, gt=0)

    # Policy
    hidden_sizes: tuple[int, ...] = Field((64, 64), min_length=1)
    log_std_init: float = 0.0

    # Intuition loss (None: take the value from the intuition file)
    intuition: str | None = None
    intuition_coef: float | None = Field(None, ge=0)
    intuition_schedule: str | None = None
    intuition_detach: bool = False
    # Trust: how far to follow the intuition (None: the file's, else the default; docs/trust.md)
    intuition_trust: Literal[TRUST_KINDS] | None = None  # type: ignore[valid-type]
    intuition_trust_prior: float | None = Field(None, ge=0, le=1)
    intuition_trust_rate: float | None = Field(None, gt=0)
    intuition_trust_memory: float | None = Field(None, gt=0)
    # trust returns: drop rows whose removal raises the greedy return; halve a pull that has not
    # paid for this share of the step budget (0: never)
    intuition_trust_ablate: bool | None = None
    intuition_trust_patience: float | None = Field(None, ge=0)
    # trust returns: guide only with a teacher that earns this share of the way from random's
    # return to the solved return (0: any teacher clearly better than random)
    intuition_trust_competence: float | None = Field(None, ge=0)

    # Guidance: how the intuition acts on training (None: the file's guide clause, else the
    # default), as the language writes it: "hinge", "prior beta 1 floor 0.1", "rollin share
    # 0.3", "shaping", "prior + rollin", "off" (guide/mechanisms.py, docs/language.md)
    guide: str | None = None

    # Solved-state protocol
    solved_reward: float | None = Field(
        None, description="None: the SSR table's value, else the env spec's reward_threshold")
    solve_window: int = Field(
        100, ge=1, description="finished training episodes the solve check waits for and averages"
    )
    solve_eval_episodes: int = Field(100, ge=1)
    solve_recheck_episodes: int = Field(
        10, ge=1, description="new training episodes before re-checking after a failed check"
    )
    stop_on_solve: bool = False
    # The greedy check (the paper's "solved": the greedy policy averages the solved return over
    # solve_eval_episodes evaluation episodes): every greedy_every env steps, greedy_episodes
    # greedy episodes on their own envs; a pass is confirmed on solve_eval_episodes. Its steps
    # are not training steps (as in the RL Zoo's EvalCallback); result.json reports them.
    greedy_every: int | None = Field(
        None, ge=0, description="env steps between greedy checks; None: about 2% of the "
        "budget in whole rollouts; 0: no greedy checks")
    greedy_episodes: int = Field(5, ge=1)
    solve_stop: Literal["both", "greedy", "trigger"] = Field(
        "both", description="with stop_on_solve, which solves end the run: both protocols' "
        "(so that both columns are known), the greedy check's, or the trigger's")
    eval_deterministic: bool = True
    final_eval_episodes: int = Field(100, ge=0)

    # Outputs
    checkpoint_every: int = Field(10, ge=0, description="updates; 0: only at the end")
    tensorboard: bool = False

    @model_validator(mode="before")
    @classmethod
    def _finite_everywhere(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key, value in data.items():
                _check_value(str(key), value)
        return data

    @field_validator("hidden_sizes")
    @classmethod
    def _positive_layers(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if any(h < 1 for h in v):
            raise ValueError("every layer size must be >= 1")
        return v

    @field_validator("guide")
    @classmethod
    def _guide(cls, v: str | None) -> str | None:
        if v is not None:
            from shire_dsl.lang.guidance import canonical_guide

            return canonical_guide(v, "guide")
        return v

    @field_validator("intuition_schedule")
    @classmethod
    def _schedule(cls, v: str | None) -> str | None:
        if v is not None:
            parse_schedule(v)
        return v

    @model_validator(mode="after")
    def _batch_fits(self) -> PPOConfig:
        rollout = self.num_envs * self.num_steps
        if self.batch_size > rollout:
            raise ValueError(
                f"batch_size: {self.batch_size} is larger than a rollout "
                f"(num_envs * num_steps = {rollout})"
            )
        return self

    # -- derived ---------------------------------------------------------------------
    @property
    def rollout_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_updates(self) -> int:
        return -(-self.total_steps // self.rollout_size)

    @property
    def steps_run(self) -> int:
        """The steps a run takes: ``total_steps`` rounded up to whole rollouts."""
        return self.num_updates * self.rollout_size

    def rounding_note(self) -> str | None:
        """One line saying how ``total_steps`` was rounded up, or None if it was not."""
        if self.steps_run == self.total_steps:
            return None
        return (f"{self.total_steps:,} steps \u2192 {self.steps_run:,}: whole rollouts of "
                f"{self.num_envs} \u00d7 {self.num_steps:,}")

    @property
    def greedy_interval(self) -> int:
        """Env steps between greedy checks (0: none): ``greedy_every``, or about 2 % of the
        budget, in whole rollouts."""
        every = self.greedy_every
        if every is None:
            every = self.steps_run // 50
        if every == 0:
            return 0
        return max(1, round(every / self.rollout_size)) * self.rollout_size

    @property
    def resolved_solved_reward(self) -> float | None:
        if self.solved_reward is not None:
            return self.solved_reward
        return solved_reward_of(self.env_id)


def solved_reward_of(env_id: str) -> float | None:
    """The solved return of ``env_id``: the SSR table's, else the env spec's
    ``reward_threshold``, else None."""
    if env_id in SOLVED_REWARD:
        return SOLVED_REWARD[env_id]
    from shire_dsl.ppo.envs import reward_threshold  # the env spec's, where it has one

    return reward_threshold(env_id)


def _check_value(where: str, value: Any) -> None:
    """Raise a ValueError naming ``where`` (``key``, ``key[2]``, ``key.sub``) for a NaN or
    infinity, or for text that cannot be written as UTF-8 (a lone surrogate)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: must be a finite number (got {value!r})")
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise ValueError(f"{where}: not valid text (got {value!r})") from None
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_value(f"{where}.{k}", v)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_value(f"{where}[{i}]", v)


FIELDS = frozenset(PPOConfig.model_fields)


def _takes_table(annotation: Any) -> bool:
    """Whether a field's type admits a mapping (written and read as a TOML table)."""
    if typing.get_origin(annotation) is dict or annotation is dict:
        return True
    return any(_takes_table(a) for a in typing.get_args(annotation))


# Fields whose values are TOML tables (``[key]`` sections) rather than plain values.
TABLE_FIELDS = frozenset(k for k, f in PPOConfig.model_fields.items() if _takes_table(f.annotation))


def _one_line(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            parts.append(f"unknown key {loc!r}" + _did_you_mean(str(err["loc"][0])))
        elif err["type"] == "missing":
            parts.append(f"{loc}: missing (required)")
        elif not loc:  # model-level check; its message starts with the key
            parts.append(msg)
        else:
            parts.append(f"{loc}: {msg} (got {err.get('input')!r})")
    return "; ".join(parts)


def _did_you_mean(key: str) -> str:
    import difflib

    close = difflib.get_close_matches(key, sorted(FIELDS), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def make_config(values: dict[str, Any]) -> PPOConfig:
    """Validate ``values`` (already layered) into a config, or raise a one-line ConfigError."""
    try:
        return PPOConfig(**values)
    except ValidationError as exc:
        raise ConfigError(_one_line(exc)) from None
