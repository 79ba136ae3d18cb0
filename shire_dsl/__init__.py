"""shire-dsl: human intuition as text, compiled to a vectorized torch kernel for RL training."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any


def _version() -> str:
    """The installed distribution's version (pyproject.toml is the one place it is written)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("shire-dsl")
    except PackageNotFoundError:  # a checkout on sys.path that was never installed
        return _checkout_version()


def _checkout_version() -> str:
    import tomllib
    from pathlib import Path

    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    try:
        project = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "0+unknown"
    return str(project.get("version", "0+unknown")) if project.get("name") == "shire-dsl" else "0+unknown"


if TYPE_CHECKING:  # pragma: no cover
    from shire_dsl.guide import IntuitionLoss

    __version__: str


def __getattr__(name: str) -> Any:
    # The version is read on first use: importing importlib.metadata is a tenth of what
    # `shire check` costs, and only --version, the language server and the kernels need it.
    if name == "__version__":
        globals()[name] = value = _version()
        return value
    raise AttributeError(f"module 'shire_dsl' has no attribute {name!r}")


def load(path: Any, env_kwargs: dict[str, Any] | None = None) -> IntuitionLoss:
    """Parse, check and compile an ``.intuit`` file into its loss (cached by path and content),
    checked against the env ``gymnasium.make(env_id, **env_kwargs)`` makes."""
    from shire_dsl.guide import load as _load

    return _load(path, env_kwargs=env_kwargs)


__all__ = ["__version__", "load"]
