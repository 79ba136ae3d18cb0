"""Trust in real (short) trainings: a wrong intuition costs less with it, it survives
--resume, and until_reward lets go once the policy can reach the reward."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import shire_dsl
from shire_dsl.cli import main
from shire_dsl.io.runlog import CHECKPOINT_FILE, TRUST_FILE, load_checkpoint, read_metrics
from shire_dsl.ppo import resolve_config, train

ROOT = Path(__file__).resolve().parents[2]
SWAPPED = ROOT / "benchmarks" / "controls" / "cartpole_angvel_swapped.intuit"


def _train(trust: str, seed: int, steps: int = 12288):
    cfg = resolve_config("CartPole-v1", overrides=dict(
        total_steps=steps, seed=seed, final_eval_episodes=20, intuition_trust=trust))
    return train(cfg, aux=shire_dsl.load(SWAPPED))


@pytest.mark.slow
def test_wrong_intuition_with_trust_learns_and_without_does_not():
    """cartpole_angvel with its rows swapped, coef 1.0 (the file's): with a constant pull
    the policy follows it and drops the pole; with trust the rows lose their trust and
    the policy learns. Fixed seeds; the margin is large (about 10 against well over 50)."""
    with_trust = [_train("advantage", s) for s in (1, 2)]
    without = [_train("off", s) for s in (1, 2)]
    ret_with = np.mean([o.result["final_eval"]["mean"] for o in with_trust])
    ret_without = np.mean([o.result["final_eval"]["mean"] for o in without])
    assert ret_without < 20  # the wrong pull wins: the pole falls at once
    assert ret_with > 3 * ret_without and ret_with > 50
    for o in with_trust:
        assert o.metrics[-1]["trust_mean"] < 0.5  # both rows were found wrong
    assert all(r["trust_mean"] is None for o in without for r in o.metrics)


@pytest.mark.slow
def test_trust_is_logged_checkpointed_and_survives_resume(tmp_path: Path):
    run = tmp_path / "run"
    args = ["train", "--env", "CartPole-v1", "--intuition", str(SWAPPED), "--steps", "4096",
            "--seed", "3", "--out", str(run), "-q", "--set", "checkpoint_every=1",
            "--set", "final_eval_episodes=0", "--set", "intuition_trust=gated"]  # per-row trust
    assert main(args) == 0
    with open(run / TRUST_FILE, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["update", "steps", "lean=left", "lean=right"]
    assert len(rows) == 1 + 16  # one per update
    final = [float(x) for x in rows[-1][2:]]
    state = load_checkpoint(run / CHECKPOINT_FILE)["trust"]
    trust = shire_dsl.load(SWAPPED).new_trust("gated")
    trust.load_state_dict(state)
    assert trust.values().tolist() == pytest.approx(final)
    metrics = read_metrics(run / "metrics.csv")
    assert float(metrics[-1]["trust_mean"]) == pytest.approx(np.mean(final))

    # a longer budget, resumed: the trust continues from the checkpoint, not from the prior
    cfg = (run / "config.toml").read_text()
    assert "total_steps = 4096" in cfg
    (run / "config.toml").write_text(cfg.replace("total_steps = 4096", "total_steps = 6144"))
    assert main(["train", "--resume", str(run), "-q"]) == 0
    resumed = load_checkpoint(run / CHECKPOINT_FILE)["trust"]
    assert resumed["updates"] == 24
    with open(run / TRUST_FILE, newline="") as fh:
        again = list(csv.reader(fh))
    assert [int(r[0]) for r in again[1:]] == list(range(1, 25))
    assert again[:17] == rows  # what was written before stays as it was


@pytest.mark.slow
def test_until_reward_lets_go_once_the_last_ten_episodes_reach_it():
    """A threshold a random CartPole policy's last ten episodes cross early: the
    coefficient is on at first, then 0 for good."""
    cfg = resolve_config("CartPole-v1", overrides=dict(
        total_steps=8192, seed=0, final_eval_episodes=0, intuition_schedule="until_reward:40",
        intuition_trust="off"))
    out = train(cfg, aux=shire_dsl.load(ROOT / "intuitions" / "cartpole.intuit"))
    coefs = [r["intuition_coef"] for r in out.metrics]
    assert coefs[0] > 0
    off = coefs.index(0.0)
    assert all(c == 0.0 for c in coefs[off:])


def test_an_entropy_bonus_decayed_to_zero_at_once_trains_like_none():
    """ent_decay_steps: ent_coef falls linearly to 0 over N env steps. With N = 1 it is 0
    from the first update on, so the run equals one without an entropy bonus."""
    base = dict(total_steps=1024, seed=5, final_eval_episodes=0, n_epochs=2)
    decayed = train(resolve_config("CartPole-v1", overrides=dict(
        base, ent_coef=0.5, ent_decay_steps=1)))
    none = train(resolve_config("CartPole-v1", overrides=dict(base, ent_coef=0.0)))
    kept = train(resolve_config("CartPole-v1", overrides=dict(base, ent_coef=0.5)))
    assert [r["policy_loss"] for r in decayed.metrics] == [r["policy_loss"] for r in none.metrics]
    assert [r["policy_loss"] for r in kept.metrics] != [r["policy_loss"] for r in none.metrics]


@pytest.mark.parametrize("kind", ["gated", "critic"])
def test_the_new_kinds_resume_with_identical_trust(tmp_path: Path, kind: str):
    """The new kinds' whole state (critic: heads, optimiser, generator, statistics) is in
    the checkpoint: loaded, it gives exactly the trust the run last wrote, and --resume
    continues from it (the environments restart, so the runs after it are not compared)."""
    half = ROOT / "benchmarks" / "controls" / "cartpole_angvel_halfwrong.intuit"
    run = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", "--intuition", str(half), "--steps", "1536",
                 "--seed", "4", "--out", str(run), "-q", "--set", "checkpoint_every=1",
                 "--set", "final_eval_episodes=0", "--set", f"intuition_trust={kind}"]) == 0
    with open(run / TRUST_FILE, newline="") as fh:
        rows = list(csv.reader(fh))
    state = load_checkpoint(run / CHECKPOINT_FILE)["trust"]
    assert state["kind"] == kind and ("critic" in state) == (kind == "critic")
    trust = shire_dsl.load(half).new_trust(kind)
    trust.load_state_dict(state)
    assert trust.values().tolist() == [float(x) for x in rows[-1][2:]]  # identical, not approx
    again = shire_dsl.load(half).new_trust(kind)
    again.load_state_dict(trust.state_dict())
    assert again.state_dict()["sums"].equal(state["sums"])
    if kind == "critic":
        for k, v in state["critic"]["heads"].items():
            assert again.state_dict()["critic"]["heads"][k].equal(v)

    cfg = (run / "config.toml").read_text()
    (run / "config.toml").write_text(cfg.replace("total_steps = 1536", "total_steps = 2048"))
    assert main(["train", "--resume", str(run), "-q"]) == 0
    resumed = load_checkpoint(run / CHECKPOINT_FILE)["trust"]
    assert resumed["updates"] == 8
    with open(run / TRUST_FILE, newline="") as fh:
        assert list(csv.reader(fh))[:7] == rows


def test_trust_returns_resumes_without_measuring_again(tmp_path: Path):
    """The default trust's probe is measured once: --resume restores it and the gate from the
    checkpoint, so the steps spent measuring are counted once and the gate goes on."""
    run = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", "--intuition", "default", "--steps", "3072",
                 "--seed", "4", "--out", str(run), "-q", "--set", "checkpoint_every=1",
                 "--set", "final_eval_episodes=0"]) == 0
    state = load_checkpoint(run / CHECKPOINT_FILE)["trust"]
    assert state["kind"] == "returns" and state["probe"]["steps"] > 0
    first = json.loads((run / "result.json").read_text())
    cfg = (run / "config.toml").read_text()
    (run / "config.toml").write_text(cfg.replace("total_steps = 3072", "total_steps = 4096"))
    assert main(["train", "--resume", str(run), "-q"]) == 0
    resumed = load_checkpoint(run / CHECKPOINT_FILE)["trust"]
    assert resumed["probe"] == state["probe"]
    after = json.loads((run / "result.json").read_text())
    assert after["total_steps"] - first["total_steps"] == 1024  # four rollouts, no second probe
