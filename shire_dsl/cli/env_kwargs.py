"""``--env-kwargs``: one flag, read one way, for every command that makes an env.

Each use is either ``KEY=VALUE`` (VALUE read as TOML, else kept as text) or a JSON object
(``'{"map_name": "8x8"}'``); the flag repeats and later keys win.
"""

from __future__ import annotations

import argparse
import json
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
