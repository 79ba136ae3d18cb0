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


# -- a run guided by a logit prior: the intuition's kernel is inside the exported policy ------

PENDULUM = """
intuition pendulum_pump for "Pendulum-v1" {
  observe theta_dot = obs[2]
  state spin {clockwise, counter} = threshold(theta_dot, 0.0) softness 0.5
  node torque {negative, positive} given spin {
    clockwise: 0.8, 0.2
    counter: 0.2, 0.8
  }
  actions box {
    0: torque
  }
}
"""


def _prior_run(tmp_path_factory, env_id: str, intuition: str, steps: int = 256, **overrides):
    from shire_dsl import load
    from shire_dsl.registry import intuition_path

    run_dir = tmp_path_factory.mktemp(f"{env_id}-prior")
    if "{" in intuition:  # text: a file of its own
        path = run_dir.parent / f"{run_dir.name}.intuit"
        path.write_text(intuition)
    else:
        path = intuition_path(intuition)
    config = resolve_config(env_id, overrides={
        "total_steps": steps, "num_envs": 1, "num_steps": 256, "batch_size": 64, "n_epochs": 1,
        "final_eval_episodes": 0, "greedy_every": 0, "intuition": str(path),
        "guide": "prior beta 1 floor 0.1", **overrides})
    train(config, load(path), run_dir=run_dir)
    return run_dir


@pytest.fixture(scope="module")
def cartpole_prior_run(tmp_path_factory):  # the paper's angle net: greedy returns vary
    return _prior_run(tmp_path_factory, "CartPole-v1", "cartpole.intuit", normalize_obs=True)


@pytest.fixture(scope="module")
def lander_prior_run(tmp_path_factory):  # soft states: memberships mix the table's rows
    return _prior_run(tmp_path_factory, "LunarLander-v3", "lunarlander_lander.intuit",
                      steps=2048, num_envs=8, num_steps=32)


@pytest.fixture(scope="module")
def taxi_prior_run(tmp_path_factory):  # Discrete observations: one bias row per observation
    return _prior_run(tmp_path_factory, "Taxi-v4", "taxi.intuit")


@pytest.fixture(scope="module")
def pendulum_prior_run(tmp_path_factory):  # Box actions: the mean shifted, then clipped
    return _prior_run(tmp_path_factory, "Pendulum-v1", PENDULUM, normalize_obs=True)


