"""The user's own cache folder for what the checker keeps between processes (the built
parser, Gymnasium's env spaces): ``$XDG_CACHE_HOME/shire-dsl`` or ``~/.cache/shire-dsl``.
Not a shared /tmp name: the parser's file is unpickled."""

from __future__ import annotations

import os


def cache_folder() -> str:
    """The folder's path (not created here)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "shire-dsl")
