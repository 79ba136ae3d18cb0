"""``shire export``: ONNX, torch.export, TorchScript and SB3 files act as the trained policy does, on
raw obs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shire_dsl.cli import main
from shire_dsl.io import runlog
from shire_dsl.ppo import load_agent, resolve_config, train

N_OBS = 1000


def _run(tmp_path_factory, env_id: str, **overrides):
    run_dir = tmp_path_factory.mktemp(env_id)
    config = resolve_config(env_id, overrides={
        "total_steps": 256, "num_envs": 1, "num_steps": 256, "batch_size": 64, "n_epochs": 1,
        "normalize_obs": True, "final_eval_episodes": 0, **overrides})
    train(config, run_dir=run_dir)
    return run_dir


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory):  # Box observations, Discrete actions
    return _run(tmp_path_factory, "CartPole-v1")


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):  # Box actions, bounded at +-2
    run_dir = _run(tmp_path_factory, "Pendulum-v1", log_std_init=-0.5)
    # A short run's means are near 0; scale the output layer so that many fall outside the
    # bounds and the exported clip is exercised.
    path = run_dir / runlog.CHECKPOINT_FILE
    state = runlog.load_checkpoint(path)
    state["policy"]["actor.4.weight"] *= 500.0
    runlog.save_checkpoint(path, state)
    return run_dir


def _raw_obs(agent, seed: int = 0) -> np.ndarray:
    """Observations on the scale the env produces them, some far out (the clip matters)."""
    rng = np.random.default_rng(seed)
    mean, std = agent.obs_norm.rms.mean, np.sqrt(agent.obs_norm.rms.var)
    scale = np.where(rng.random((N_OBS, 1)) < 0.1, 30.0, 2.0)  # 10 % beyond the obs clip
    return (mean + std * scale * rng.standard_normal((N_OBS, agent.space.obs_dim))).astype(np.float32)


@pytest.mark.parametrize("which", ["cartpole_run", "pendulum_run"])
def test_torchscript_and_onnx_act_like_the_policy_on_raw_observations(which, request, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    run_dir = request.getfixturevalue(which)
    onnx_file, ts_file = tmp_path / "policy.onnx", tmp_path / "policy.pt"
    assert main(["export", str(run_dir), "--onnx", str(onnx_file), "--torchscript", str(ts_file)]) == 0
    agent = load_agent(run_dir)
    obs = _raw_obs(agent)
    expected = agent.act(obs).numpy()

    scripted = torch.jit.load(str(ts_file))
    with torch.no_grad():
        got_ts = scripted(torch.from_numpy(obs)).numpy()
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    got_onnx = session.run(["action"], {"obs": obs})[0]
    one = session.run(["action"], {"obs": obs[:1]})[0]  # the batch dimension is dynamic
    if agent.space.discrete_actions:
        assert np.array_equal(got_ts, expected)
        assert np.array_equal(got_onnx, expected)
        assert np.array_equal(one, expected[:1])
    else:
        np.testing.assert_allclose(got_ts, expected, rtol=0, atol=1e-5)
        np.testing.assert_allclose(got_onnx, expected, rtol=0, atol=1e-5)
        np.testing.assert_allclose(one, expected[:1], rtol=0, atol=1e-5)
        assert (np.abs(expected) == 2.0).any()  # some actions clipped: the bounds are in the graph
    assert got_onnx.shape[0] == N_OBS


@pytest.fixture(scope="module")
def taxi_run(tmp_path_factory):  # Discrete observations (int64 [B])
    return _run(tmp_path_factory, "Taxi-v4", normalize_obs=False)


@pytest.mark.parametrize("which", ["cartpole_run", "pendulum_run", "taxi_run"])
def test_pt2_program_acts_like_the_policy_on_raw_observations(which, request, tmp_path):
    run_dir = request.getfixturevalue(which)
    pt2_file = tmp_path / "policy.pt2"
    assert main(["export", str(run_dir), "--pt2", str(pt2_file)]) == 0
    agent = load_agent(run_dir)
    if agent.space.discrete_obs:
        obs = np.random.default_rng(0).integers(0, agent.space.obs_dim, N_OBS)
    else:
        obs = _raw_obs(agent)
    expected = agent.act(obs).numpy()
    program = torch.export.load(str(pt2_file)).module()
    with torch.no_grad():
        got = program(torch.from_numpy(obs)).numpy()
        one = program(torch.from_numpy(obs[:1])).numpy()  # the batch dimension is dynamic
    assert got.shape[0] == N_OBS
    if agent.space.discrete_actions:
        assert np.array_equal(got, expected) and np.array_equal(one, expected[:1])
    else:
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
        np.testing.assert_allclose(one, expected[:1], rtol=0, atol=1e-5)
        assert (np.abs(expected) == 2.0).any()  # some actions clipped: the bounds are in the graph


def test_help_says_torchscript_is_deprecated(capsys):
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "FILE.pt2 (torch.export" in text and "torch.export.load(FILE).module()" in text
    assert "TorchScript, deprecated by PyTorch: prefer .pt2" in text


def test_sb3_export_predicts_the_policy_s_actions(cartpole_run, tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    assert main(["export", str(cartpole_run), "--sb3", str(tmp_path / "sb3")]) == 0
    agent = load_agent(cartpole_run)
    model = PPO.load(tmp_path / "sb3" / "model.zip", device="cpu")
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    norm = VecNormalize.load(str(tmp_path / "sb3" / "vecnormalize.pkl"),
                             DummyVecEnv([lambda: gym.make("CartPole-v1")]))
    obs = _raw_obs(agent, seed=1)
    actions, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
    assert np.array_equal(actions, agent.act(obs).numpy())


def test_export_without_a_target_is_a_usage_error(cartpole_run, capsys):
    assert main(["export", str(cartpole_run)]) == 2
    assert "nothing to export" in capsys.readouterr().err


def test_export_of_a_directory_that_is_no_run_is_a_usage_error(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--torchscript", str(tmp_path / "p.pt")]) == 2
    assert "not a run directory" in capsys.readouterr().err
