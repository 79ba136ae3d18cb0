"""One configuration: every grid run is plain ``shire train --env X --intuition ... --stop-on-solve``
plus the documented settings, and plans the config the recorded grid ran with."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from shire_dsl.bench.grid import (
    ALL_ROWS,
    GRID_OVERRIDES,
    GRID_SETTINGS,
    VARIANT_OVERRIDES,
    VARIANTS,
    plan_grid,
)
from shire_dsl.cli import build_parser
from shire_dsl.cli.train_cmds import plan_train
from shire_dsl.ppo import resolve_config
from shire_dsl.registry import DEFAULT_INTUITIONS, intuitions_dir

ROOT = Path(__file__).resolve().parents[2]
CONTROLS = ROOT / "benchmarks" / "controls"
# The packed grid under the current defaults (the older one, archive/grid_trust/gated/, planned the same PPO).
RECORDED = ROOT / "benchmarks" / "results" / "grid_trust"

# What the grid may add to the plain command, and nothing else.
DOCUMENTED_FLAGS = {"--env", "--seed", "--stop-on-solve", "--out", "-q", "--set", "--intuition",
                    "--intuition-detach"}


def _plan(argv: list[str]):
    return plan_train(build_parser().parse_args(argv))[0]


def _grid(tmp_path: Path, seeds=(0,)):
    return plan_grid(tmp_path, list(ALL_ROWS), list(VARIANTS), list(seeds), {},
                     Path(str(intuitions_dir())), controls_dir=CONTROLS)


def test_grid_overrides_are_empty_and_the_trigger_window_is_the_preset_s():
    assert GRID_OVERRIDES == {}
    assert resolve_config("CartPole-v1").solve_window == 10
    assert GRID_SETTINGS == ("final_eval_episodes=0",)


def _plain(spec) -> list[str]:
    """``shire train --env X --intuition default --stop-on-solve`` and the documented overrides."""
    argv = ["train", "--env", spec.env_id, "--stop-on-solve", "--seed", str(spec.seed)]
    if spec.intuition is not None:
        default = DEFAULT_INTUITIONS.get(spec.env_id) == Path(spec.intuition).name
        argv += ["--intuition", "default" if default and "controls" not in spec.intuition
                 else spec.intuition]
    if spec.variant == "shire-detached":
        argv.append("--intuition-detach")
    documented = (*GRID_SETTINGS, *GRID_OVERRIDES.get(spec.env_id, ()),
                  *VARIANT_OVERRIDES.get(spec.variant, ()))
    for kv in documented:
        argv += ["--set", kv]
    return argv


def test_every_grid_run_is_plain_shire_train_plus_the_documented_overrides(tmp_path):
    plan = _grid(tmp_path)
    assert {r.env_id for r in plan.runs} == {row.env_id for row in ALL_ROWS}
    for spec in plan.runs:
        argv = spec.command(tmp_path / spec.key)[3:]
        assert {a for a in argv if a.startswith("-")} <= DOCUMENTED_FLAGS, argv  # no --steps
        grid = _plan(argv)
        assert grid == _plan(_plain(spec)), spec.key
        assert grid.total_steps == spec.steps  # the budget is the preset's


def test_lunarlander_plain_command_plans_the_grids_settings(tmp_path):
    plain = _plan(["train", "--env", "LunarLander-v3", "--intuition", "default", "--stop-on-solve",
                   "--seed", "0"])
    (spec,) = [r for r in _grid(tmp_path).runs if r.key == "LunarLander-v3__shire__lunarlander__s0"]
    grid = _plan(spec.command(tmp_path / spec.key)[3:])
    assert grid == plain.model_copy(update={"final_eval_episodes": 0})


def _recorded() -> dict[tuple[str, str, str | None], dict]:
    """One recorded run per (env, variant, intuition) of the committed grid, with the text of
    its config.toml (the run folders are committed as runs.tar.gz)."""
    import tarfile

    with tarfile.open(RECORDED / "runs.tar.gz") as tar:
        configs = {m.name: m for m in tar.getmembers() if m.name.endswith("/config.toml")}
        out = {}
        for line in (RECORDED / "runs.jsonl").read_text().splitlines():
            rec = json.loads(line)
            member = configs.get(f"{rec['run_dir']}/config.toml")
            stem = rec["intuition"] and Path(rec["intuition"]).stem
            if member is not None and (rec["env_id"], rec["variant"], stem) not in out:
                text = tar.extractfile(member).read().decode("utf-8")
                out[(rec["env_id"], rec["variant"], stem)] = {**rec, "config": text}
    return out


# Config keys that came after the recorded grids and change none of their steps.
LATER_KEYS = {"fused_update", "greedy_every", "greedy_episodes", "solve_stop"}


def test_the_recorded_grid_configs_are_what_the_grid_plans_today(tmp_path):
    recorded = _recorded()
    assert len(recorded) >= 15
    plan = {(r.env_id, r.variant, r.intuition and Path(r.intuition).stem, r.seed): r
            for r in _grid(tmp_path, seeds=sorted({rec["seed"] for rec in recorded.values()})).runs}
    compared = 0
    for (env_id, variant, stem), rec in recorded.items():
        spec = plan.get((env_id, variant, stem, rec["seed"]))
        if spec is None:  # a row the registry no longer has
            continue
        compared += 1
        now = _plan(spec.command(tmp_path / spec.key)[3:]).model_dump(mode="json")
        then = tomllib.loads(rec["config"])
        # The intuition's own settings (coef, schedule, trust) come from its file, which may
        # have been tuned since; everything PPO runs with must be as recorded.
        for key, value in now.items():
            # fused_update came after these grids; it computes the same update (bit for bit).
            # So did the greedy check, whose steps are not counted: the trigger's steps
            # reproduce to the step beside it
            if key.startswith("intuition") or key in LATER_KEYS:
                continue
            assert then.get(key) == value, (rec["key"], key)  # None: a commented-out line
    assert compared >= 15


@pytest.mark.parametrize("env_id", sorted({row.env_id for row in ALL_ROWS}))
def test_every_grid_env_has_a_preset(env_id):
    from shire_dsl.ppo.config_sources import PRESETS

    assert env_id in PRESETS
