"""Writing and reading a run's files: metrics.csv, checkpoints, result.json, TensorBoard,
progress. The layout (the file names, where a packed log is) is :mod:`shire_dsl.io.rundir`'s;
its names are re-exported here for the trainer, which writes them all.

Every update appends its metrics row first and writes the checkpoint after, so a kill
between the two leaves a row the checkpoint does not know; ``--resume`` drops rows past
the checkpoint's update and regenerates them, so no row is lost or duplicated.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
import sys
import time
from pathlib import Path
from typing import Any

import torch

from shire_dsl.io.fsio import AppendFile, DamagedFile, write_atomic
from shire_dsl.io.rundir import (  # noqa: F401 - re-exported: the trainer writes these files
    CHECKPOINT_FILE,
    CONFIG_FILE,
    METRICS_FILE,
    PACKED_SUFFIX,
    RESULT_FILE,
    TRUST_FILE,
    console_log,
    log_path,
    read_log,
)

METRICS_COLUMNS = (
    "update", "steps", "wall_s", "episodes", "ep_return_mean", "ep_length_mean",
    "policy_loss", "value_loss", "entropy", "intuition_loss", "intuition_coef",
    "agreement", "trust_mean", "intuition_return", "random_return", "approx_kl", "clip_frac",
    "explained_var", "learning_rate", "sps",
    # the greedy check's mean where one ran; the guide's mechanisms (guide/mechanism.py)
    "greedy_return", "prior_overruled", "rollin_share", "shaping_lambda",
)
# Columns that depend on the clock; everything else is a function of seed and config.
TIMING_COLUMNS = ("wall_s", "sps")

def final_trust(run_dir: str | Path, n_evidence: int) -> list[float] | None:
    """The last row of a run's trust.csv (its trust in each evidence row, a packed grid's
    trust.csv.gz too); None if it has none, or rows of another size (another intuition's)."""
    text = read_log(run_dir, TRUST_FILE)
    if text is None:
        return None
    rows = list(csv.reader(io.StringIO(text)))
    if len(rows) < 2 or len(rows[-1]) != 2 + n_evidence:
        return None
    return [float(x) for x in rows[-1][2:]]


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return repr(value)
    return str(value)


def save_checkpoint(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    write_atomic(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict:
    """A checkpoint written by :func:`save_checkpoint`; every reader of one comes here, so
    that a checkpoint cut short (a killed copy) is said once, in the same words, as
    :class:`~shire_dsl.io.fsio.DamagedFile`. An absent one is FileNotFoundError: the callers
    say "no checkpoint yet" themselves."""
    import pickle

    try:
        # weights_only: a checkpoint holds tensors and plain Python values, never code.
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError, ValueError):
        state = None  # torch says "[Errno 22]" or "failed finding central directory": not news
    if not isinstance(state, dict):
        raise DamagedFile(path, "a torch checkpoint", "copy it again from where the run trained, "
                          "or train the run again")
    return state


class MetricsWriter:
    """Appends rows to metrics.csv (or another per-update CSV whose first column is the
    update, such as trust.csv), each in one write; :meth:`sync` makes them durable, and the
    trainer calls it before every checkpoint, which is the point that claims them (rows
    past the checkpoint are dropped and regenerated on resume anyway). One fsync per
    checkpoint rather than per row: an fsync costs 0.3 to 7 ms on a busy disk."""

    def __init__(self, path: Path, keep_through_update: int | None = None,
                 columns: tuple[str, ...] = METRICS_COLUMNS) -> None:
        self.path = path
        self.columns = columns
        if keep_through_update is None:
            out = io.StringIO()
            csv.writer(out, lineterminator="\n").writerow(columns)
            write_atomic(path, out.getvalue().encode())
        else:
            self._truncate(keep_through_update)
        self._log = AppendFile(path)

    def _truncate(self, last_update: int) -> None:
        """Keep the header and the rows of updates 1..last_update; drop the rest, including
        a torn last line left by a kill mid-write."""
        kept: list[list[str]] = []
        if self.path.exists():
            with open(self.path, newline="") as fh:
                rows = list(csv.reader(fh))
            for row in rows[1:]:
                if len(row) != len(self.columns) or not row[0].isdigit():
                    continue
                if int(row[0]) <= last_update:
                    kept.append(row)
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(self.columns)
        writer.writerows(kept)
        write_atomic(self.path, out.getvalue().encode())

    def write(self, row: dict[str, Any]) -> None:
        line = ",".join(_fmt(row.get(c)) for c in self.columns) + "\n"
        self._log.append(line)  # one write: a kill leaves whole rows (or a torn last)

    def sync(self) -> None:
        """Make every row written so far durable (before a checkpoint that claims them)."""
        self._log.sync()

    def close(self) -> None:
        self._log.close()  # syncs first


def read_metrics(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def read_json(path: Path) -> dict | None:
    """A JSON object written by :func:`write_json`, or None where the file is absent."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None
    return data if isinstance(data, dict) else None


def write_json(path: Path, data: dict) -> None:
    write_atomic(path, (json.dumps(data, indent=2, sort_keys=False) + "\n").encode())


# metrics.csv column -> (TensorBoard tag, sign): the tags Stable-Baselines3 logs, so that
# our curves overlay with SB3's in one TensorBoard. SB3's entropy_loss is minus the entropy.
TB_TAGS: dict[str, tuple[str, float]] = {
    "ep_return_mean": ("rollout/ep_rew_mean", 1.0),
    "ep_length_mean": ("rollout/ep_len_mean", 1.0),
    "policy_loss": ("train/policy_gradient_loss", 1.0),
    "value_loss": ("train/value_loss", 1.0),
    "entropy": ("train/entropy_loss", -1.0),
    "approx_kl": ("train/approx_kl", 1.0),
    "clip_frac": ("train/clip_fraction", 1.0),
    "explained_var": ("train/explained_variance", 1.0),
    "learning_rate": ("train/learning_rate", 1.0),
    "sps": ("time/fps", 1.0),
    "wall_s": ("time/time_elapsed", 1.0),
    "episodes": ("time/episodes", 1.0),
}


def tb_tag(column: str) -> tuple[str, float]:
    """The TensorBoard tag (and sign) of a metrics column; ``train/<column>`` for ours."""
    return TB_TAGS.get(column, (f"train/{column}", 1.0))


class TensorBoardLog:
    """Mirror of the metrics rows into TensorBoard (optional dependency), under SB3's tags
    (:data:`TB_TAGS`; ``train/intuition_loss``, ``train/agreement`` and the rest of ours)."""

    def __init__(self, log_dir: Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise ValueError(
                "tensorboard: the tensorboard package is not installed "
                "(pip install 'shire-dsl[tensorboard]')"
            ) from None

        self._writer = SummaryWriter(str(log_dir))

    def write(self, row: dict[str, Any]) -> None:
        step = int(row["steps"])
        for tag, value in tagged_scalars(row).items():
            self._writer.add_scalar(tag, value, step)

    def close(self) -> None:
        self._writer.close()


def tagged_scalars(row: dict[str, Any]) -> dict[str, float]:
    """A metrics row as the scalars a tracker logs, by tag (:func:`tb_tag`, signed): every
    column with a value but the update and the step, which is the x axis. TensorBoard and
    W&B log exactly these."""
    out = {}
    for key, value in row.items():
        if key in ("update", "steps") or value is None:
            continue
        if isinstance(value, float) and math.isnan(value):
            continue
        tag, sign = tb_tag(key)
        out[tag] = sign * float(value)
    return out


# RUN/wandb-id: the W&B run a run directory logs to, so that --resume goes on logging there.
WANDB_ID_FILE = "wandb-id"


class WandbLog:
    """Mirror of the metrics rows into Weights & Biases (optional dependency: the ``wandb``
    extra): the scalars :class:`TensorBoardLog` writes, under the same tags, against the
    env step (``global_step``); ``config`` (the run's, and what else describes it) as the W&B
    run's config; the result as its summary (:meth:`finish`). Files go under ``WANDB_DIR``,
    else the run directory; ``WANDB_MODE=offline`` keeps them there, to sync later."""

    def __init__(self, run_dir: Path, config: dict[str, Any], project: str | None = None,
                 group: str | None = None, quiet: bool = False) -> None:
        try:
            import wandb
        except ImportError:
            raise ValueError("--wandb: the wandb package is not installed "
                             "(pip install 'shire-dsl[wandb]')") from None
        run_dir = Path(run_dir)
        id_path = run_dir / WANDB_ID_FILE
        run_id = id_path.read_text().strip() if id_path.is_file() else secrets.token_hex(4)
        settings = wandb.Settings(console="off", silent=quiet, quiet=quiet)
        self._run = wandb.init(project=project, group=group, name=run_dir.name, id=run_id,
                               resume="allow", config=config, settings=settings,
                               dir=os.environ.get("WANDB_DIR") or str(run_dir))
        if not id_path.is_file():
            write_atomic(id_path, run_id + "\n")
        self._run.define_metric("global_step")
        self._run.define_metric("*", step_metric="global_step")
        self.dir = Path(self._run.dir).parent  # the W&B run's own folder (files/, the .wandb log)

    def write(self, row: dict[str, Any]) -> None:
        self._run.log({"global_step": int(row["steps"]), **tagged_scalars(row)})

    def finish(self, result: dict[str, Any]) -> None:
        """The result (result.json's fields) as the W&B run's summary, then close it."""
        self._run.summary.update({"result": result})
        self._run.finish()

    def close(self, interrupted: bool = False) -> None:
        """Close without a result: a run that stopped (1), or was stopped to resume (130)."""
        self._run.finish(exit_code=130 if interrupted else 1)


class Progress:
    """A live one-line bar on a terminal; a plain line about every 5% otherwise."""

    def __init__(self, total_steps: int, enabled: bool = True, stream=None) -> None:
        self.total = total_steps
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_pct = -1
        self._last_draw = 0.0

    def update(self, steps: int, sps: float, ret: float | None, note: str = "") -> None:
        if not self.enabled:
            return
        frac = min(1.0, steps / self.total)
        ret_s = "   n/a" if ret is None or math.isnan(ret) else f"{ret:8.2f}"
        text = f"{steps:>10,}/{self.total:,} steps | {sps:7,.0f} sps | return {ret_s}"
        if note:
            text += f" | {note}"
        if self.tty:
            now = time.monotonic()
            if now - self._last_draw < 0.1 and frac < 1.0 and not note:
                return
            self._last_draw = now
            width = 24
            filled = int(frac * width)
            bar = "#" * filled + "-" * (width - filled)
            self.stream.write(f"\r[{bar}] {frac:4.0%} {text}\x1b[K")
            self.stream.flush()
        else:
            pct = int(frac * 20)
            if pct != self._last_pct or note:
                self._last_pct = pct
                self.stream.write(text + "\n")
                self.stream.flush()

    def message(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r\x1b[K")
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
