"""The experiment grid: paper rows × variants × seeds, planned as separate ``shire train`` runs.

Every run is one process with its own run directory under ``OUT/runs/``. A finished run is
appended, as one JSON line, to ``OUT/runs.jsonl``; a grid started again skips what is
there, resumes runs that were killed mid-way (from their checkpoint), and starts the rest.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from shire_dsl.io.fsio import append_durable
from shire_dsl.registry import ALL_ROWS, CONTROL_ROWS, PAPER_ROWS, Row  # noqa: F401 (re-exported)

# vanilla: PPO alone. shire: PPO + the intuition with its file's (default) loss settings.
# shire-notrust: the same with a constant pull (``trust off``), the ablation of trust.
# shire-detached: the same loss value with its gradient cut, the gradient-free control.
VARIANTS = ("vanilla", "shire", "shire-notrust", "shire-detached")
VARIANT_OVERRIDES: dict[str, tuple[str, ...]] = {"shire-notrust": ("intuition_trust=off",)}
# The variant whose runs a grid's --guide TEXT arms run under ``--set guide=TEXT``.
GUIDED_VARIANT = "shire"


# The paper's rows, the controls and the intuition each uses: the registry's.

# Short names for --rows.
ROW_KEYS = {
    "cartpole": "CartPole",
    "cartpole_angvel": "CartPole (w angular velocity)",
    "mountaincar": "MountainCar",
    "mountaincar_swing": "MountainCar (swing back from rest)",
    "lunarlander": "LunarLander (w/o anti-parallelism)",
    "lunarlander_antiparallel": "LunarLander (w anti-parallelism)",
    "lunarlander_lander": "LunarLander (lander: ours)",
    "swimmer": "Swimmer",
    "taxi": "Taxi",
    "control_cartpole": "CartPole (control: angular velocity, rows swapped)",
    "control_mountaincar": "MountainCar (control: against the velocity)",
    "control_cartpole_halfwrong": "CartPole (control: angular velocity, two of four rows wrong)",
    "control_mountaincar_halfwrong": "MountainCar (control: one row right, one wrong)",
}


# A grid run is `shire train --env ENV [--intuition FILE] --stop-on-solve --seed S`, i.e. the
# preset (shire_dsl/hyperparams/ppo.yml), plus GRID_SETTINGS, plus the env's GRID_OVERRIDES,
# the variant's VARIANT_OVERRIDES and the user's --set; its budget is the preset's total_steps
# unless --steps says otherwise. No final evaluation: the table reads only the steps to solve.
GRID_SETTINGS: tuple[str, ...] = ("final_eval_episodes=0",)
# Per-env settings of the grid beyond the presets: none now (CartPole's 10-episode trigger
# window is in its preset, so `shire train --env CartPole-v1` solves as the grid does).
GRID_OVERRIDES: dict[str, tuple[str, ...]] = {}


def preset_steps(env_id: str) -> int:
    """The preset's step budget for ``env_id`` (SB3's default where there is no preset)."""
    from shire_dsl.ppo.config import PPOConfig
    from shire_dsl.ppo.config_sources import PRESETS

    return int(PRESETS.get(env_id, {}).get("total_steps", PPOConfig.model_fields["total_steps"].default))


def row_by_key(key: str) -> Row:
    label = ROW_KEYS.get(key, key)
    for row in ALL_ROWS:
        if row.label == label:
            return row
    raise KeyError(key)


@dataclass(frozen=True)
class RunSpec:
    key: str  # unique in the grid; also the run directory's name
    env_id: str
    variant: str
    intuition: str | None  # path, None for vanilla
    seed: int
    steps: int
    overrides: tuple[str, ...] = ()  # extra --set KEY=VALUE for train
    rows: tuple[str, ...] = ()  # the table rows this run counts for
    guide_arm: str | None = None  # the grid's --guide text (canonical); None: the file's own
    # train flags that change no result (W&B tracking: --wandb ...), on every command; not
    # recorded in runs.jsonl
    tracking: tuple[str, ...] = ()

    def command(self, run_dir: Path, resume: bool = False) -> list[str]:
        if resume:
            return [sys.executable, "-m", "shire_dsl", "train", "--resume", str(run_dir), "-q",
                    *self.tracking]
        cmd = [sys.executable, "-m", "shire_dsl", "train", "--env", self.env_id,
               "--seed", str(self.seed), "--stop-on-solve", "--out", str(run_dir), "-q"]
        if self.steps != preset_steps(self.env_id):
            cmd += ["--steps", str(self.steps)]
        for kv in GRID_SETTINGS:
            cmd += ["--set", kv]
        if self.intuition is not None:
            cmd += ["--intuition", self.intuition]
        if self.variant == "shire-detached":
            cmd += ["--intuition-detach"]
        for kv in (*VARIANT_OVERRIDES.get(self.variant, ()), *self.overrides):
            cmd += ["--set", kv]
        if self.guide_arm is not None:
            cmd += ["--set", f"guide={self.guide_arm}"]
        return cmd + list(self.tracking)


@dataclass
class GridPlan:
    out: Path
    runs: list[RunSpec]
    rows: list[Row] = field(default_factory=list)

    @property
    def runs_dir(self) -> Path:
        return self.out / "runs"

    @property
    def records_path(self) -> Path:
        return self.out / "runs.jsonl"


def canonical_guide(text: str) -> str:
    """``text`` as ``--set guide=...`` reads it, in ``format_guide``'s canonical form
    (``prior`` -> ``prior beta 1 floor 0.1``), so that two spellings of one guide name the
    same runs; ValueError, with the column, where it does not read."""
    from shire_dsl.lang.guidance import canonical_guide

    return canonical_guide(text, "--guide")


def guide_slug(guide: str) -> str:
    """A canonical guide text as part of a run's key (its folder's name):
    ``prior beta 1 floor 0.3 + rollin share 0.3`` -> ``prior-beta-1-floor-0.3+rollin-share-0.3``."""
    return "+".join("-".join(part.split()) for part in guide.split("+"))


def plan_grid(out: Path, rows: list[Row], variants: list[str], seeds: list[int],
              steps: dict[str, int], intuitions_dir: Path,
              overrides: dict[str, tuple[str, ...]] | None = None,
              controls_dir: Path | None = None,
              guides: Sequence[str] = ()) -> GridPlan:
    """The runs for ``rows × variants × seeds``. Vanilla runs are shared between rows of
    the same environment (both LunarLander rows, and the env's control rows, compare
    against the same vanilla seeds). Control rows read their intuition from
    ``controls_dir``. With ``guides`` (canonical texts, :func:`canonical_guide`), the
    ``shire`` variant runs once per guide, under ``--set guide=TEXT``, instead of under the
    file's own guide; the guide is part of the run's key, so no two guides share a run."""
    overrides = overrides or {}
    # (variant, guide arm): the guided variant once per guide; None, the file's own guide
    arms = [(v, arm) for v in variants
            for arm in (guides if guides and v == GUIDED_VARIANT else (None,))]
    runs: dict[str, RunSpec] = {}
    for row in rows:
        budget = steps.get(row.env_id) or steps.get(row.label) or preset_steps(row.env_id)
        extra = GRID_OVERRIDES.get(row.env_id, ()) + overrides.get(row.env_id, ())
        for variant, arm in arms:
            for seed in seeds:
                if variant == "vanilla":
                    key = f"{row.env_id}__vanilla__s{seed}"
                    intuition = None
                else:
                    stem = Path(row.intuition).stem
                    tag = f"__{guide_slug(arm)}" if arm is not None else ""
                    key = f"{row.env_id}__{variant}__{stem}{tag}__s{seed}"
                    if row.control and controls_dir is None:
                        raise ValueError(f"row {row.label!r} is a control: give controls_dir")
                    where = controls_dir if row.control else intuitions_dir
                    intuition = str((where / row.intuition).resolve())
                prev = runs.get(key)
                labels = (prev.rows if prev else ()) + (row.label,)
                runs[key] = RunSpec(key, row.env_id, variant, intuition, seed, budget, extra,
                                    labels, arm)
    return GridPlan(out, list(runs.values()), rows)


# ------------------------------------------------------------------ records


def read_records(path: Path) -> dict[str, dict[str, Any]]:
    """Finished runs by key. A torn last line (a kill mid-write) is ignored."""
    out: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        out[rec["key"]] = rec
    return out


def append_record(path: Path, record: dict[str, Any]) -> None:
    """Append one line and fsync it: a record is either wholly there or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # A line torn by a writer killed mid-write is closed first, so this record starts whole.
    append_durable(path, json.dumps(record, sort_keys=True) + "\n")


