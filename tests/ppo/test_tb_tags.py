"""TensorBoard tags overlay with Stable-Baselines3's; metrics.csv keeps its own columns."""

from __future__ import annotations

import math

import pytest

from shire_dsl.io import runlog
from shire_dsl.ppo import resolve_config, train

pytest.importorskip("tensorboard")


def test_tensorboard_uses_sb3_tags_and_metrics_csv_its_columns(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = resolve_config("CartPole-v1", overrides=dict(
        total_steps=1024, num_envs=2, num_steps=128, batch_size=128, n_epochs=1,
        final_eval_episodes=0, tensorboard=True))
    train(config, run_dir=tmp_path)
    rows = runlog.read_metrics(tmp_path / runlog.METRICS_FILE)
    assert tuple(rows[0]) == runlog.METRICS_COLUMNS
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for tag in ("rollout/ep_rew_mean", "rollout/ep_len_mean", "train/policy_gradient_loss",
                "train/value_loss", "train/entropy_loss", "train/approx_kl", "train/clip_fraction",
                "train/explained_variance", "train/learning_rate", "time/fps"):
        assert tag in tags
    assert not {"train/ep_return_mean", "train/entropy", "train/clip_frac"} & tags
    entropy = [e.value for e in events.Scalars("train/entropy_loss")]
    assert entropy and all(v < 0 for v in entropy)  # SB3's entropy_loss: minus the entropy
    assert math.isclose(-entropy[-1], float(rows[-1]["entropy"]), rel_tol=1e-4)
    assert [e.step for e in events.Scalars("train/value_loss")] == [int(r["steps"]) for r in rows]
