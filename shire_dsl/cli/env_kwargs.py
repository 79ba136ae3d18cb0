"""``--env-kwargs``: one flag, read one way, for every command that makes an env.

Each use is either ``KEY=VALUE`` (VALUE read as TOML, else kept as text) or a JSON object
(``'{"map_name": "8x8"}'``); the flag repeats and later keys win.
"""

from __future__ import annotations

import argparse
import json
import re
from typing import Any

from shire_dsl.cli.errors import UsageError

METAVAR = "KEY=VALUE|JSON"


def add_flag(parser: argparse.ArgumentParser, also: str = "") -> None:
    """Add ``--env-kwargs`` (repeatable) to ``parser``; ``also`` ends its help text."""
    parser.add_argument(
        "--env-kwargs", dest="env_kwargs", action="append", default=[], metavar=METAVAR,
        help="keyword arguments of gymnasium.make (repeatable): KEY=VALUE with VALUE read as "
             "TOML, else text (--env-kwargs continuous=true), or a JSON object "
             "(--env-kwargs '{\"continuous\": true}')" + (f"; {also}" if also else ""))


def _json_object(item: str) -> dict[str, Any]:
    try:
        value = json.loads(item)
    except json.JSONDecodeError as exc:
        raise UsageError(f"--env-kwargs {item!r}: not JSON ({exc.msg} at column {exc.colno}); "
                         "write a JSON object or KEY=VALUE") from None
    if not isinstance(value, dict):
        raise UsageError(f"--env-kwargs {item!r}: expected a JSON object such as "
                         "'{\"map_name\": \"8x8\"}', or KEY=VALUE")
    bad = [k for k in value if not k.isidentifier()]
    if bad:
        raise UsageError(f"--env-kwargs {item!r}: key {bad[0]!r} is not a Python name")
    return value


def _key_value(item: str) -> tuple[str, Any]:
    import tomllib

    key, sep, raw = item.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key.isidentifier():
        raise UsageError(f"--env-kwargs {item!r}: expected KEY=VALUE with KEY a Python name, "
                         "or a JSON object")
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return key, raw


def parse(items: list[str] | str | None) -> dict[str, Any]:
    """``--env-kwargs`` items (KEY=VALUE or JSON objects) as gymnasium.make keyword arguments."""
    if items is None:
        return {}
    out: dict[str, Any] = {}
    for item in [items] if isinstance(items, str) else items:
        if item.lstrip()[:1] in ("{", "["):  # JSON; a list is refused with the JSON message
            out.update(_json_object(item))
        else:
            key, value = _key_value(item)
            out[key] = value
    return out


def check_env(env_id: str, kwargs: dict[str, Any], where: str = "--env-kwargs") -> None:
    """One diagnostic, for every command, for env kwargs the env rejects: the env is made
    with them as ``shire check`` makes it (``lang.envs.env_spaces``, cached), and a failure
    is one line (exit 2) naming the env, the kwargs and where they came from. Without
    kwargs there is nothing of the user's to diagnose here."""
    if not kwargs:
        return
    from shire_dsl.lang.envs import UnknownEnv, env_spaces

    try:
        env_spaces(env_id, kwargs)
    except UnknownEnv as exc:
        if not exc.reason or exc.reason.startswith(("observation space", "action space")):
            return  # an unknown id, or spaces PPO cannot learn: the command's own check says it
        # gymnasium repeats the env and the kwargs after the reason; they are said already
        reason = re.sub(r" was raised from the environment creator for .*$", "", exc.reason)
        raise UsageError(f"{where}: environment {env_id!r} cannot be made with env kwargs "
                         f"{kwargs}: {reason}; drop or fix them") from None
