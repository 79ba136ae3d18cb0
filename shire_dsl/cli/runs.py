"""A run directory as every command that reads one takes it (``eval``, ``explain``,
``export``, ``fit --run``, ``train --resume``): one check, before any work, that it is a
run, that its config reads, that its env takes the env kwargs it will be made with, and
that its checkpoint is whole."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.io import rundir


def read_run(run_dir: str | Path, extra_kwargs: dict[str, Any] | None = None, flag: str = "",
             checkpoint: bool = True) -> Any:
    """The run's saved config (a ``PPOConfig``), with ``extra_kwargs`` (``--env-kwargs``)
    laid over its env kwargs; ``flag`` prefixes the messages (``--run``). With
    ``checkpoint``, the run must have a whole checkpoint (read once here)."""
    from shire_dsl.io.runlog import load_checkpoint
    from shire_dsl.ppo.config import ConfigError
    from shire_dsl.ppo.config_sources import load_saved_config

    where = f"{flag} {run_dir}".strip()
    path = Path(run_dir)
    if not (path / rundir.CONFIG_FILE).is_file():
        raise UsageError(f"{where}: not a run directory (no {rundir.CONFIG_FILE})")
    try:
        config = load_saved_config(path / rundir.CONFIG_FILE)
    except ConfigError as exc:
        raise UsageError(f"{where}: {exc}") from None
    kwargs = {**config.env_kwargs, **(extra_kwargs or {})}
    env_kwargs.check_env(config.env_id, kwargs,
                         "--env-kwargs" if extra_kwargs else f"{where}: the run's env_kwargs")
    if checkpoint:
        ckpt = path / rundir.CHECKPOINT_FILE
        if not ckpt.is_file():
            raise UsageError(f"{where}: the run has no {rundir.CHECKPOINT_FILE} yet (it stopped "
                             f"before its first); continue it with shire train --resume {run_dir}")
        load_checkpoint(ckpt)  # DamagedFile: one line, exit 2 (cli.main)
    return config
