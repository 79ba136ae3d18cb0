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
- an SB3 ``model.zip`` (PPO, ``MlpPolicy`` with the same weights; a prior-guided run's:
  ``IntuitionPolicy``) plus ``vecnormalize.pkl`` where the run normalised observations.

Input dtypes: float32 ``[B, obs_dim]`` for Box observations, int64 ``[B]`` for Discrete.

A run trained with a guide that biases the logits (the logit prior) acts on the network's
output plus that bias of the RAW observations, so the exported module holds it too
(:class:`GuideBias`): the intuition's kernel encodes the raw observations in float64 as in
training (hard evidence then gathers the prior's row of its bias table, soft memberships mix
the table's q first), and for a Discrete observation the bias of every observation is one
table. The ONNX file computes the kernel in float64 as well; three translations keep it
exact where torch's exporter is not (:func:`onnx_translations`). An SB3 ``MlpPolicy`` cannot
hold the prior: such a run's SB3 model is a :class:`shire_dsl.sb3.IntuitionPolicy` with the
intuition's text and the guide (loading it needs shire-dsl; under ``vecnormalize.pkl`` its
prior reads raw observations from the VecNormalize env, ``policy.read_raw_from(env)``).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from shire_dsl.guide.mechanism import Guide, Mechanism
from shire_dsl.ppo.agent import Agent, load_agent
from shire_dsl.ppo.envs import SpaceInfo

__all__ = ["DeployedPolicy", "GuideBias", "KernelEncoder", "export_onnx", "export_pt2",
           "export_sb3", "export_torchscript", "load_agent", "onnx_translations"]


class KernelEncoder(nn.Module):
    """An intuition's kernel as a module: raw Box observations ``[B, obs_dim]`` -> evidence
    indices ``[B]`` (int64) or memberships ``[B, N_EVIDENCE]``, computed in float64 as the
    prior computes them in training. The kernel's NaN check (a data-dependent branch) is left
    out: a NaN observation gives the evidence its comparisons give."""

    def __init__(self, intuition: Any):
        super().__init__()
        self.encode = intuition.kernel.encode  # the generated module's encoder
        if not self.encode.box:
            raise ValueError("KernelEncoder reads Box observations; a Discrete observation's "
                             "bias is a table over every observation (PriorBias)")
        # The kernel builds its constant tensors (bin edges) once per device and dtype and
        # keeps them: build them here, outside any tracing, so that an exporter's fake
        # tensors are never what the kernel keeps.
        self.encode.evidence(torch.zeros(1, self.encode.kernel["OBS_N"], dtype=torch.float64),
                             torch.float64)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.encode.evidence(obs.to(torch.float64), torch.float64)


class PriorBias(nn.Module):
    """One mechanism's logit bias of raw observations, as its ``logit_bias`` computes it.

    Box observations: the kernel's evidence, then the row of the mechanism's bias table
    ``row_bias`` [E, n] (hard evidence: a gather) or ``bias_of_q(memberships @ table)`` (soft).
    Discrete observations: ``logit_bias`` of every observation, one table [OBS_N, n].
    """

    def __init__(self, mechanism: Mechanism, space: SpaceInfo):
        super().__init__()
        self.kind = mechanism.kind
        self.discrete_obs = space.discrete_obs
        self.soft = False
        if space.discrete_obs:
            every = torch.arange(space.obs_dim)
            with torch.no_grad():
                self.register_buffer("obs_bias", mechanism.logit_bias(every).float().clone())
            return
        row_bias = getattr(mechanism, "row_bias", None)
        bias_of_q = getattr(mechanism, "bias_of_q", None)
        if row_bias is None or bias_of_q is None:
            raise ValueError(f"export: the guide's {mechanism.kind!r} biases the logits but "
                             "has no bias table (row_bias, bias_of_q) to put in the exported "
                             "policy")
        self.encoder = KernelEncoder(mechanism.intuition)
        self.soft = bool(mechanism.intuition.soft)
        self.register_buffer("row_bias", row_bias.detach().float().clone())  # [E, n]
        if self.soft:
            self.register_buffer("table", mechanism.table.detach().to(torch.float64).clone())
            self._bias_of_q = bias_of_q

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.discrete_obs:
            return self.obs_bias.index_select(0, obs.reshape(-1).to(torch.int64))
        e = self.encoder(obs)
        if self.soft:  # the memberships mix the table's rows, as the mechanism does
            return self._bias_of_q(e @ self.table).float()
        return self.row_bias.index_select(0, e.reshape(-1))


