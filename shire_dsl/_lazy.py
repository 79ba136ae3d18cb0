"""Lazy re-exports (PEP 562), written once for the package ``__init__`` files that use them.

A package whose public names would import torch or the training stack re-exports them
through ``__getattr__ = lazy_exports(__name__, WHERE)``: a name's module is imported when
the name is first read, so that ``shire check`` and the CLI's parser import only what they
use. This module imports nothing of ours (and nothing heavy)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, where: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package``: ``name`` comes from the module ``where[name]``
    (``.mod``: a submodule of ``package``), imported on first use."""

    def __getattr__(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(module, package), name)

    return __getattr__
