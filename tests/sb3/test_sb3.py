"""The intuition loss inside real Stable-Baselines3: gradients, save/load, raw observations."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

sb3 = pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from stable_baselines3 import A2C, PPO  # noqa: E402
from stable_baselines3.common.logger import KVWriter, Logger  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from shire_dsl.guide import compile_source  # noqa: E402
from shire_dsl.sb3 import IntuitionCallback, IntuitionPolicy, IntuitionRolloutBuffer  # noqa: E402

INTUITIONS = Path(__file__).resolve().parents[2] / "intuitions"
CARTPOLE = (INTUITIONS / "cartpole_angvel.intuit").read_text()

# A Box intuition: push the pendulum along its angular velocity (pumps energy in).
PENDULUM = """
intuition pendulum_pump for "Pendulum-v1" {
  observe theta_dot = obs[2]
  state spin {clockwise, counter} = threshold(theta_dot, 0.0)
  node torque {negative, positive} given spin {
    clockwise: 0.8, 0.2
    counter: 0.2, 0.8
  }
  actions box {
    0: torque
  }
  loss hinge margin 1.0 coef 0.5
}
"""


def _venv(env_id: str, n: int = 1, seed: int = 0) -> DummyVecEnv:
    venv = DummyVecEnv([lambda: gym.make(env_id) for _ in range(n)])
    venv.seed(seed)
    return venv


def _capture_first_update(model):
    """Record the first minibatch, the gradient SB3's train step produced, and the params."""
    seen: dict = {}
    buffer, policy = model.rollout_buffer, model.policy
    get_samples, step = buffer._get_samples, policy.optimizer.step

    def recording_get_samples(batch_inds, env=None):
        samples = get_samples(batch_inds, env)
        seen.setdefault("samples", samples)
        return samples

    def recording_step(*args, **kwargs):
        if "grads" not in seen:
            seen["grads"] = [p.grad.detach().clone() for p in policy.parameters()]
            seen["params"] = copy.deepcopy(policy.state_dict())
        return step(*args, **kwargs)

    buffer._get_samples = recording_get_samples
    policy.optimizer.step = recording_step
    return seen


def _grads_by_hand(model, seen, coef: float, algo: str) -> list[torch.Tensor]:
    """policy_loss + ent_coef * entropy_loss + vf_coef * value_loss + coef * intuition_loss."""
    policy = model.policy_class(model.observation_space, model.action_space, model.lr_schedule,
                                **model.policy_kwargs)
    policy.load_state_dict(seen["params"])
    policy.set_training_mode(True)
    s = seen["samples"]
    actions = s.actions.long().flatten() if isinstance(model.action_space, gym.spaces.Discrete) \
        else s.actions
    values, log_prob, entropy = super(IntuitionPolicy, policy).evaluate_actions(s.observations, actions)
    values = values.flatten()
    adv = s.advantages
    if algo == "ppo":
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        ratio = torch.exp(log_prob - s.old_log_prob)
        clip = model.clip_range(1.0)
        policy_loss = -torch.min(adv * ratio, adv * torch.clamp(ratio, 1 - clip, 1 + clip)).mean()
    else:
        policy_loss = -(adv * log_prob).mean()
    value_loss = F.mse_loss(s.returns, values)
    entropy_loss = -torch.mean(entropy)
    # The intuition's side from scratch: the minibatch's own (raw) observations.
    intuition = compile_source(policy.intuition_source)
    rows = intuition.prepare(s.observations)
    from shire_dsl.sb3._adapter import policy_output

    output = policy_output(policy.get_distribution(s.observations).distribution)
    intuition_loss = intuition.loss(rows, output)
    loss = policy_loss + model.ent_coef * entropy_loss + model.vf_coef * value_loss + coef * intuition_loss
    policy.optimizer.zero_grad()
    loss.backward(retain_graph=True)
    by_hand = [p.grad.detach().clone() for p in policy.parameters()]
    policy.optimizer.zero_grad()
    (coef * intuition_loss).backward()
    seen["intuition_grads"] = [p.grad for p in policy.parameters() if p.grad is not None]
    return by_hand


