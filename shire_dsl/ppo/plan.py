"""Run planning, in the manner of the RL Zoo's ``ExperimentManager``: what a user asked for
in, the config and the intuition loss a run trains with out; and the settings an
evaluation of a saved run takes. The CLI parses flags and calls this; nothing here reads
argv or trains.

The layers of a config, lowest first: built-in defaults, the env's preset (or the
``--hyperparams`` entry in its place), the config file, then ``--set`` and the named flags
(``ppo.config_sources.resolve_config``). Env kwargs add up across the layers. The intuition is the
first of ``--intuition``, ``--set intuition=``, the file's and the entry's; where no env
is given, the one it declares. The env kwargs an intuition declares (``for "ENV" with
KEY = VALUE``) lie under every layer's, for the env it declares.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shire_dsl import registry
from shire_dsl.ppo.config import ConfigError, PPOConfig
from shire_dsl.ppo.config_sources import read_config_file, read_hyperparams, resolve_config
from shire_dsl.ppo.evaluate import default_rollout_seed


class PlanError(ValueError):
    """A run that cannot be planned; the message names the flag or key and what to do."""


@dataclass(frozen=True)
class TrainRequest:
    """What ``shire train`` was asked, flag by flag (None: not given). ``overrides``: config
    keys set by ``--set`` and the named flags (``--steps`` is ``total_steps``, ...)."""

    config_file: str | None = None
    hyperparams: str | None = None
    hyperparams_key: str | None = None
    intuition: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)


def resolve_intuition_path(value: str, env_id: str | None) -> Path:
    """``--intuition``: a path, a shipped name or ``default`` (see registry.resolve_intuition)."""
    try:
        return registry.resolve_intuition(value, env_id)
    except LookupError as exc:
        raise PlanError(f"--intuition {exc}") from None


def load_intuition(path: str | Path, kwargs: dict[str, Any] | None = None) -> Any:
    """``shire_dsl.load``, checked against the env made with ``kwargs``: the compiled
    intuition is PPO's auxiliary loss."""
    import shire_dsl
    from shire_dsl.lang import ShireError

    try:
        return shire_dsl.load(path, env_kwargs=kwargs)
    except ShireError as exc:
        raise PlanError(f"cannot load intuition {path}:\n{exc}") from None


def plan_train(request: TrainRequest) -> tuple[PPOConfig, Any]:
    """The resolved config and the intuition loss (None: a vanilla run) ``request`` trains
    with; nothing is trained or written."""
    overrides = dict(request.overrides)
    try:
        file_values = read_config_file(request.config_file) if request.config_file else {}
        preset, env_id = _preset(request, overrides.get("env_id") or file_values.get("env_id"))
        merge_env_kwargs(preset, file_values, overrides)
        intuition = (request.intuition or overrides.pop("intuition", None)
                     or file_values.pop("intuition", None) or (preset or {}).pop("intuition", None))
        path = None
        if intuition:
            path = resolve_intuition_path(str(intuition), env_id)
            declared_id, declared = _declared_env(path)
            env_id = env_id or declared_id
            if declared and env_id == declared_id:  # the file's `with` keywords, under the rest
                layered = next((layer["env_kwargs"] for layer in (overrides, file_values, preset)
                                if layer and isinstance(layer.get("env_kwargs"), dict)), {})
                overrides["env_kwargs"] = {**declared, **layered}
            overrides["intuition"] = str(path)
        if not env_id:
            raise PlanError("no environment: give --env ENV (or env_id in --config)")
        _check_env(env_id)
        config = resolve_config(env_id, file_values, overrides, preset)
    except ConfigError as exc:
        raise PlanError(f"config: {exc}") from None
    aux = None if path is None else load_intuition(path, config.env_kwargs)
    kernel_env = getattr(aux, "env_id", None)
    if kernel_env is not None and kernel_env != config.env_id:
        raise PlanError(f"intuition {path.name} is for {kernel_env!r}, but the env is {config.env_id!r}")
    return config, aux


def _preset(request: TrainRequest, env_id: str | None) -> tuple[dict[str, Any] | None, str | None]:
    """The --hyperparams entry (None: the shipped preset) and the env id, which is the
    entry's key when no --env says otherwise."""
    if not request.hyperparams:
        if request.hyperparams_key:
            raise PlanError("--hyperparams-key picks an entry of --hyperparams FILE: give the file")
        return None, env_id
    key = request.hyperparams_key or env_id
    if not key:
        raise PlanError("--hyperparams: which entry? give --env ENV or --hyperparams-key KEY")
    return read_hyperparams(request.hyperparams, key), env_id or key


def merge_env_kwargs(*layers: dict[str, Any] | None) -> None:
    """Env kwargs add up across the layers (a later one wins per key) instead of replacing
    the table: the merged table goes into the last layer given one."""
    tables = [layer["env_kwargs"] for layer in layers
              if layer and isinstance(layer.get("env_kwargs"), dict)]
    last = next((layer for layer in reversed(layers) if layer and "env_kwargs" in layer), None)
    if len(tables) > 1 and last is not None:
        last["env_kwargs"] = {k: v for table in tables for k, v in table.items()}


def _declared_env(path: Path) -> tuple[str, dict[str, Any]]:
    """The env an .intuit file declares and its ``with`` keywords (parsed only: it is
    checked once the kwargs are known)."""
    from shire_dsl.lang import ShireError
    from shire_dsl.lang.limits import read_source
    from shire_dsl.lang.parser import parse
    from shire_dsl.lang.passes.scope import declared_kwargs

    try:
        tree = parse(read_source(path), str(path))
        return tree.env_id, declared_kwargs(tree)
    except ShireError as exc:
        raise PlanError(f"cannot load intuition {path}:\n{exc}") from None


def _check_env(env_id: str) -> None:
    import gymnasium as gym

    from shire_dsl.ppo.envs import env_spec

    try:
        env_spec(env_id)
    except gym.error.Error as exc:
        raise PlanError(f"env_id: unknown environment {env_id!r} ({exc})") from None
    except ImportError as exc:
        raise PlanError(f"env_id: {env_id!r}: cannot import its module ({exc})") from None


def default_run_dir(config: PPOConfig) -> Path:
    """runs/<env>-<intuition or vanilla>-s<seed>-<time>, numbered on where it is taken."""
    tag = Path(config.intuition).stem if config.intuition else "vanilla"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    # one portable path component: "mypkg.envs:Line-v0" and "ALE/Pong-v5" hold ':' and '/'
    name = re.sub(r"[^A-Za-z0-9._-]", "_", f"{config.env_id}-{tag}-s{config.seed}-{stamp}")
    base = Path("runs") / name
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


@dataclass(frozen=True)
class EvalPlan:
    """The episodes, env seed and action choice of an evaluation of a saved run."""

    episodes: int
    seed: int
    deterministic: bool

    @property
    def mode(self) -> str:
        return "greedy" if self.deterministic else "stochastic"


def plan_eval(config: PPOConfig, episodes: int | None = None, seed: int | None = None,
              deterministic: bool | None = None) -> EvalPlan:
    """An evaluation of the run ``config`` saved. Left as None, each setting is the run's
    final evaluation's (``final_eval_episodes``, or 100 if the run had none; the seed
    ``default_rollout_seed(seed)``, where explain and fit --run start too;
    ``eval_deterministic``), so that evaluating the final checkpoint repeats result.json's
    ``final_eval``."""
    return EvalPlan(episodes or config.final_eval_episodes or 100,
                    default_rollout_seed(config.seed) if seed is None else seed,
                    config.eval_deterministic if deterministic is None else deterministic)
