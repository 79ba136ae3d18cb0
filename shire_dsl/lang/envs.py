"""What the checker needs to know about a Gymnasium environment: its two spaces.

Spaces are read by making the environment once with the run's keyword arguments (cached
per process and kwargs), since kwargs can change them (``FrozenLake-v1`` with
``map_name="8x8"`` has 64 states, not 16). Unknown ids become a diagnostic with close
matches from the registry. An id ``module:Env-vN`` imports ``module`` first, which
registers the env, as gymnasium.make does.

The spaces of Gymnasium's own environments are also kept between processes, in the
user's cache folder (beside the parser's): importing gymnasium and making the env is a
fifth of a ``shire check``, and those spaces change only with Gymnasium itself, whose
installed files key the entry. Other environments (a user's module, a plugin) are made
every time: their code can change under the same id.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import sys
from dataclasses import asdict, dataclass
from typing import Any

from shire_dsl.lang.cachedir import cache_folder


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
    disk = None if ":" in env_id else _disk_key(env_id, key)
    if disk is not None:
        found = _read_disk().get(disk)
        if found is not None:
            try:
                return _from_json(found)
            except (KeyError, TypeError, ValueError):
                pass  # an entry of another shape: make the env again and overwrite it
    spaces = _spaces(env_id, json.loads(key))
    if disk is not None and _builtin(env_id):
        _write_disk(disk, spaces)
    return spaces


# -- the cache between processes ---------------------------------------------------------
def spaces_cache_file() -> str:
    """The JSON file of known spaces (``$XDG_CACHE_HOME`` or ``~/.cache``)."""
    return os.path.join(cache_folder(), "env-spaces.json")


def _disk_key(env_id: str, key: str) -> str | None:
    """The entry's key: the id, its kwargs and the installed gymnasium (where its package
    lies and when it was written), found without importing it. None: no gymnasium found."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("gymnasium")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin:
        return None
    try:
        st = os.stat(spec.origin)
    except OSError:
        return None
    return json.dumps([env_id, key, spec.origin, st.st_mtime_ns, st.st_size, sys.version_info[:2]])


def _read_disk() -> dict[str, Any]:
    try:
        with open(spaces_cache_file(), encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError):  # missing, unreadable or torn: as if empty
        return {}
    return data if isinstance(data, dict) else {}


def _write_disk(disk: str, spaces: EnvSpaces) -> None:
    """Add one entry; written whole to a temporary file and renamed, so a reader never
    sees half a file. Any failure leaves the cache as it was (it is only a cache)."""
    path = spaces_cache_file()
    data = _read_disk()
    if len(data) > 256:  # stale keys from older installs: start over
        data = {}
    data[disk] = asdict(spaces)
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(data, f)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def _from_json(d: dict[str, Any]) -> EnvSpaces:
    return EnvSpaces(str(d["env_id"]), str(d["obs_kind"]), tuple(int(x) for x in d["obs_shape"]),
                     int(d["obs_n"]), str(d["action_kind"]), int(d["action_n"]),
                     tuple(float(x) for x in d["action_low"]),
                     tuple(float(x) for x in d["action_high"]))


def _builtin(env_id: str) -> bool:
    """Whether ``env_id`` is one of Gymnasium's own environments (its code ships with it)."""
    import gymnasium

    spec = gymnasium.envs.registry.get(env_id)
    entry = getattr(spec, "entry_point", None)
    return isinstance(entry, str) and entry.startswith("gymnasium.envs.")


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
