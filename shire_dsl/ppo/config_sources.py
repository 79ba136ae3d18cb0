"""Where a run's config values come from, and how a run's config is saved: the shipped
presets and RL Zoo hyperparameter files, a ``--config`` TOML file, ``--set key=value``, and the
layering of all of them into one :class:`~shire_dsl.ppo.config.PPOConfig`
(:func:`resolve_config`); ``config.toml`` written and read back exactly."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from shire_dsl.ppo.config import (
    FIELDS,
    TABLE_FIELDS,
    ConfigError,
    PPOConfig,
    _check_value,
    _did_you_mean,
    make_config,
)


def read_hyperparams(path: str | Path, key: str) -> dict[str, Any]:
    """The config values of entry ``key`` of an RL Zoo hyperparameter file (``ppo.yml``)."""
    from shire_dsl.ppo import zoo

    try:
        entry = zoo.read_entry(path, key)
        values = zoo.entry_values(entry, FIELDS)
    except zoo.ZooError as exc:
        raise ConfigError(str(exc)) from None
    _check_entry(entry, values, zoo.field_origins(entry, FIELDS))
    return values


def _check_entry(entry: Any, values: dict[str, Any], origins: dict[str, str]) -> None:
    """A value out of range (``gamma: 2``) named at its Zoo key's line. Errors between keys
    (a batch larger than the rollout) wait for the layers above, which may fix them."""
    try:
        PPOConfig(**{**values, "env_id": entry.key})
    except ValidationError as exc:
        for err in exc.errors():
            field = str(err["loc"][0]) if err["loc"] else ""
            if field in origins:
                where, msg = origins[field], err["msg"].removeprefix("Value error, ")
                raise ConfigError(f"{entry.where(where)}: {entry.key}: {where}: {msg} "
                                  f"(as {field} = {err.get('input')!r})") from None


def shipped_hyperparams() -> Path:
    """The presets' file: ``shire_dsl/hyperparams/ppo.yml`` (package data)."""
    from importlib import resources

    return Path(str(resources.files("shire_dsl") / "hyperparams" / "ppo.yml"))


def _read_presets() -> dict[str, dict[str, Any]]:
    from shire_dsl.ppo import zoo

    path = shipped_hyperparams()
    try:
        entries = zoo.read_entries(path.read_text(encoding="utf-8"), str(path))
        return {key: zoo.entry_values(entry, FIELDS) for key, entry in entries.items()}
    except zoo.ZooError as exc:  # a broken shipped file: a bug, said in one line
        raise ConfigError(str(exc)) from None


# Per-env presets: what `shire train --env ENV` starts from, and what the grid runs.
PRESETS: dict[str, dict[str, Any]] = _read_presets()


def resolve_config(
    env_id: str | None = None,
    file_values: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    preset: dict[str, Any] | None = None,
) -> PPOConfig:
    """Layer defaults < preset < file values < overrides and validate. ``preset`` None takes
    the shipped preset for the env (``PRESETS``); a Zoo entry (:func:`read_hyperparams`)
    replaces it."""
    file_values = dict(file_values or {})
    overrides = dict(overrides or {})
    env = overrides.get("env_id") or env_id or file_values.get("env_id")
    if not env:
        raise ConfigError("env_id: no environment given (use --env or env_id in the config)")
    for key in (*file_values, *overrides):
        if key not in FIELDS:
            raise ConfigError(f"unknown key {key!r}" + _did_you_mean(key))
    base = PRESETS.get(env, {}) if preset is None else preset
    values: dict[str, Any] = {**base, **file_values, **overrides, "env_id": env}
    return make_config(values)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """Read a flat TOML run config (a ``[ppo]`` table is accepted too)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    if set(data) == {"ppo"} and isinstance(data["ppo"], dict):
        data = data["ppo"]
    for key, value in data.items():
        if isinstance(value, dict) and key not in TABLE_FIELDS:
            raise ConfigError(f"{path}: {key!r}: tables are not config keys")
    return data


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` with value read as a TOML value (``3``, ``1e-3``, ``true``, ``[64, 64]``);
    anything that is not valid TOML is a string (``env_id=CartPole-v1``)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {text!r}: expected key=value")
    if key not in FIELDS:
        raise ConfigError(f"unknown key {key!r}" + _did_you_mean(key))
    raw = raw.strip()
    if raw.lower() in ("none", "null"):
        return key, None
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    try:
        _check_value(key, value)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return key, value


def config_to_toml(config: PPOConfig) -> str:
    """The resolved config as TOML (written by tomli-w, so every string reads back as it
    was); unset (None) values are written as comments, tables last."""
    lines = ["# Resolved run config written by shire train. Re-run with --config this-file."]
    tables: dict[str, Any] = {}
    for key, value in config.model_dump().items():
        if value is None:
            lines.append(f"# {key} = (unset)")
        elif isinstance(value, dict):
            tables[key] = value  # a [key] section would swallow the keys after it
        else:
            lines.append(tomli_w.dumps({key: value}).rstrip("\n"))
    text = "\n".join(lines) + "\n"
    if tables:
        text += "\n" + tomli_w.dumps(tables)
    return text


def load_saved_config(path: str | Path) -> PPOConfig:
    """Read a run's saved ``config.toml`` exactly (no preset layering)."""
    return make_config(read_config_file(path))
