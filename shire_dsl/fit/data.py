"""The (observation, action) pairs a fit reads, from three sources, checked once.

- a trained run's policy, on the episodes ``shire eval`` plays (``from_run``);
- a local Minari dataset (``from_minari``), the Farama format for offline RL data, which
  ``shire eval --record`` also writes (``record_minari``);
- an ``.npz`` with ``obs`` and ``actions`` arrays (``from_npz``).

Every source ends in :func:`checked_pairs`, which holds the arrays to the intuition's env
(shape, finiteness, the action range) and raises :class:`DataError`, one line that names the
source and what to do, for anything it cannot fit from.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


class DataError(ValueError):
    """Data a fit cannot use; the message is one line for the user."""


@dataclass(frozen=True)
class Pairs:
    """Raw observations [N, obs_dim] (Discrete: [N] int64) and env actions [N] (Discrete,
    int64) or [N, D] (Box, float64)."""

    obs: np.ndarray
    actions: np.ndarray
    origin: str  # where they came from, for messages and comments
    episodes: int | None = None
    warnings: tuple[str, ...] = ()  # what the user should know of the data (fit prints them)

    @property
    def n(self) -> int:
        return int(self.actions.shape[0])


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask.reshape(mask.shape[0], -1).any(axis=1))[0])


def _check_obs(obs: np.ndarray, env, origin: str) -> np.ndarray:
    if env.obs_kind == "discrete":
        if obs.ndim == 2 and obs.shape[1] == 1:
            obs = obs.reshape(-1)
        if obs.ndim != 1:
            raise DataError(f"{origin}: observations have shape {list(obs.shape)}, but {env.env_id} "
                            f"observations are {env.describe_obs()} integers: expected [N]")
        if obs.dtype.kind == "f" and not np.isfinite(obs).all():
            raise DataError(f"{origin}: observation {_first_bad(~np.isfinite(obs))} is NaN or inf")
        if obs.dtype.kind not in "iub" and (obs != np.floor(obs)).any():
            raise DataError(f"{origin}: observations must be whole numbers for {env.describe_obs()}")
        bad = (obs < 0) | (obs >= env.obs_n)
        if bad.any():
            i = _first_bad(bad)
            raise DataError(f"{origin}: observation {i} is {obs[i].item()!r}, outside "
                            f"{env.describe_obs()} (0 to {env.obs_n - 1})")
        return obs.astype(np.int64)
    if obs.ndim != 2 or obs.shape[1] != env.obs_n:
        raise DataError(f"{origin}: observations have shape {list(obs.shape)}, but {env.env_id} "
                        f"observations are {env.describe_obs()}: expected [N, {env.obs_n}] "
                        "(is the data from another environment?)")
    obs = obs.astype(np.float64)
    if not np.isfinite(obs).all():
        i = _first_bad(~np.isfinite(obs))
        raise DataError(f"{origin}: observation {i} holds NaN or inf ({obs[i].tolist()}); "
                        "drop those samples before fitting")
    return obs


def _check_actions(actions: np.ndarray, env, origin: str) -> np.ndarray:
    if env.action_kind == "discrete":
        if actions.ndim == 2 and actions.shape[1] == 1:
            actions = actions.reshape(-1)
        if actions.ndim != 1:
            raise DataError(f"{origin}: actions have shape {list(actions.shape)}, but {env.env_id} "
                            f"actions are {env.describe_actions()}: expected [N]")
        if actions.dtype.kind == "f" and not np.isfinite(actions).all():
            raise DataError(f"{origin}: action {_first_bad(~np.isfinite(actions))} is NaN or inf")
        bad = (actions < 0) | (actions >= env.action_n) | (actions != np.floor(actions))
        if bad.any():
            i = _first_bad(bad)
            raise DataError(f"{origin}: action {i} is {actions[i].item()!r}, not one of "
                            f"{env.describe_actions()}'s 0 to {env.action_n - 1}")
        return actions.astype(np.int64)
    if actions.ndim == 1 and env.action_n == 1:
        actions = actions.reshape(-1, 1)
    if actions.ndim != 2 or actions.shape[1] != env.action_n:
        raise DataError(f"{origin}: actions have shape {list(actions.shape)}, but {env.env_id} "
                        f"actions are {env.describe_actions()}: expected [N, {env.action_n}]")
    actions = actions.astype(np.float64)
    if not np.isfinite(actions).all():
        raise DataError(f"{origin}: action {_first_bad(~np.isfinite(actions))} holds NaN or inf")
    return actions


def checked_pairs(obs: Any, actions: Any, intuition, origin: str,
                  episodes: int | None = None) -> Pairs:
    """``obs`` and ``actions`` held to ``intuition``'s env; ``DataError`` if they do not fit."""
    env = intuition.checked.env
    obs, actions = np.asarray(obs), np.asarray(actions)
    if obs.dtype.kind not in "iufb" or actions.dtype.kind not in "iufb":
        raise DataError(f"{origin}: observations and actions must be numeric arrays")
    if obs.ndim == 0 or actions.ndim == 0 or obs.shape[0] == 0 or actions.shape[0] == 0:
        raise DataError(f"{origin}: no samples (an empty dataset); nothing to fit from")
    if obs.shape[0] != actions.shape[0]:
        raise DataError(f"{origin}: {obs.shape[0]} observations but {actions.shape[0]} actions; "
                        "give one action per observation")
    actions = _check_actions(actions, env, origin)
    return Pairs(_check_obs(obs, env, origin), actions, origin, episodes,
                 _out_of_bounds(actions, env, origin))