class GuideBias(nn.Module):
    """The sum of a guide's logit biases (its mechanisms that bias), as ``Guide.logit_bias``."""

    def __init__(self, guide: Guide, space: SpaceInfo):
        super().__init__()
        self.parts = nn.ModuleList(
            PriorBias(m, space) for m in guide.mechanisms
            if type(m).logit_bias is not Mechanism.logit_bias)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        total = self.parts[0](obs)
        for part in self.parts[1:]:
            total = total + part(obs)
        return total


def guide_bias_module(agent: Agent) -> GuideBias | None:
    """The loaded policy's guide bias as a module, or None where it acts without one."""
    prior = agent.policy.prior
    if prior is None:
        return None
    guide = getattr(prior, "__self__", None)
    if not isinstance(guide, Guide):
        raise ValueError("export: the policy's logit bias is not a guide's (Guide.logit_bias); "
                         "it cannot be put in the exported policy")
    module = GuideBias(guide, agent.space)
    return module if len(module.parts) else None


class DeployedPolicy(nn.Module):
    """Raw observations -> deterministic actions, the normaliser and the guide's logit bias
    (a prior) inside (no gradient, no sampling)."""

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
        # The guide's bias of the raw observations (the logit prior), as Agent.act adds it.
        self.prior = guide_bias_module(agent)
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
        if self.prior is not None:
            out = out + self.prior(obs)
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
            output_names=["action"], dynamic_shapes=({0: batch},), verbose=False,
            custom_translation_table=onnx_translations())
    program.save(str(path))
    return path


def onnx_translations() -> dict[Any, Any]:
    """ONNX translations that keep an exported kernel's float64 numbers (torch 2.13's
    exporter, onnxruntime 1.32):

    - ``aten.scalar_tensor``: a Python number in a float64 expression (a threshold ``0.1``,
      ``pi``) becomes a constant of the dtype asked for, not a float32 constant cast up
      (which moves thresholds by 1e-8 and changes actions);
    - ``hypot``, which has no ONNX translation: ``sqrt(x * x + y * y)``;
    - ``atan2``: onnxruntime has no float64 ``Atan``; the Cephes arctangent in ops it has.

    Elementary functions (``sin``, ``exp``, ``sqrt`` of a sum, ``atan2``) may differ from
    torch's in the last bit, which moves a state only for an observation that close to
    its threshold.
    """
    from onnxscript import ir
    from onnxscript import opset18 as op

    def constant(value: float, like: Any) -> Any:
        return op.CastLike(op.Constant(value=ir.tensor(value, dtype=ir.DataType.DOUBLE)), like)

    def scalar_tensor(s: float, dtype: int = 1, layout: str = "", device: str = "",
                      pin_memory: bool = False) -> Any:
        dtype = 1 if dtype in (-1, None) else dtype  # unset: float32, as torch's default
        return op.Constant(value=ir.tensor(s, dtype=ir.DataType(dtype)))

    def hypot(x: Any, y: Any) -> Any:
        return op.Sqrt(op.Add(op.Mul(x, x), op.Mul(y, y)))

    def atan2(y: Any, x: Any) -> Any:
        ax, ay = op.Abs(x), op.Abs(y)
        hi, lo = op.Max(ax, ay), op.Min(ax, ay)
        zero, one = constant(0.0, x), constant(1.0, x)
        t = op.Div(lo, op.Where(op.Equal(hi, zero), one, hi))  # in [0, 1]
        # Cephes atan: above 0.66, atan(t) = pi/4 + atan((t - 1) / (t + 1))
        reduce = op.Greater(t, constant(0.66, x))
        u = op.Where(reduce, op.Div(op.Sub(t, one), op.Add(t, one)), t)
        z = op.Mul(u, u)
        p = constant(_ATAN_P[0], x)
        for c in _ATAN_P[1:]:
            p = op.Add(op.Mul(p, z), constant(c, x))
        q = op.Add(z, constant(_ATAN_Q[0], x))
        for c in _ATAN_Q[1:]:
            q = op.Add(op.Mul(q, z), constant(c, x))
        a = op.Add(op.Mul(u, op.Div(op.Mul(z, p), q)), u)
        a = op.Where(reduce, op.Add(op.Add(a, constant(0.5 * _MOREBITS, x)),
                                    constant(math.pi / 4, x)), a)
        a = op.Where(op.Greater(ay, ax), op.Sub(constant(math.pi / 2, x), a), a)
        a = op.Where(op.Less(x, zero), op.Sub(constant(math.pi, x), a), a)
        return op.Where(op.Less(y, zero), op.Neg(a), a)

    return {torch.ops.aten.scalar_tensor.default: scalar_tensor,
            torch.ops.prims.hypot.default: hypot, torch.ops.aten.hypot.default: hypot,
            torch.ops.aten.atan2.default: atan2}


