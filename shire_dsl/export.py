"""A trained run as a deployable policy: raw observations in, the deterministic action out.

:class:`DeployedPolicy` holds the actor and the run's frozen observation normaliser, and
picks the action the way ``Agent.act`` does (argmax for Discrete actions, the Gaussian
mean clipped to the action bounds for Box). It exports to

- ONNX through ``torch.onnx.export(..., dynamo=True)`` (needs ``onnx`` and ``onnxscript``:
  ``pip install 'shire-dsl[export]'``), input ``obs`` with a dynamic batch dimension,
  output ``action``;
- a ``torch.export`` program (``.pt2``, dynamic batch), loadable with
  ``torch.export.load(path).module()`` and no shire-dsl;
- TorchScript through ``torch.jit.trace`` (the forward has no data-dependent branch, so
  the trace is the whole program), loadable with ``torch.jit.load``. PyTorch has
  deprecated TorchScript in favour of ``torch.export``; it stays while torch ships it;
- an SB3 ``model.zip`` (PPO, ``MlpPolicy`` with the same weights) plus ``vecnormalize.pkl``
  where the run normalised observations.

Input dtypes: float32 ``[B, obs_dim]`` for Box observations, int64 ``[B]`` for Discrete.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from shire_dsl.ppo.agent import Agent, load_agent

__all__ = ["DeployedPolicy", "export_onnx", "export_pt2", "export_sb3", "export_torchscript", "load_agent"]


class DeployedPolicy(nn.Module):
    """Raw observations -> deterministic actions, normaliser inside (no gradient, no sampling)."""

    def __init__(self, agent: Agent):
        super().__init__()
        space = agent.space
        self.discrete_obs = space.discrete_obs
        self.discrete_actions = space.discrete_actions
        self.actor = agent.policy.actor
        norm = agent.obs_norm
        self.normalize = bool(norm.enabled) and not space.discrete_obs
        # The numbers ObsNormalizer itself computes with (float32 mean and 1/std); for a
        # Discrete observation they are scalars and unused.
        self.register_buffer("obs_mean", torch.from_numpy(np.atleast_1d(norm._mean).astype(np.float32)))
        self.register_buffer("obs_inv_std", torch.from_numpy(np.atleast_1d(norm._inv_std).astype(np.float32)))
        self.obs_clip = float(norm.clip)
        if not space.discrete_actions:
            self.register_buffer("act_low", torch.as_tensor(space.act_low, dtype=torch.float32))
            self.register_buffer("act_high", torch.as_tensor(space.act_high, dtype=torch.float32))
        self.eval()

    def example_input(self, batch: int = 2) -> torch.Tensor:
        if self.discrete_obs:
            return torch.zeros(batch, dtype=torch.int64)
        return torch.zeros(batch, self.obs_mean.shape[0], dtype=torch.float32)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.discrete_obs:
            x = obs.reshape(-1).to(torch.int64)
        else:
            x = obs.to(torch.float32)
            if self.normalize:
                x = torch.clamp((x - self.obs_mean) * self.obs_inv_std, -self.obs_clip, self.obs_clip)
        out = self.actor(x)
        if self.discrete_actions:
            return out.argmax(-1)
        return torch.minimum(torch.maximum(out, self.act_low), self.act_high)


def _exported_program(policy: DeployedPolicy) -> torch.export.ExportedProgram:
    """``policy`` traced by ``torch.export`` with a dynamic batch dimension."""
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        return torch.export.export(policy, (policy.example_input(),), dynamic_shapes=({0: batch},))


def export_pt2(policy: DeployedPolicy, path: str | Path) -> Path:
    """Write ``policy`` as a ``torch.export`` program (``torch.export.load(path).module()(obs)``)."""
    path = Path(path)
    torch.export.save(_exported_program(policy), str(path))
    return path


def export_onnx(policy: DeployedPolicy, path: str | Path) -> Path:
    """Write ``policy`` as ONNX (input ``obs``, output ``action``, dynamic batch)."""
    try:
        import onnxscript  # noqa: F401  (torch's dynamo exporter needs it)
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError(
            "ONNX export needs onnx and onnxscript: pip install 'shire-dsl[export]'") from e
    path = Path(path)
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        program = torch.onnx.export(
            policy, (policy.example_input(),), dynamo=True, input_names=["obs"],
            output_names=["action"], dynamic_shapes=({0: batch},), verbose=False)
    program.save(str(path))
    return path


def export_torchscript(policy: DeployedPolicy, path: str | Path) -> Path:
    """Write ``policy`` as TorchScript (``torch.jit.load(path)(obs)``)."""
    path = Path(path)
    with torch.no_grad():
        traced = torch.jit.trace(policy, (policy.example_input(),), check_trace=False)
    traced.save(str(path))
    return path


def export_sb3(agent: Agent, directory: str | Path) -> list[Path]:
    """Write an SB3 PPO ``model.zip`` with the run's weights (and ``vecnormalize.pkl`` if the
    run normalised observations) into ``directory``; returns the files written."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    c = agent.config
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    hidden = list(c.hidden_sizes)
    # as many envs as the run had: SB3 sizes its rollout buffer (and checks batch_size) by them
    venv = DummyVecEnv([lambda: gym.make(c.env_id, **c.env_kwargs)] * c.num_envs)
    policy_kwargs: dict[str, Any] = dict(net_arch=dict(pi=hidden, vf=hidden), activation_fn=nn.Tanh)
    if not agent.space.discrete_actions:
        policy_kwargs["log_std_init"] = c.log_std_init
    model = PPO("MlpPolicy", venv, gamma=c.gamma, gae_lambda=c.gae_lambda, n_steps=c.num_steps,
                batch_size=c.batch_size, n_epochs=c.n_epochs, learning_rate=c.learning_rate,
                ent_coef=c.ent_coef, vf_coef=c.vf_coef, max_grad_norm=c.max_grad_norm,
                clip_range=c.clip_coef, seed=c.seed, policy_kwargs=policy_kwargs, device="cpu")
    _copy_weights(agent, model.policy)
    written = [directory / "model.zip"]
    model.save(written[0])
    if agent.obs_norm.enabled and not agent.space.discrete_obs:
        norm = VecNormalize(venv, training=False, norm_obs=True, norm_reward=c.normalize_reward,
                            clip_obs=agent.obs_norm.clip, gamma=c.gamma, epsilon=1e-8)
        rms = agent.obs_norm.rms
        norm.obs_rms.mean, norm.obs_rms.var, norm.obs_rms.count = rms.mean.copy(), rms.var.copy(), rms.count
        written.append(directory / "vecnormalize.pkl")
        norm.save(written[1])
    venv.close()
    return written


def _linears(seq: nn.Sequential) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


def _copy_weights(agent: Agent, sb3_policy: Any) -> None:
    """Our actor/critic MLPs into SB3's ``mlp_extractor`` + ``action_net``/``value_net``."""
    ours_pi, ours_vf = _linears(agent.policy.actor), _linears(agent.policy.critic)
    theirs_pi = [*_linears(sb3_policy.mlp_extractor.policy_net), sb3_policy.action_net]
    theirs_vf = [*_linears(sb3_policy.mlp_extractor.value_net), sb3_policy.value_net]
    with torch.no_grad():
        for src, dst in zip(ours_pi + ours_vf, theirs_pi + theirs_vf, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        if not agent.space.discrete_actions:
            sb3_policy.log_std.copy_(agent.policy.log_std)