def checkout_relative(path: str | None) -> str | None:
    """``path`` relative to the working directory (the checkout a grid runs from) when it
    lies inside it, else unchanged: a committed record names an intuition the same way in
    every checkout."""
    if path is None or not Path(path).is_absolute():
        return path
    try:
        return Path(path).resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return path


def record_from_result(spec: RunSpec, run_dir: Path, result: dict[str, Any],
                       out: Path | None = None) -> dict[str, Any]:
    """One runs.jsonl line; ``run_dir`` is stored relative to the grid directory ``out``
    (when inside it) and the intuition relative to the checkout, so that a committed grid
    reads back from any checkout."""
    if out is not None:
        with contextlib.suppress(ValueError):
            run_dir = Path(run_dir).resolve().relative_to(Path(out).resolve())
    return {
        **{k: v for k, v in asdict(spec).items() if k not in ("overrides", "tracking")},
        "intuition": checkout_relative(spec.intuition),
        "overrides": list(spec.overrides),
        "rows": list(spec.rows),
        "run_dir": str(run_dir),
        "solved": bool(result.get("solved")),
        "steps_to_solve": result.get("steps_to_solve"),
        "seconds_to_solve": result.get("seconds_to_solve"),
        "total_steps": result.get("total_steps"),
        "wall_s": result.get("wall_s"),
        "solved_reward": result.get("solved_reward"),
        # the greedy check's solve (the protocol of record) beside the trigger's above; a
        # record from before it has none of these (tables read it under the trigger)
        **{k: result.get(k) for k in GREEDY_FIELDS},
        "guide": result.get("guide"),
    }


# The greedy check's fields of result.json that a record carries (greedy_history, the
# curve, stays in the run's result.json).
GREEDY_FIELDS = ("greedy_solved", "greedy_steps_to_solve", "greedy_seconds_to_solve",
                 "greedy_held", "greedy_eval_steps", "greedy_checks", "greedy_interval")