@pytest.mark.parametrize("algo, env_id, text", [
    ("ppo", "CartPole-v1", CARTPOLE),
    ("a2c", "CartPole-v1", CARTPOLE),
    ("ppo", "Pendulum-v1", PENDULUM),
])
def test_sb3_train_step_gradient_is_sb3_loss_plus_coef_times_intuition(algo, env_id, text):
    coef = 0.7
    common = dict(policy_kwargs=dict(intuition=text, intuition_coef=coef), seed=3,
                  ent_coef=0.01, max_grad_norm=1e9, rollout_buffer_class=IntuitionRolloutBuffer,
                  device="cpu")
    if algo == "ppo":
        model = PPO(IntuitionPolicy, _venv(env_id, 2), n_steps=32, batch_size=32, n_epochs=1, **common)
    else:
        model = A2C(IntuitionPolicy, _venv(env_id, 2), n_steps=16, **common)
    seen = _capture_first_update(model)
    # Trust off: the rows are the intuition's own (the trust test below covers trust).
    model.learn(model.n_steps * 2, callback=IntuitionCallback(trust="off", agreement=False))
    expected = _grads_by_hand(model, seen, coef, algo)
    for got, want in zip(seen["grads"], expected, strict=True):
        assert (got - want).abs().max() <= 1e-6 * max(1.0, float(want.abs().max()))
    # ... and the intuition's part of it is not negligible, so the check means something.
    assert max(float(g.abs().max()) for g in seen["intuition_grads"]) > 1e-3


def test_save_and_load_keep_the_intuition_text_not_its_path(tmp_path):
    file = tmp_path / "mine.intuit"
    file.write_text(CARTPOLE)
    model = PPO(IntuitionPolicy, _venv("CartPole-v1"), n_steps=64, batch_size=64, n_epochs=1,
                policy_kwargs=dict(intuition=str(file)), seed=0, device="cpu")
    model.learn(64, callback=IntuitionCallback())
    model.save(tmp_path / "model.zip")
    file.unlink()
    loaded = PPO.load(tmp_path / "model.zip", env=_venv("CartPole-v1"), device="cpu")
    assert isinstance(loaded.policy, IntuitionPolicy)
    assert loaded.policy.intuition_source == CARTPOLE
    assert loaded.policy.intuition.name == "cartpole_angvel"
    obs = torch.randn(16, 4)
    saved, back = model.policy.state_dict(), loaded.policy.state_dict()
    assert saved.keys() == back.keys()
    for key in saved.keys() - {"_extra_state"}:  # the extra state: the trust's (tested below)
        torch.testing.assert_close(saved[key], back[key])
    assert torch.equal(model.policy.intuition.encode(obs), loaded.policy.intuition.encode(obs))
    loaded.learn(64, callback=IntuitionCallback(), reset_num_timesteps=False)  # trains on


class _RecordObs(gym.Wrapper):
    """Every observation the env hands out, and whether it was a terminal one."""

    def __init__(self, env):
        super().__init__(env)
        self.seen: list[tuple[np.ndarray, bool]] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.seen.append((obs.copy(), False))
        return obs, info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self.seen.append((obs.copy(), term or trunc))
        return obs, r, term, trunc, info


def test_under_vecnormalize_the_intuition_reads_the_raw_observations():
    n_envs, n_steps = 2, 200  # CartPole episodes end inside the rollout: resets are covered
    venv = VecNormalize(DummyVecEnv([lambda: _RecordObs(gym.make("CartPole-v1"))] * n_envs))
    venv.seed(0)
    model = PPO(IntuitionPolicy, venv, n_steps=n_steps, batch_size=100, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    got = []
    prepare = model.policy.prepare_rows
    model.policy.prepare_rows = lambda raw: (got.append(raw.clone()), prepare(raw))[1]
    model.learn(n_steps * n_envs, callback=IntuitionCallback(trust="gated", agreement=False))
    raw = got[0]
    assert raw.shape == (n_envs * n_steps, 4)
    for i, env in enumerate(venv.envs):
        handed_out = [o for o, terminal in env.seen if not terminal][:n_steps]
        expected = torch.as_tensor(np.stack(handed_out))
        assert torch.equal(raw[i * n_steps:(i + 1) * n_steps], expected)  # get()'s order
        assert any(terminal for _, terminal in env.seen)
    normalised = torch.as_tensor(model.rollout_buffer.observations[:n_steps])
    assert not torch.allclose(normalised, raw[:n_steps], atol=1e-2)  # it was normalising


class _Records(KVWriter):
    def __init__(self):
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0):
        self.rows.append(dict(key_values))


