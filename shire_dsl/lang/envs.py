"""What the checker needs to know about a Gymnasium environment: its two spaces.

Spaces are read by making the environment once with the run's keyword arguments (cached
per process and kwargs), since kwargs can change them (``FrozenLake-v1`` with
``map_name="8x8"`` has 64 states, not 16). Unknown ids become a diagnostic with close
matches from the registry. An id ``module:Env-vN`` imports ``module`` first, which
registers the env, as gymnasium.make does.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class EnvSpaces:
    env_id: str
    obs_kind: str  # "box" | "discrete"
    obs_shape: tuple[int, ...]  # box: shape; discrete: ()
    obs_n: int  # discrete: n; box: number of components
    action_kind: str  # "discrete" | "box"
    action_n: int  # discrete: n; box: number of dimensions
    action_low: tuple[float, ...] = ()  # box: the bounds of each dimension
    action_high: tuple[float, ...] = ()

    def describe_obs(self) -> str:
        if self.obs_kind == "discrete":
            return f"Discrete({self.obs_n})"
        return f"Box{self.obs_shape}"

    def describe_actions(self) -> str:
        if self.action_kind == "discrete":
            return f"Discrete({self.action_n})"
        return f"Box({self.action_n},)"


class UnknownEnv(LookupError):
    def __init__(self, env_id: str, suggestions: list[str], reason: str = ""):
        super().__init__(env_id)
        self.env_id = env_id
        self.suggestions = suggestions
        self.reason = reason


def registered_ids() -> list[str]:
    import gymnasium

    return sorted(gymnasium.envs.registry.keys())


def kwargs_key(env_kwargs: dict[str, Any] | None) -> str:
    """``env_kwargs`` as one canonical, hashable text (a cache key)."""
    return json.dumps(env_kwargs or {}, sort_keys=True, default=repr)


def env_spaces(env_id: str, env_kwargs: dict[str, Any] | None = None) -> EnvSpaces:
    """The observation and action spaces of ``gymnasium.make(env_id, **env_kwargs)``;
    raises ``UnknownEnv``."""
    kwargs = dict(env_kwargs or {})
    key = kwargs_key(kwargs)
    if json.loads(key) == kwargs:  # plain data, as the CLI and TOML give: made once, cached
        return _cached(env_id, key)
    return _spaces(env_id, kwargs)


@functools.lru_cache(maxsize=64)
def _cached(env_id: str, key: str) -> EnvSpaces:
    return _spaces(env_id, json.loads(key))


def _spaces(env_id: str, env_kwargs: dict[str, Any]) -> EnvSpaces:
    import difflib

    import gymnasium
    from gymnasium import spaces

    name = env_id
    if ":" in env_id:  # "module:Env-vN": importing the module registers the env (as gymnasium.make does)
        import importlib

        module, _, name = env_id.partition(":")
        try:
            importlib.import_module(module)
        except Exception as exc:  # the user's module: any error importing it
            raise UnknownEnv(env_id, [], f"cannot import {module!r}: {type(exc).__name__}: {exc}") from None
    ids = registered_ids()
    if name not in ids:
        raise UnknownEnv(env_id, difflib.get_close_matches(name, ids, n=3, cutoff=0.5))
    try:
        env = gymnasium.make(env_id, **env_kwargs)
    except Exception as exc:  # a registered env whose extra is missing, for example
        raise UnknownEnv(env_id, [], f"{type(exc).__name__}: {exc}") from None
    try:
        obs, act = env.observation_space, env.action_space
    finally:
        env.close()
    if isinstance(obs, spaces.Discrete):
        obs_kind, obs_shape, obs_n = "discrete", (), int(obs.n)
    elif isinstance(obs, spaces.Box) and len(obs.shape) == 1:
        obs_kind, obs_shape, obs_n = "box", tuple(obs.shape), int(obs.shape[0])
    else:
        raise UnknownEnv(env_id, [], f"observation space {obs} is not a Discrete or 1-D Box")
    if isinstance(act, spaces.Discrete):
        action_kind, action_n = "discrete", int(act.n)
    elif isinstance(act, spaces.Box) and len(act.shape) == 1:
        action_kind, action_n = "box", int(act.shape[0])
    else:
        raise UnknownEnv(env_id, [], f"action space {act} is not a Discrete or 1-D Box")
    low = tuple(map(float, act.low)) if action_kind == "box" else ()
    high = tuple(map(float, act.high)) if action_kind == "box" else ()
    return EnvSpaces(env_id, obs_kind, obs_shape, obs_n, action_kind, action_n, low, high)
