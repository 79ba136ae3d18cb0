"""Runs as a user sees them: run directory, solved protocol, determinism, resume after a
real kill, loading a trained agent, ``shire eval``."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from shire_dsl.cli import main
from shire_dsl.io.runlog import METRICS_COLUMNS, TIMING_COLUMNS, load_checkpoint, read_metrics
from shire_dsl.ppo import load_agent, load_saved_config, resolve_config, train
from shire_dsl.ppo.evaluate import EvalResult
from tests.ppo.helpers import CartPoleLeanAux

REPO = Path(__file__).resolve().parents[2]


def test_run_directory_layout(tmp_path):
    run = tmp_path / "run"
    cfg = resolve_config("CartPole-v1", overrides=dict(total_steps=2048, final_eval_episodes=3,
                                                       checkpoint_every=2, tensorboard=True))
    out = train(cfg, aux=CartPoleLeanAux(coef=0.5), run_dir=run)
    assert (run / "config.toml").is_file()
    rows = read_metrics(run / "metrics.csv")
    assert tuple(rows[0]) == METRICS_COLUMNS
    assert [int(r["update"]) for r in rows] == list(range(1, 9))
    for r, kept in zip(rows, out.metrics, strict=True):  # the file holds what train returned
        agreement, loss = float(r["agreement"]), float(r["intuition_loss"])
        assert 0.0 <= agreement <= 1.0 and math.isfinite(loss) and loss > 0  # "nan" fails here
        assert agreement == pytest.approx(kept["agreement"]) and loss == pytest.approx(
            kept["intuition_loss"])
        assert float(r["intuition_coef"]) == 0.5
    result = json.loads((run / "result.json").read_text())
    assert result == json.loads(json.dumps(out.result))
    assert result["final_eval"]["episodes"] == 3 and result["intuition_coef"] == 0.5
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    assert ckpt["update"] == 8 and ckpt["global_step"] == 2048
    assert any(p.name.startswith("events.out.tfevents") for p in (run / "tb").iterdir())
    with pytest.raises(FileExistsError):
        train(cfg, run_dir=run)


def test_metrics_rows_are_durable_before_the_checkpoint_that_claims_them(tmp_path, monkeypatch):
    from shire_dsl.io import runlog

    events: list[str] = []
    real_sync, real_save = runlog.MetricsWriter.sync, runlog.save_checkpoint

    def sync(self):
        events.append(f"sync {self.path.name}")
        real_sync(self)

    def save(path, state):
        rows = read_metrics(tmp_path / "run" / "metrics.csv")
        events.append(f"checkpoint {state['update']} after row {rows[-1]['update']}")
        real_save(path, state)

    monkeypatch.setattr(runlog.MetricsWriter, "sync", sync)
    monkeypatch.setattr(runlog, "save_checkpoint", save)
    cfg = resolve_config("CartPole-v1", overrides=dict(total_steps=1024, checkpoint_every=2,
                                                       final_eval_episodes=0))
    train(cfg, run_dir=tmp_path / "run")
    assert events == ["sync metrics.csv", "checkpoint 2 after row 2",
                      "sync metrics.csv", "checkpoint 4 after row 4"]


@pytest.mark.slow
def test_solved_protocol_confirms_with_evaluation_and_stops(tmp_path):
    cfg = resolve_config("CartPole-v1", overrides=dict(
        total_steps=40_000, solved_reward=60.0, stop_on_solve=True, solve_eval_episodes=20,
        final_eval_episodes=0, solve_window=100))  # the window ep_return_mean is logged over
    out = train(cfg, run_dir=tmp_path / "run")
    r = out.result
    assert r["solved"] and r["stopped_on_solve"]
    assert r["steps_to_solve"] == out.metrics[-1]["steps"] < 40_000
    assert r["seconds_to_solve"] > 0
    assert r["solve_eval"]["episodes"] == 20 and r["solve_eval"]["mean"] >= 60.0
    assert out.metrics[-1]["ep_return_mean"] >= 60.0  # the training mean triggered the check
    assert json.loads((tmp_path / "run" / "result.json").read_text())["steps_to_solve"] == r[
        "steps_to_solve"]


@pytest.mark.slow
def test_failed_checks_are_spaced_and_unreachable_thresholds_never_check(monkeypatch):
    calls = []

    def failing_eval(policy, obs_norm, env_id, episodes, seed, deterministic=True, **_):
        calls.append(seed)
        return EvalResult(0.0, 0.0, episodes, (0.0,) * episodes)

    monkeypatch.setattr("shire_dsl.ppo.solve.evaluate", failing_eval)
    cfg = resolve_config("CartPole-v1", overrides=dict(
        total_steps=4096, solved_reward=10.0, solve_window=10, solve_recheck_episodes=30,
        final_eval_episodes=0, greedy_every=0))  # the trigger's checks alone
    out = train(cfg)
    assert not out.result["solved"]
    checks = out.result["solve_checks"]
    assert checks == len(calls) >= 2
    assert len(set(calls)) == checks  # each check has its own eval seeds
    assert checks <= (out.metrics[-1]["episodes"] - 10) // 30 + 1
    never = train(cfg.model_copy(update={"solved_reward": 1e9}))
    assert never.result["solve_checks"] == 0 and not never.result["solved"]


def test_the_solve_check_waits_for_a_full_window_of_episodes(monkeypatch):
    seen = []

    def passing_eval(policy, obs_norm, env_id, episodes, seed, deterministic=True, **_):
        seen.append(seed)
        return EvalResult(1e9, 0.0, episodes, (1e9,) * episodes)

    monkeypatch.setattr("shire_dsl.ppo.solve.evaluate", passing_eval)
    # Any return crosses -1e9, so only the window decides when the check fires.
    cfg = resolve_config("CartPole-v1", overrides=dict(
        total_steps=4096, solved_reward=-1e9, solve_window=50, final_eval_episodes=0,
        greedy_every=0))  # the trigger alone: the greedy check evaluates through the same call
    out = train(cfg)
    episodes = [r["episodes"] for r in out.metrics]
    first_full = next(i for i, n in enumerate(episodes) if n >= 50)
    assert first_full > 0 and episodes[0] > 0  # finished episodes existed before it filled
    assert out.result["solved"] and len(seen) == 1 == out.result["solve_checks"]
    assert out.result["steps_to_solve"] == out.metrics[first_full]["steps"]


def _comparable(rows):
    def same(v):
        return None if isinstance(v, float) and math.isnan(v) else v

    return [{k: same(v) for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.mark.slow
def test_same_seed_same_metrics_csv(tmp_path):
    cfg = resolve_config("CartPole-v1", overrides=dict(total_steps=3072, final_eval_episodes=2,
                                                       seed=11))
    a = train(cfg, aux=CartPoleLeanAux(coef=0.5), run_dir=tmp_path / "a")
    b = train(cfg, aux=CartPoleLeanAux(coef=0.5), run_dir=tmp_path / "b")
    rows_a = read_metrics(tmp_path / "a" / "metrics.csv")
    rows_b = read_metrics(tmp_path / "b" / "metrics.csv")
    assert _comparable(rows_a) == _comparable(rows_b)
    assert a.result["final_eval"] == b.result["final_eval"]
    other = train(cfg.model_copy(update={"seed": 12}), aux=CartPoleLeanAux(coef=0.5))
    assert _comparable(other.metrics) != _comparable(a.metrics)


def test_same_seed_same_metrics_with_normalisation_and_gaussian_policy():
    cfg = resolve_config("Pendulum-v1", overrides=dict(
        num_envs=2, num_steps=128, batch_size=64, n_epochs=2, total_steps=768,
        normalize_obs=True, normalize_reward=True, final_eval_episodes=0, seed=5))
    assert _comparable(train(cfg).metrics) == _comparable(train(cfg).metrics)


def _rows_in(path: Path) -> int:
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except FileNotFoundError:
        return 0


@pytest.mark.slow
def test_resume_after_sigkill_loses_and_duplicates_no_rows(tmp_path):
    run = tmp_path / "run"
    base = [sys.executable, "-m", "shire_dsl", "train"]
    total_updates = 100
    proc = subprocess.Popen(
        [*base, "--env", "CartPole-v1", "--steps", str(256 * total_updates), "--out", str(run),
         "--set", "checkpoint_every=3", "--set", "final_eval_episodes=5", "-q"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 120
    while _rows_in(run / "metrics.csv") < 20:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "training never got going"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL  # killed mid-run, not finished
    before = (run / "metrics.csv").read_text().splitlines()
    assert len(before) - 1 < total_updates
    checkpointed = load_checkpoint(run / "checkpoint.pt")["update"]
    assert 0 < checkpointed <= len(before) - 1
    assert not (run / "result.json").exists()

    done = subprocess.run([*base, "--resume", str(run), "-q"], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = read_metrics(run / "metrics.csv")
    assert [int(r["update"]) for r in rows] == list(range(1, total_updates + 1))
    assert [int(r["steps"]) for r in rows] == [256 * u for u in range(1, total_updates + 1)]
    after = (run / "metrics.csv").read_text().splitlines()
    assert after[: checkpointed + 1] == before[: checkpointed + 1]  # kept rows untouched
    episodes = [int(r["episodes"]) for r in rows]
    assert episodes == sorted(episodes)
    wall = [float(r["wall_s"]) for r in rows]
    assert wall == sorted(wall)
    result = json.loads((run / "result.json").read_text())
    assert result["total_steps"] == 256 * total_updates and result["updates"] == total_updates


def test_load_agent_applies_the_saved_normaliser(tmp_path, capsys):
    run = tmp_path / "run"
    cfg = resolve_config("Pendulum-v1", overrides=dict(
        num_envs=2, num_steps=128, batch_size=64, n_epochs=1, total_steps=512,
        normalize_obs=True, final_eval_episodes=0))
    out = train(cfg, run_dir=run)
    agent = load_agent(run)
    assert agent.config == out.config and agent.step == 512
    raw = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -3.0]], np.float32)
    normed = torch.from_numpy(out.obs_norm(raw))
    with torch.no_grad():
        expected_loc = out.policy.actor_out(normed)
    dist = agent.distribution(raw)
    assert isinstance(dist, torch.distributions.Normal)
    torch.testing.assert_close(dist.loc, expected_loc)
    assert dist.scale.shape == (2, 1)
    act = agent.act(torch.from_numpy(raw))
    assert act.shape == (2, 1) and bool(((act >= -2) & (act <= 2)).all())
    assert agent.value(raw).shape == (2,)

    assert main(["eval", str(run), "--episodes", "3"]) == 0
    printed = capsys.readouterr().out
    assert "Pendulum-v1: return" in printed and "over 3 episodes" in printed


def test_cli_train_writes_a_run_and_eval_reads_it(tmp_path, capsys):
    run = tmp_path / "cp"
    code = main(["train", "--env", "CartPole-v1", "--steps", "1024", "--seed", "3",
                 "--out", str(run), "--set", "final_eval_episodes=2", "--solved-reward", "9",
                 "--stop-on-solve", "-q"])
    out = capsys.readouterr().out
    assert code == 0 and f"run: {run}" in out
    saved = (run / "config.toml").read_text()
    assert "seed = 3" in saved and "solved_reward = 9.0" in saved and "stop_on_solve = true" in saved
    agent = load_agent(run)
    probs = agent.distribution(np.zeros((5, 4), np.float32)).probs
    assert probs.shape == (5, 2) and math.isclose(float(probs.sum()), 5.0, rel_tol=1e-5)
    assert agent.act(np.zeros((5, 4), np.float32)).dtype == torch.int64
    assert main(["train", "--env", "CartPole-v1", "--out", str(run), "-q"]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_load_agent_on_discrete_observations(tmp_path):
    run = tmp_path / "taxi"
    train(resolve_config("Taxi-v4", overrides=dict(num_steps=32, total_steps=256,
                                                   final_eval_episodes=0)), run_dir=run)
    agent = load_agent(run)
    assert agent.space.discrete_obs
    act = agent.act(np.array([0, 17, 499]))
    assert act.shape == (3,) and act.dtype == torch.int64
    assert agent.distribution(torch.tensor([3, 4])).probs.shape == (2, 6)


def test_reward_normaliser_survives_a_checkpoint_and_resume(tmp_path):
    # The reward statistics are scalars; they must save and load like the observation ones.
    run = tmp_path / "mc"
    over = dict(num_envs=2, num_steps=64, batch_size=64, n_epochs=1, total_steps=256,
                normalize_obs=True, normalize_reward=True, final_eval_episodes=0,
                checkpoint_every=1)
    train(resolve_config("MountainCar-v0", overrides=over), run_dir=run)
    agent = load_agent(run)
    assert agent.step == 256
    cfg = load_saved_config(run / "config.toml").model_copy(update={"total_steps": 512})
    (run / "result.json").unlink()
    out = train(cfg, run_dir=run, resume=True)
    assert out.result["total_steps"] == 512


@pytest.mark.parametrize("discrete", [True, False])
def test_written_out_log_probs_match_torchs_public_distributions(discrete):
    # log_prob_entropy is the update's fast path; distribution() builds torch's public
    # Categorical / Normal. Values and gradients must agree on every torch version.
    from shire_dsl.ppo.envs import SpaceInfo
    from shire_dsl.ppo.policy import ActorCritic

    torch.manual_seed(0)
    bound = None if discrete else np.ones(3, np.float32)
    space = SpaceInfo(discrete_obs=False, obs_dim=4, discrete_actions=discrete, act_dim=3,
                      act_low=None if bound is None else -bound, act_high=bound)
    policy = ActorCritic(space, (16,), log_std_init=-0.3)
    obs = torch.randn(32, 4)
    actions = torch.randint(0, 3, (32,)) if discrete else torch.randn(32, 3)

    def both(fast: bool) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        policy.zero_grad()
        out = policy.actor_out(obs)
        if fast:
            log_prob, entropy, logp, probs = policy.log_prob_entropy(out, actions, want_probs=True)
            if discrete:
                dist = policy.distribution(out)
                torch.testing.assert_close(logp, dist.logits)
                torch.testing.assert_close(probs, dist.probs)
            no_grad_entropy = policy.log_prob_entropy(out, actions, entropy_grad=False)[1]
            torch.testing.assert_close(no_grad_entropy, entropy.detach())
        else:
            dist = policy.distribution(out)
            log_prob, entropy = dist.log_prob(actions), dist.entropy()
            if not discrete:
                log_prob, entropy = log_prob.sum(-1), entropy.sum(-1)
        (log_prob.sum() + 0.5 * entropy.sum()).backward()
        grads = [torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in policy.parameters()]
        return log_prob.detach(), entropy.detach(), grads

    lp_fast, ent_fast, g_fast = both(fast=True)
    lp_torch, ent_torch, g_torch = both(fast=False)
    torch.testing.assert_close(lp_fast, lp_torch)
    torch.testing.assert_close(ent_fast, ent_torch)
    for a, b in zip(g_fast, g_torch, strict=True):
        torch.testing.assert_close(a, b)


def test_eval_with_no_flags_repeats_the_final_evaluation_of_result_json(tmp_path, capsys):
    run = tmp_path / "cp"
    assert main(["train", "--env", "CartPole-v1", "--steps", "2048", "--seed", "5", "-q",
                 "--out", str(run), "--set", "final_eval_episodes=7"]) == 0
    final = json.loads((run / "result.json").read_text())["final_eval"]
    res = load_agent(run).evaluate()
    assert (res.mean, res.std, res.episodes) == (final["mean"], final["std"], 7)
    capsys.readouterr()
    assert main(["eval", str(run)]) == 0
    assert f"return {final['mean']:.2f} +/- {final['std']:.2f} over 7 episodes (greedy" in \
        capsys.readouterr().out
    # another seed is another evaluation: the default is not an accident of the policy
    other = load_agent(run).evaluate(seed=5 + 2_000_000)
    assert other.returns != res.returns


def test_eval_help_says_which_seeds(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    assert "seed + 500,000" in " ".join(capsys.readouterr().out.split())


def test_steps_rounded_up_to_whole_rollouts_say_so_once(tmp_path, capsys):
    cfg = resolve_config("CartPole-v1", overrides=dict(total_steps=1000))
    rollout = cfg.num_envs * cfg.num_steps
    assert rollout > 1000 or 1000 % rollout  # the preset cannot run exactly 1,000
    run = tmp_path / "r"
    assert main(["train", "--env", "CartPole-v1", "--steps", "1000", "--out", str(run),
                 "--set", "final_eval_episodes=0"]) == 0
    err = capsys.readouterr().err
    line = (f"1,000 steps \u2192 {cfg.steps_run:,}: whole rollouts of {cfg.num_envs} \u00d7 "
            f"{cfg.num_steps:,}")
    assert err.count(line) == 1
    assert f"/{cfg.steps_run:,}" in err and "/1,000" not in err  # the bar counts what runs
    assert json.loads((run / "result.json").read_text())["total_steps"] == cfg.steps_run
    assert main(["train", "--env", "CartPole-v1", "--steps", "1000", "-q", "--out",
                 str(tmp_path / "q"), "--set", "final_eval_episodes=0"]) == 0
    assert "whole rollouts" not in capsys.readouterr().err
    exact = resolve_config("CartPole-v1", overrides=dict(total_steps=2 * rollout))
    assert exact.rounding_note() is None and exact.steps_run == 2 * rollout


def test_train_help_says_steps_are_rounded(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    assert "rounded up to whole rollouts" in " ".join(capsys.readouterr().out.split())