def _out_of_bounds(actions: np.ndarray, env, origin: str) -> tuple[str, ...]:
    """A warning with the count of Box actions outside the env's bounds (an env clips them,
    and their sign is read as it is)."""
    if env.action_kind != "box" or not env.action_low:
        return ()
    low, high = np.asarray(env.action_low), np.asarray(env.action_high)
    outside = int(((actions < low) | (actions > high)).any(axis=1).sum())
    if not outside:
        return ()
    bounds = ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(low, high, strict=True))
    return (f"{origin}: {outside} of {len(actions)} actions lie outside {env.env_id}'s bounds "
            f"{bounds}; the env would clip them, and fit reads their signs as they are",)


def from_npz(path: str | Path, intuition) -> Pairs:
    """An ``.npz`` holding ``obs`` and ``actions``."""
    path = Path(path)
    _npz_magic(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("obs", "actions") if k not in z.files]
            if missing:
                raise DataError(f"{path}: no {' or '.join(repr(m) for m in missing)} array "
                                f"(it holds {', '.join(z.files) or 'nothing'})")
            obs, actions = z["obs"], z["actions"]
    except (OSError, ValueError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"{path}: cannot read it as .npz ({exc})") from None
    return checked_pairs(obs, actions, intuition, str(path))


_ZIP, _NPY = b"PK\x03\x04", b"\x93NUMPY"  # how an .npz (a zip archive) and an .npy begin


def _npz_magic(path: Path) -> None:
    """Refuse a file that is not an .npz by its first bytes, before numpy reads it as
    something else (a pickle, by its error message)."""
    try:
        with path.open("rb") as f:
            head = f.read(6)
    except OSError as exc:
        raise DataError(f"{path}: cannot read it ({exc.strerror})") from None
    if head.startswith(_ZIP):
        return
    if head.startswith(_NPY):
        raise DataError(f"{path}: an .npy file (one array), not an .npz; write both arrays with "
                        "numpy.savez(FILE, obs=..., actions=...)")
    raise DataError(f"{path}: not an .npz file; write one with numpy.savez(FILE, obs=..., "
                    "actions=...)")


def from_minari(name: str, intuition) -> Pairs:
    """Every step of every episode of the local Minari dataset ``name`` (the observation
    before each action; each episode's final observation has no action and is left out)."""
    minari = _minari()
    origin = f"Minari dataset {name!r}"
    try:
        dataset = minari.load_dataset(name)
    except Exception as exc:  # minari raises FileNotFoundError, ValueError and its own
        where = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
        raise DataError(f"{origin}: cannot load it from {where} ({type(exc).__name__}: {exc}); "
                        "`minari list local` shows the datasets there") from None
    obs, actions = [], []
    for ep in dataset.iterate_episodes():
        o, a = np.asarray(ep.observations), np.asarray(ep.actions)
        if not isinstance(ep.observations, np.ndarray):
            raise DataError(f"{origin}: observations are not one array per episode "
                            "(a Dict or Tuple space); fit needs a Box or Discrete one")
        obs.append(o[: len(a)])
        actions.append(a)
    if not actions:
        raise DataError(f"{origin}: no episodes (an empty dataset); nothing to fit from")
    return checked_pairs(np.concatenate(obs), np.concatenate(actions), intuition, origin,
                         episodes=len(actions))


def _minari():
    try:
        import minari
    except ImportError:
        raise DataError("Minari is not installed: pip install 'shire-dsl[minari]'") from None
    return minari


