"""``--env-kwargs KEY=VALUE``: one flag, read one way, for every command that makes an env."""

from __future__ import annotations

import argparse
from typing import Any

from shire_dsl.cli import UsageError


def add_flag(parser: argparse.ArgumentParser, also: str = "") -> None:
    """Add ``--env-kwargs`` (repeatable) to ``parser``; ``also`` ends its help text."""
    parser.add_argument(
        "--env-kwargs", dest="env_kwargs", action="append", default=[], metavar="KEY=VALUE",
        help="keyword argument of gymnasium.make (repeatable; VALUE read as TOML, else text), "
             "e.g. --env-kwargs continuous=true" + (f"; {also}" if also else ""))


def parse(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` items as gymnasium.make keyword arguments (VALUE as TOML, else text)."""
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not key.isidentifier():
            raise UsageError(f"--env-kwargs {item!r}: expected KEY=VALUE with KEY a Python name")
        try:
            out[key] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = raw
    return out