def _obs_for(agent, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if agent.space.discrete_obs:
        return rng.integers(0, agent.space.obs_dim, N_OBS)
    if agent.obs_norm.enabled:
        return _raw_obs(agent, seed)
    space = __import__("gymnasium").make(agent.config.env_id).observation_space
    space.seed(seed)
    return np.stack([space.sample() for _ in range(N_OBS)]).astype(np.float32)


def _same_actions(got: np.ndarray, expected: np.ndarray, discrete: bool) -> None:
    if discrete:
        assert np.array_equal(got, expected)
    else:
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("which", ["cartpole_prior_run",
                                   pytest.param("lander_prior_run", marks=pytest.mark.slow),
                                   "taxi_prior_run", "pendulum_prior_run"])
def test_a_prior_guided_policy_exports_with_its_prior(which, request, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from shire_dsl.export import DeployedPolicy

    run_dir = request.getfixturevalue(which)
    files = {k: tmp_path / f"policy.{k}" for k in ("onnx", "pt2", "pt")}
    assert main(["export", str(run_dir), "-q", *(a for f in files.values() for a in ("-o", str(f)))]) == 0
    agent = load_agent(run_dir)
    assert agent.policy.prior is not None
    obs = _obs_for(agent)
    expected = agent.act(obs).numpy()
    discrete = agent.space.discrete_actions
    session = ort.InferenceSession(str(files["onnx"]), providers=["CPUExecutionProvider"])
    program = torch.export.load(str(files["pt2"])).module()
    scripted = torch.jit.load(str(files["pt"]))
    with torch.no_grad():
        got = {"onnx": session.run(["action"], {"obs": obs})[0],
               "pt2": program(torch.from_numpy(obs)).numpy(),
               "pt": scripted(torch.from_numpy(obs)).numpy()}
        one = session.run(["action"], {"obs": obs[:1]})[0]  # the batch dimension is dynamic
        bare = DeployedPolicy(agent)
        bare.prior = None
        without = bare(torch.from_numpy(obs)).numpy()
    for kind, actions in got.items():
        assert actions.shape[0] == N_OBS, kind
        _same_actions(actions, expected, discrete)
    _same_actions(one, expected[:1], discrete)
    assert not np.allclose(without, expected)  # the network alone acts otherwise: the prior is in


def _onnx_returns(session, agent, episodes: int) -> tuple[float, ...]:
    """``evaluate``'s episodes (its envs, seeds and quotas) with ONNX choosing the actions."""
    from shire_dsl.ppo.envs import make_vec_env
    from shire_dsl.ppo.evaluate import MAX_EVAL_ENVS
    from shire_dsl.ppo.plan import plan_eval

    c = agent.config
    seed = plan_eval(c, episodes, None, None).seed
    n = min(episodes, MAX_EVAL_ENVS)
    quota = np.array([(episodes + i) // n for i in range(n)])
    envs = make_vec_env(c.env_id, n, env_kwargs=c.env_kwargs)
    returns: list[list[float]] = [[] for _ in range(n)]
    try:
        obs, _ = envs.reset(seed=seed)
        done, ep_ret = np.zeros(n, np.int64), np.zeros(n)
        while (done < quota).any():
            act = session.run(["action"], {"obs": np.asarray(obs, np.float32)})[0]
            obs, reward, term, trunc, _ = envs.step(act)
            ep_ret += reward
            for i in np.flatnonzero(term | trunc):
                if done[i] < quota[i]:
                    returns[i].append(float(ep_ret[i]))
                    done[i] += 1
                ep_ret[i] = 0.0
    finally:
        envs.close()
    return tuple(r for env_returns in returns for r in env_returns)


@pytest.mark.parametrize("which,episodes", [
    ("cartpole_prior_run", 10),
    pytest.param("lander_prior_run", 4, marks=pytest.mark.slow)])  # soft states: the slow tier
def test_the_greedy_onnx_policy_reproduces_shire_eval_s_return(which, episodes, request,
                                                               tmp_path, capsys):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    run_dir = request.getfixturevalue(which)
    onnx_file = tmp_path / "policy.onnx"
    assert main(["export", str(run_dir), "--onnx", str(onnx_file), "-q"]) == 0
    agent = load_agent(run_dir)
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    got = _onnx_returns(session, agent, episodes)
    evaluated = agent.evaluate(episodes=episodes)
    assert got == evaluated.returns
    assert len(set(got)) > 1  # returns that vary: the same actions, not the same ceiling
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", str(episodes)]) == 0
    assert f"return {np.mean(got):.2f} +/- {np.std(got):.2f} over {episodes}" in capsys.readouterr().out


def test_the_sb3_export_of_a_prior_guided_run_is_an_intuition_policy_that_acts_alike(
        cartpole_prior_run, tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from shire_dsl.sb3 import IntuitionPolicy

    assert main(["export", str(cartpole_prior_run), "--sb3", str(tmp_path / "sb3"), "-q"]) == 0
    agent = load_agent(cartpole_prior_run)
    model = PPO.load(tmp_path / "sb3" / "model.zip", device="cpu")
    assert isinstance(model.policy, IntuitionPolicy) and model.policy.biased
    assert model.policy.policy_guide.text == "prior beta 1 floor 0.1"
    norm = VecNormalize.load(str(tmp_path / "sb3" / "vecnormalize.pkl"),
                             DummyVecEnv([lambda: gym.make("CartPole-v1")] * 4))
    norm.seed(3)
    obs = norm.reset()
    with pytest.raises(RuntimeError, match="read_raw_from"):  # normalised: its raw obs unknown
        model.predict(obs, deterministic=True)
    model.policy.read_raw_from(norm)
    for _ in range(50):
        actions, _ = model.predict(obs, deterministic=True)
        assert np.array_equal(actions, agent.act(norm.get_original_obs()).numpy())
        obs, *_ = norm.step(actions)


def test_the_exported_kernel_keeps_float64_numbers_through_onnx(tmp_path):
    """Every function of the language, thresholds at numbers float32 cannot hold: the ONNX
    kernel's evidence is the kernel's own."""
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from pathlib import Path

    from shire_dsl import load
    from shire_dsl.export import KernelEncoder, onnx_translations

    net = Path(__file__).parent / "compiler" / "nets" / "functions.intuit"
    intuition = load(net)
    encoder = KernelEncoder(intuition)
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        program = torch.onnx.export(encoder, (torch.zeros(2, 4),), dynamo=True,
                                    input_names=["obs"], dynamic_shapes=({0: batch},),
                                    verbose=False, custom_translation_table=onnx_translations())
    program.save(str(tmp_path / "kernel.onnx"))
    session = ort.InferenceSession(str(tmp_path / "kernel.onnx"), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    obs = (rng.standard_normal((20_000, 4)) * 2).astype(np.float32)
    obs[:100, 0] = np.float32(-0.3)  # f_min's threshold: -0.3 in float32 is below -0.3
    got = session.run(None, {"obs": obs})[0]
    expected = intuition.encode(torch.from_numpy(obs), torch.float64).numpy()  # as the prior
    assert np.array_equal(got, expected)