def load_run_agent(run_dir: str | Path, env_kwargs: dict[str, Any] | None = None):
    """The run's saved policy (``env_kwargs`` laid over the run's own); ``DataError`` for a
    directory that is not a finished run."""
    from shire_dsl.io.runlog import CHECKPOINT_FILE, CONFIG_FILE
    from shire_dsl.ppo import ConfigError, load_agent

    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_FILE).is_file():
        raise DataError(f"--run {run_dir}: not a run directory (no {CONFIG_FILE})")
    if not (run_dir / CHECKPOINT_FILE).is_file():
        raise DataError(f"--run {run_dir}: no {CHECKPOINT_FILE} (the run has not saved a policy "
                        "yet); train it first, or resume it with shire train --resume")
    try:
        return load_agent(run_dir, env_kwargs)
    except (ConfigError, FileNotFoundError, RuntimeError, KeyError, ValueError) as exc:
        raise DataError(f"--run {run_dir}: cannot load its policy ({exc})") from None


def from_run(run_dir: str | Path, intuition, episodes: int, seed: int | None = None,
             deterministic: bool = True, env_kwargs: dict[str, Any] | None = None) -> Pairs:
    """``episodes`` episodes of a trained run's policy (greedy unless ``deterministic`` is
    False), the ones ``shire eval --seed SEED`` plays (default: the run's final
    evaluation's), made with the run's env_kwargs, ``env_kwargs`` laid over them."""
    agent = load_run_agent(run_dir, env_kwargs)
    origin = f"run {run_dir}"
    if agent.config.env_id != intuition.env_id:
        raise DataError(f"{origin}: trained on {agent.config.env_id}, but the intuition is for "
                        f"{intuition.env_id}")
    # shire eval's own episodes (Agent.evaluate: its envs and seeds), so that fit --run sees
    # what eval scores
    recorded = agent.evaluate(episodes, seed=seed, deterministic=deterministic, record=True).recorded
    obs = np.stack([o for ep in recorded for o in ep.obs])
    actions = np.stack([a for ep in recorded for a in ep.actions])
    return checked_pairs(obs, actions, intuition, origin, episodes=episodes)


def record_minari(agent, name: str, episodes: int | None = None, seed: int | None = None,
                  deterministic: bool | None = None) -> tuple[Any, Any]:
    """Evaluate ``agent`` as ``shire eval`` does (``Agent.evaluate``: the same envs, seeds and
    episodes, so the same mean) and save those episodes as the local Minari dataset ``name``
    (e.g. ``cartpole/ppo-v0``); returns the evaluation and the dataset."""
    import warnings

    import gymnasium as gym
    from minari.data_collector.episode_buffer import EpisodeBuffer

    minari = _minari()
    _free_dataset_id(minari, name)
    result = agent.evaluate(episodes, seed=seed, deterministic=deterministic, record=True)
    buffers = [_buffer(EpisodeBuffer, k, ep) for k, ep in enumerate(result.recorded)]
    env = gym.make(agent.config.env_id, **(agent.config.env_kwargs or {}))
    try:
        with warnings.catch_warnings():  # author, code permalink, ...: optional metadata
            warnings.simplefilter("ignore", UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id=name, buffer=buffers, env=env, algorithm_name="shire-dsl PPO",
                description=f"shire eval --record: the {result.episodes} episodes of shire eval "
                            "(the same envs and seeds) of a PPO policy")
    finally:
        env.close()
    return result, dataset


def _buffer(episode_buffer, k: int, ep) -> Any:
    """Episode ``k`` as Minari holds it: every observation, the last one included, and a
    termination or truncation flag per step (only the last step ends it)."""
    ended = [False] * (len(ep.actions) - 1)
    return episode_buffer(id=k, observations=[*ep.obs, ep.final_obs], actions=list(ep.actions),
                          rewards=list(ep.rewards), terminations=[*ended, ep.terminated],
                          truncations=[*ended, not ep.terminated], infos={})


def _free_dataset_id(minari, name: str) -> None:
    """Refuse a malformed or taken id before any episode is run."""
    from minari.storage import get_dataset_path
    from minari.utils import parse_dataset_id

    try:
        parse_dataset_id(name)
    except (ValueError, TypeError):
        raise DataError(f"--record {name}: not a Minari dataset id; write NAMESPACE/NAME-vN, "
                        "e.g. cartpole/ppo-v0") from None
    if get_dataset_path(name).exists():
        raise DataError(f"--record {name}: a local Minari dataset of that id exists "
                        f"({get_dataset_path(name)}); pick a new id or version")