# Cephes atan.c (double): atan(x) = x + x z P(z) / Q(z), z = x^2, for |x| <= 0.66 (Q monic).
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_MOREBITS = 6.123233995736765886130e-17  # pi/2's bits beyond double


def export_torchscript(policy: DeployedPolicy, path: str | Path) -> Path:
    """Write ``policy`` as TorchScript (``torch.jit.load(path)(obs)``)."""
    path = Path(path)
    with torch.no_grad(), warnings.catch_warnings():
        # a kernel unpacks its observation components (a fixed count), never the batch
        warnings.filterwarnings("ignore", "Iterating over a tensor", torch.jit.TracerWarning)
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
    normalized = bool(agent.obs_norm.enabled) and not agent.space.discrete_obs
    policy: Any = "MlpPolicy"
    if agent.policy.prior is not None:  # the guide's logit bias: shire_dsl.sb3's policy holds it
        from shire_dsl.sb3 import IntuitionPolicy

        policy = IntuitionPolicy
        policy_kwargs.update(intuition=Path(c.intuition).read_text(encoding="utf-8"),
                             normalized_obs=normalized)
        if c.guide is not None:
            policy_kwargs["guide"] = c.guide
        if c.env_kwargs:
            policy_kwargs["env_kwargs"] = dict(c.env_kwargs)
    model = PPO(policy, venv, gamma=c.gamma, gae_lambda=c.gae_lambda, n_steps=c.num_steps,
                batch_size=c.batch_size, n_epochs=c.n_epochs, learning_rate=c.learning_rate,
                ent_coef=c.ent_coef, vf_coef=c.vf_coef, max_grad_norm=c.max_grad_norm,
                clip_range=c.clip_coef, seed=c.seed, policy_kwargs=policy_kwargs, device="cpu")
    if agent.policy.prior is not None:
        _check_same_prior(agent, model.policy)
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


def _check_same_prior(agent: Agent, sb3_policy: Any) -> None:
    """The SB3 policy's prior, rebuilt from the guide's text, must be the run's."""
    space = sb3_policy.observation_space
    space.seed(agent.config.seed)
    raw = np.stack([space.sample() for _ in range(256)])
    ours = agent.policy.prior_bias(raw)
    theirs = sb3_policy.prior_bias(raw)
    if theirs is None or not torch.equal(ours, theirs.cpu()):
        raise ValueError("SB3 export: the SB3 policy's logit prior, built from the guide "
                         f"{agent.config.guide!r}, is not the run's policy's")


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