def test_callback_logs_loss_and_agreement_and_decays_the_coefficient():
    model = PPO(IntuitionPolicy, _venv("CartPole-v1"), n_steps=64, batch_size=64, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE, intuition_coef=2.0), seed=0, device="cpu")
    records = _Records()
    model.set_logger(Logger(None, [records]))
    # gated: no probe before the first rollout, so the schedule is read at whole rollouts
    model.learn(64 * 4, callback=IntuitionCallback(schedule="linear:512", trust="gated"), log_interval=1)
    rows = [r for r in records.rows if "train/intuition_loss" in r]
    assert len(rows) == 3  # the first rollout has no previous update to report
    assert all(r["train/intuition_loss"] > 0 for r in rows)
    assert all(0.0 <= r["train/agreement"] <= 1.0 for r in records.rows)
    assert [r["train/intuition_coef"] for r in records.rows] == [2.0 * (1 - t / 512) for t in
                                                                 (64, 128, 192, 256)]


def test_trust_hook_sees_each_rollout_once_and_its_rows_are_trained_on():
    calls = []

    def no_trust(rows, actions, advantages):
        calls.append((rows.shape[0], actions.shape[0], advantages.shape))
        return model.policy.term.scale_rows(rows, torch.zeros(rows.shape[0]))

    model = PPO(IntuitionPolicy, _venv("CartPole-v1", 2), n_steps=32, batch_size=64, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    model.learn(128, callback=IntuitionCallback(trust=no_trust, agreement=False))
    assert calls == [(64, 64, (64,))] * 2
    assert model.policy.pop_intuition_loss() == 0.0  # zero trust: no pull


def test_default_trust_is_the_intuition_s_and_scales_the_rows_trained_on():
    model = PPO(IntuitionPolicy, _venv("CartPole-v1", 2), n_steps=64, batch_size=128, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    records = _Records()
    model.set_logger(Logger(None, [records]))
    seen = {}
    callback = IntuitionCallback()
    real_step = None

    def spy(rows, raw, actions, advantages, dist):
        seen.update(rows=rows.clone(), raw=raw.clone(), actions=actions.clone(),
                    advantages=advantages.clone(), logits=dist.logits.clone())
        return real_step(rows, raw, actions, advantages, dist)

    model.learn(128, callback=callback, log_interval=1)  # one rollout: trust starts at its prior
    assert callback.trust is not None  # the file has no trust option: the compiler's default
    real_step, callback.update_trust = callback.update_trust, spy
    model.learn(128, callback=callback, log_interval=1, reset_num_timesteps=False)
    # The rows trained on are the prepared rows, each sample's loss columns scaled by its
    # evidence row's trust in [0, 1].
    trained = model.rollout_buffer.intuition_rows
    n = model.policy.intuition.loss_columns
    prepared = seen["rows"][:, :n]
    weight = (trained[:, :n] * prepared).sum(1) / prepared.square().sum(1).clamp_min(1e-12)
    assert torch.allclose(trained[:, :n], weight.unsqueeze(1) * prepared, atol=1e-6)
    assert ((weight >= -1e-6) & (weight <= 1 + 1e-6)).all()
    assert torch.equal(trained[:, n:], seen["rows"][:, n:])  # agreement targets untouched
    assert seen["actions"].dtype == torch.int64 and seen["actions"].shape == (128,)
    assert all(0.0 <= r["train/trust_mean"] <= 1.0 for r in records.rows)
    off = IntuitionCallback(trust="off")
    model.learn(128, callback=off, reset_num_timesteps=False)
    assert off.trust is None


def test_save_and_load_keep_the_trust_s_evidence(tmp_path):
    model = PPO(IntuitionPolicy, _venv("CartPole-v1", 2), n_steps=64, batch_size=128, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    assert model.policy.trust_state() is None  # nothing seen yet
    callback = IntuitionCallback(trust="gated")  # the per-row evidence is gated's state
    model.learn(256, callback=callback)  # two rollouts
    state = callback.trust.state_dict()
    assert state["updates"] == 2
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", env=_venv("CartPole-v1", 2), device="cpu")
    kept = loaded.policy.trust_state()
    assert kept["updates"] == 2
    assert torch.equal(kept["sums"], state["sums"]) and torch.equal(kept["seen"], state["seen"])
    fresh = IntuitionCallback(trust="gated")
    loaded.learn(128, callback=fresh, reset_num_timesteps=False)  # one more rollout
    assert fresh.trust.state_dict()["updates"] == 3  # continued, not restarted from the prior
    assert not torch.equal(fresh.trust.state_dict()["seen"], state["seen"])


def test_save_and_load_keep_the_critic_trust_s_heads(tmp_path):
    """trust critic: its heads, optimiser and generator travel with model.save(); a callback
    after PPO.load continues from them exactly as the saving callback would have."""
    model = PPO(IntuitionPolicy, _venv("CartPole-v1", 2), n_steps=64, batch_size=128, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    callback = IntuitionCallback(trust="critic")
    model.learn(256, callback=callback)
    state = callback.trust.state_dict()
    assert state["critic"]["heads"] is not None
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", env=_venv("CartPole-v1", 2), device="cpu")
    kept = loaded.policy.trust_state()
    assert torch.equal(kept["critic"]["heads"]["w1"], state["critic"]["heads"]["w1"])
    assert torch.equal(kept["critic"]["generator"], state["critic"]["generator"])
    fresh = IntuitionCallback(trust="critic")
    loaded.learn(128, callback=fresh, reset_num_timesteps=False)
    assert fresh.trust.state_dict()["updates"] == 3
    assert fresh.trust.state_dict()["critic"]["heads"]["w1"].shape == state["critic"]["heads"]["w1"].shape


def test_training_without_the_callback_is_an_error_not_a_silent_no_op():
    model = PPO(IntuitionPolicy, _venv("CartPole-v1"), n_steps=32, batch_size=32, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), device="cpu")
    with pytest.raises(RuntimeError, match="IntuitionCallback"):
        model.learn(32)


def test_an_intuition_for_other_observations_fails_at_construction():
    from shire_dsl.guide import ObservationError

    with pytest.raises(ObservationError, match=r"CartPole-v1 observations must be a batch of "
                       r"shape \[B, 4\]; got shape \[1, 3\]"):
        PPO(IntuitionPolicy, _venv("Pendulum-v1"), policy_kwargs=dict(intuition=CARTPOLE), device="cpu")


def test_policy_alias_as_rl_zoo_reads_the_hyperparameter_file(monkeypatch):
    yaml = pytest.importorskip("yaml")
    root = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(root)  # the file names intuitions relative to the repository root
    zoo = root / "examples" / "sb3_zoo"
    params = yaml.safe_load((zoo / "ppo.yml").read_text())["CartPole-v1"]
    assert params["policy"] == "IntuitionPolicy"
    policy_kwargs = eval(params["policy_kwargs"])  # as the Zoo does
    model = PPO(params["policy"], _venv("CartPole-v1"), n_steps=32, batch_size=32,
                policy_kwargs=policy_kwargs, device="cpu")
    assert isinstance(model.policy, IntuitionPolicy)


def test_a_shipped_intuition_is_found_by_name_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("cartpole_angvel.intuit", "intuitions/cartpole_angvel.intuit"):
        model = PPO(IntuitionPolicy, _venv("CartPole-v1"), policy_kwargs=dict(intuition=name),
                    device="cpu")
        assert model.policy.intuition_source == CARTPOLE
    with pytest.raises(FileNotFoundError, match="neither"):
        PPO(IntuitionPolicy, _venv("CartPole-v1"), policy_kwargs=dict(intuition="nope.intuit"))


def test_until_reward_reads_the_same_window_as_shire_train():
    from collections import deque

    model = PPO(IntuitionPolicy, _venv("CartPole-v1"), n_steps=32, batch_size=32, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    for text, window in [("until_reward:1000", 10), ("until_reward:1000:3", 3)]:
        callback = IntuitionCallback(schedule=text, agreement=False)
        model.learn(32, callback=callback)
        assert callback.schedule.window == window
        model.ep_info_buffer = deque([{"r": float(r)} for r in range(1, 21)], maxlen=100)
        assert callback._recent_return() == np.mean(range(21 - window, 21))
    with pytest.raises(ValueError, match="stats_window_size >= 500"):
        model.learn(32, callback=IntuitionCallback(schedule="until_reward:1:500"))


@pytest.mark.slow
@pytest.mark.parametrize("extra", [[], ["--normalize"]])
def test_the_sb3_example_runs_end_to_end(tmp_path, extra):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "model"
    proc = subprocess.run([sys.executable, str(root / "examples" / "sb3_cartpole.py"),
                           # the default trust first measures the intuition (about 1,000
                           # steps, counted in the budget), then trains
                           "--steps", "2048", "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "model.zip").is_file()
    line = proc.stdout.strip().splitlines()[-1]
    assert line.startswith("cartpole_angvel: eval return ")
    mean = float(line.split("eval return ")[1].split()[0])
    assert 8.0 <= mean <= 500.0  # a CartPole return, from the reloaded zip
    assert "intuition_loss" in proc.stdout and "agreement" in proc.stdout  # in SB3's own log


def test_the_step_is_the_one_our_ppo_takes():
    from shire_dsl.guide.step import IntuitionStep
    from shire_dsl.ppo import Run, resolve_config

    model = PPO(IntuitionPolicy, _venv("CartPole-v1"), n_steps=32, batch_size=32, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), device="cpu")
    callback = IntuitionCallback()
    model.learn(32, callback=callback)
    run = Run(resolve_config("CartPole-v1", overrides=dict(final_eval_episodes=0)),
              aux=compile_source(CARTPOLE))
    assert type(callback.intuition_step) is type(run.ppo.intuition) is IntuitionStep
    run.ppo.envs.close()


def test_the_trust_state_is_saved_whatever_its_shape(tmp_path):
    model = PPO(IntuitionPolicy, _venv("CartPole-v1"), n_steps=32, batch_size=32, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), device="cpu")
    state = {"kind": "another", "table": torch.arange(6.0).reshape(2, 3), "updates": 4}
    model.policy.keep_trust_state(state)  # what another trust kind's state_dict() might be
    model.save(tmp_path / "model.zip")
    kept = PPO.load(tmp_path / "model.zip", device="cpu").policy.trust_state()
    assert kept["kind"] == "another" and kept["updates"] == 4
    assert torch.equal(kept["table"], state["table"])


def test_save_and_load_keep_the_returns_trust_s_probe(tmp_path):
    """trust returns (the default): the probe is measured once per run; a callback after
    PPO.load continues from the saved probe and gate instead of measuring again."""
    model = PPO(IntuitionPolicy, _venv("CartPole-v1", 2), n_steps=64, batch_size=128, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    callback = IntuitionCallback()
    model.learn(2000, callback=callback)  # the budget holds the probe's steps, then rollouts
    probe = callback.trust.report()["probe"]
    assert callback.trust.state_dict()["kind"] == "returns" and probe["steps"] > 0
    trained = model.num_timesteps - probe["steps"]  # the probe's steps are counted
    assert trained > 0 and trained % 128 == 0
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", env=_venv("CartPole-v1", 2), device="cpu")
    fresh = IntuitionCallback()
    before = loaded.num_timesteps
    loaded.learn(128, callback=fresh, reset_num_timesteps=False)
    assert loaded.num_timesteps == before + 128  # no second probe
    assert fresh.trust.report()["probe"] == probe


def test_a_budget_the_probe_uses_up_is_said():
    model = PPO(IntuitionPolicy, _venv("CartPole-v1", 2), n_steps=64, batch_size=128, n_epochs=1,
                policy_kwargs=dict(intuition=CARTPOLE), seed=0, device="cpu")
    with pytest.warns(UserWarning, match="none are left for a rollout"):
        model.learn(256, callback=IntuitionCallback())  # the probe alone takes about 1,000
    assert model.num_timesteps > 256  # the probe's steps, counted; no rollout after them
