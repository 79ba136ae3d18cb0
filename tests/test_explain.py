"""Intuitions checked as policies (shire rollout) and trained policies explained against
them (shire explain)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import shire_dsl
from shire_dsl.cli import main
from shire_dsl.explain import evidence_names, rollout_intuition

ROOT = Path(__file__).resolve().parents[1]
INTUITIONS = ROOT / "intuitions"

# file -> (episodes, check on (intuition returns, random returns))
ROLLOUTS = {
    "cartpole.intuit": (10, lambda r: r.intuition_mean > 1.3 * r.random_mean),
    "cartpole_angvel.intuit": (5, lambda r: min(r.intuition_returns) == 500.0),
    # MountainCar: reaching the flag ends the episode before the 200-step limit.
    "mountaincar.intuit": (10, lambda r: sum(x > -200 for x in r.intuition_returns) >= 8
                           and r.random_mean == -200.0),
    "mountaincar_swing.intuit": (10, lambda r: sum(x > -200 for x in r.intuition_returns) >= 9
                                 and r.intuition_mean > -125),
    "lunarlander.intuit": (10, lambda r: r.intuition_mean > r.random_mean + 50),
    "lunarlander_antiparallel.intuit": (10, lambda r: r.intuition_mean > r.random_mean + 100),
    "swimmer.intuit": (3, lambda r: r.intuition_mean > r.random_mean + 100),
    "taxi.intuit": (20, lambda r: r.intuition_mean > r.random_mean + 300),
}


def test_every_shipped_intuition_has_a_rollout_check():
    assert {p.name for p in INTUITIONS.glob("*.intuit")} == set(ROLLOUTS)


@pytest.mark.parametrize("name", sorted(ROLLOUTS))
def test_intuition_policy_beats_random(name: str):
    episodes, ok = ROLLOUTS[name]
    res = rollout_intuition(shire_dsl.load(INTUITIONS / name), episodes=episodes, seed=0)
    assert ok(res), res.as_dict()


def test_rollout_cli_json(capsys):
    assert main(["rollout", str(INTUITIONS / "cartpole_angvel.intuit"), "--episodes", "2",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["intuition_mean"] == 500.0 and out["episodes"] == 2


def test_rollout_bad_flags_exit_2(tmp_path):
    assert main(["rollout", str(INTUITIONS / "cartpole.intuit"), "--episodes", "0"]) == 2
    assert main(["rollout", str(tmp_path / "nope.intuit")]) == 2


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("runs")
    vanilla, shire = base / "vanilla", base / "shire"
    common = ["--env", "CartPole-v1", "--steps", "6000", "--seed", "3", "-q",
              "--set", "final_eval_episodes=0"]
    assert main(["train", *common, "--out", str(vanilla)]) == 0
    assert main(["train", *common, "--intuition", "default", "--intuition-coef", "1.0",
                 "--out", str(shire)]) == 0
    return vanilla, shire


def test_explain_side_by_side(two_runs, capsys, tmp_path):
    vanilla, shire = two_runs
    png = tmp_path / "explain.png"
    assert main(["explain", str(vanilla), str(shire), "--episodes", "3", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "[1] visits" in out and "[2] visits" in out and "agreement on confident rows" in out
    assert png.stat().st_size > 1000


def test_explain_json_accounts_for_every_step(two_runs, capsys):
    _, shire = two_runs
    assert main(["explain", str(shire), "--episodes", "3", "--json"]) == 0
    (ex,) = json.loads(capsys.readouterr().out)
    names = evidence_names(shire_dsl.load(INTUITIONS / "cartpole_angvel.intuit").checked)
    assert [tuple(c["states"]) for c in ex["combos"]] == names
    assert sum(c["visits"] for c in ex["combos"]) == ex["steps"] > 0
    for c in ex["combos"]:
        if c["visits"]:
            assert abs(sum(c["policy"]) - 1) < 1e-6 and abs(sum(c["intuition"]) - 1) < 1e-6
    assert 0.0 <= ex["agreement"] <= 1.0


def test_a_strong_intuition_coefficient_makes_the_policy_follow_it(tmp_path, capsys):
    run = tmp_path / "follow"
    assert main(["train", "--env", "CartPole-v1", "--steps", "3000", "--seed", "0", "-q",
                 "--intuition", str(INTUITIONS / "cartpole_angvel.intuit"),
                 "--intuition-coef", "20", "--set", "final_eval_episodes=0",
                 "--out", str(run)]) == 0
    capsys.readouterr()
    assert main(["explain", str(run), "--episodes", "2", "--json"]) == 0
    (ex,) = json.loads(capsys.readouterr().out)
    assert ex["agreement"] > 0.9


def test_explain_usage_errors(tmp_path):
    assert main(["explain", str(tmp_path)]) == 2
