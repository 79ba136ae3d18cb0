"""``IntuitionPolicy``: SB3's ``ActorCriticPolicy`` whose training step also pulls toward an intuition.

SB3's ``PPO.train()`` and ``A2C.train()`` build their loss inline and call
``policy.evaluate_actions(obs, actions)`` once per minibatch. This policy computes the
intuition loss there, on the same forward pass, and returns the log-probabilities through
:class:`_AddGradient`: an identity in the forward pass whose backward pass also sends
``coef`` times the intuition loss's gradient into the policy. SB3's own loss, logging,
clipping and optimiser step run unmodified; no ``train()`` is copied.

The minibatch's intuition rows come from :class:`~shire_dsl.sb3.buffer.IntuitionRolloutBuffer`,
which hands them over (:meth:`IntuitionPolicy.bind_rows`) together with the very
observation tensor it yields, so that a row can never meet another sample's output.

``guide`` picks how the intuition guides, as ``shire train``'s ``guide`` does (None: the
file's guide clause, else the hinge). A guide with a logit prior makes the action
distribution's logits (Box: its mean) the network's plus ``Guide.logit_bias`` of the RAW
observations, wherever the policy acts or is scored: ``forward`` (rollouts, their old
log-probabilities), ``evaluate_actions`` (the loss; the bias of the rollout's raw
observations, bound per minibatch like the rows), ``get_distribution`` and ``predict``.
Under ``VecNormalize`` the policy is given normalised observations; it reads their raw
values from the VecNormalize that returned them (:meth:`IntuitionPolicy.read_raw_from`; the
callback links the training env) and refuses observations it cannot match.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    CategoricalDistribution,
    DiagGaussianDistribution,
    Distribution,
)
from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel

from shire_dsl import registry
from shire_dsl.guide import compile_source
from shire_dsl.sb3._adapter import intuition_term, policy_guide


class _AddGradient(torch.autograd.Function):
    """``log_prob`` unchanged; backward adds ``coef * d(term)/d(params)`` to the graph.

    Equivalent to adding ``coef * term`` to whatever loss the caller builds from
    ``log_prob``, as long as that loss depends on ``log_prob`` (SB3's policy loss does).
    """

    @staticmethod
    def forward(ctx, log_prob: torch.Tensor, term: torch.Tensor, coef: float) -> torch.Tensor:
        ctx.coef = coef
        ctx.term_shape = term.shape
        return log_prob.clone()

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        grad_term = grad_output.new_full(ctx.term_shape, ctx.coef)
        return grad_output, grad_term, None


def read_intuition(intuition: str) -> tuple[str, str]:
    """(source text, file name) from ``.intuit`` text or a path to an ``.intuit`` file; a
    shipped intuition's name (``"cartpole_angvel.intuit"``, or under ``intuitions/``) is found
    from any directory."""
    if "\n" not in intuition and "{" not in intuition:
        path = Path(intuition)
        if not path.is_file() and path.parent in (Path("."), Path("intuitions")) \
                and path.name in registry.shipped():
            path = registry.intuition_path(path.name)
        if not path.is_file():
            raise FileNotFoundError(
                f"intuition {intuition!r} is neither .intuit text nor an existing file")
        return path.read_text(encoding="utf-8"), str(path)
    return intuition, "<policy_kwargs>"


class IntuitionPolicy(ActorCriticPolicy):
    """An actor-critic policy trained with ``coef × intuition loss`` added (PPO, A2C).

    :param intuition: ``.intuit`` source text, or a path to a ``.intuit`` file (read once;
        :class:`~shire_dsl.sb3.callback.IntuitionCallback` then stores the text in the
        model's ``policy_kwargs``, so that ``model.save()`` keeps the intuition itself).
    :param intuition_coef: λ; None takes the ``coef`` of the intuition's ``loss`` line.
        The callback's schedule updates it once per rollout.
    :param env_kwargs: the ``gymnasium.make`` keyword arguments the env was made with, where
        they change its spaces: the intuition is checked against the env they make.
    :param guide: how the intuition guides (``"prior beta 1 floor 0.1"``, ``"hinge +
        prior"``, ``"off"``; docs/language.md); None takes the file's guide clause, else the
        hinge. Without the hinge there is no pull (λ is 0). Mechanisms that act for the
        student or shape the reward are refused (SB3 runs its own rollouts).
    :param normalized_obs: the observations it is given are ``VecNormalize``'s (the callback
        sets it, and a saved model keeps it): a prior then refuses observations whose raw
        values no linked VecNormalize holds, instead of reading normalised ones as raw.
    Every other argument is ``ActorCriticPolicy``'s.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule,
                 *args: Any, intuition: str, intuition_coef: float | None = None,
                 env_kwargs: dict[str, Any] | None = None, guide: str | None = None,
                 normalized_obs: bool = False, **kwargs: Any):
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)
        self.intuition_source, file = read_intuition(intuition)
        self.env_kwargs = dict(env_kwargs or {})
        self.intuition = compile_source(self.intuition_source, file, self.env_kwargs)
        self.term = intuition_term(self.intuition)
        self.policy_guide = policy_guide(guide, self.intuition)
        self.guide = self.policy_guide.guide  # the mechanisms beside the hinge, or None
        if not self.policy_guide.hinge and intuition_coef:
            raise ValueError(f"intuition_coef={intuition_coef} weighs the hinge, and the guide "
                             f"{self.policy_guide.text!r} has none (add '+ hinge')")
        if not self.policy_guide.hinge:
            intuition_coef = 0.0
        self.base_coef = float(self.term.coef if intuition_coef is None else intuition_coef)
        self.intuition_coef = self.base_coef
        self.normalized_obs = bool(normalized_obs)
        self._raw_sources: list[Any] = []  # VecNormalize envs the prior reads raw obs from
        self._bound_bias: tuple[torch.Tensor, torch.Tensor] | None = None
        self._check_spaces(observation_space)
        # The trust's state_dict(), whatever its kind: IntuitionCallback copies it here after
        # every rollout, so that model.save() and PPO.load() carry it (as the module's extra
        # state) and a run continued after loading keeps its verdicts.
        self._trust_state: dict[str, Any] | None = None
        self._bound: tuple[torch.Tensor, torch.Tensor] | None = None
        self._loss_sum = torch.zeros(())
        self._loss_count = 0

    def _check_spaces(self, observation_space: spaces.Space) -> None:
        sample = torch.as_tensor(observation_space.sample()).unsqueeze(0)
        self.term.check_observations(sample)  # ObservationError (file:line) if shapes disagree

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(intuition=self.intuition_source, intuition_coef=self.base_coef,
                    guide=self.policy_guide.text, normalized_obs=self.normalized_obs)
        if self.env_kwargs:
            data.update(env_kwargs=self.env_kwargs)
        return data

    # -- the trust's evidence, saved with the model --------------------------------------
    def trust_state(self) -> dict[str, Any] | None:
        """The trust state kept by :meth:`keep_trust_state` (None before any rollout)."""
        return self._trust_state

    def keep_trust_state(self, state: dict[str, Any]) -> None:
        """Keep a copy of a trust's ``state_dict()`` (tensors and plain values, nested as it
        likes), saved with the model."""
        self._trust_state = _copied(state)

    def get_extra_state(self) -> dict[str, Any]:
        guide = None if self.guide is None else _copied(self.guide.state_dict())
        return {"trust": self._trust_state, "guide": guide}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self._trust_state = state.get("trust")
        if self.guide is not None and state.get("guide") is not None:
            self.guide.load_state_dict(state["guide"])  # e.g. the rows a gate dropped

    # -- the guide's logit bias, of RAW observations -------------------------------------
    @property
    def biased(self) -> bool:
        """The guide biases the logits (a logit prior)."""
        return self.policy_guide.biases

    def prior_bias(self, raw_obs: torch.Tensor | np.ndarray) -> torch.Tensor | None:
        """``Guide.logit_bias`` of RAW observations [B, n], on the policy's device (None
        without a bias)."""
        if not self.biased:
            return None
        bias = self.guide.logit_bias(torch.as_tensor(np.asarray(raw_obs)))
        return None if bias is None else bias.to(self.device)

    def read_raw_from(self, venv: Any) -> None:
        """Give the prior the raw observations of a ``VecNormalize`` env: an observation the
        policy is given is matched with the last one ``venv`` returned (normalising its raw
        one gives it exactly). The callback links the training env; link an evaluation env
        (``EvalCallback``'s, ``evaluate_policy``'s) the same way."""
        if venv is None:
            return
        if not any(v is venv for v in self._raw_sources):
            self._raw_sources.append(venv)
        if getattr(venv, "norm_obs", False):
            self.normalized_obs = True

    def bind_bias(self, obs: torch.Tensor, bias: torch.Tensor) -> None:
        """The bias of ``obs``'s raw observations: used by the next ``evaluate_actions(obs, ...)``."""
        self._bound_bias = (obs, bias)

    def _raw_of(self, obs: torch.Tensor) -> torch.Tensor:
        """The raw observations of the ones the policy is given."""
        given = None
        for venv in self._raw_sources:
            raw = venv.get_original_obs()
            if raw is None or np.shape(raw) != tuple(obs.shape):
                continue
            if given is None:
                given = obs.detach().cpu().numpy()
            if np.array_equal(venv.normalize_obs(raw), given):
                return torch.as_tensor(raw)
        if self.normalized_obs:
            raise RuntimeError(
                "IntuitionPolicy: the guide's prior reads raw observations, and these are "
                "VecNormalize's normalised ones that no linked VecNormalize returned last: call "
                "policy.read_raw_from(venv) with the VecNormalize env they come from")
        return obs

    def _bias_for(self, obs: torch.Tensor) -> torch.Tensor | None:
        if not self.biased:
            return None
        bound, self._bound_bias = self._bound_bias, None
        if bound is not None and bound[0] is obs:
            return bound[1]
        if self.training and torch.is_grad_enabled():
            raise RuntimeError(
                "IntuitionPolicy is training without the prior's bias of the rollout's raw "
                "observations: pass callback=shire_dsl.sb3.IntuitionCallback() to model.learn()")
        return self.prior_bias(self._raw_of(obs))

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor,
                                     bias: torch.Tensor | None = None) -> Distribution:
        """SB3's distribution of the actor's latent, its logits (Box: mean) plus ``bias``."""
        if bias is None:
            return super()._get_action_dist_from_latent(latent_pi)
        out = self.action_net(latent_pi) + bias
        if isinstance(self.action_dist, DiagGaussianDistribution):
            return self.action_dist.proba_distribution(out, self.log_std)
        if isinstance(self.action_dist, CategoricalDistribution):
            return self.action_dist.proba_distribution(action_logits=out)
        raise TypeError(f"a logit prior needs Discrete or Box actions (SB3 gave "
                        f"{type(self.action_dist).__name__})")

    def _latents(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.extract_features(obs)
        if self.share_features_extractor:
            return self.mlp_extractor(features)
        pi_features, vf_features = features
        return (self.mlp_extractor.forward_actor(pi_features),
                self.mlp_extractor.forward_critic(vf_features))

    def forward(self, obs: torch.Tensor, deterministic: bool = False):
        """SB3's ``forward`` (rollouts: actions, values, log-probabilities), the prior's bias
        of the raw observations in the logits."""
        if not self.biased:
            return super().forward(obs, deterministic)
        latent_pi, latent_vf = self._latents(obs)
        values = self.value_net(latent_vf)
        distribution = self._get_action_dist_from_latent(latent_pi, self._bias_for(obs))
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        return actions.reshape((-1, *self.action_space.shape)), values, log_prob

    def get_distribution(self, obs: torch.Tensor) -> Distribution:
        """SB3's ``get_distribution`` (``predict`` reads it), the prior's bias included."""
        if not self.biased:
            return super().get_distribution(obs)
        features = BaseModel.extract_features(self, obs, self.pi_features_extractor)
        latent_pi = self.mlp_extractor.forward_actor(features)
        return self._get_action_dist_from_latent(latent_pi, self._bias_for(obs))

    # -- the rows of one minibatch -------------------------------------------------------
    def bind_rows(self, obs: torch.Tensor, rows: torch.Tensor) -> None:
        """The intuition rows for ``obs``: used by the next ``evaluate_actions(obs, ...)``."""
        self._bound = (obs, rows)

    def _take_rows(self, obs: torch.Tensor) -> torch.Tensor | None:
        bound, self._bound = self._bound, None
        if bound is not None and bound[0] is obs:
            return bound[1]
        if self.training and torch.is_grad_enabled() and self.intuition_coef > 0:
            raise RuntimeError(
                "IntuitionPolicy is training without intuition rows: pass "
                "callback=shire_dsl.sb3.IntuitionCallback() to model.learn()")
        return None

    def pop_intuition_loss(self) -> float | None:
        """Mean intuition loss over the minibatches since the last call (None if none)."""
        if not self._loss_count:
            return None
        mean = float(self._loss_sum) / self._loss_count
        self._loss_sum, self._loss_count = torch.zeros(()), 0
        return mean

    # -- SB3's once-per-minibatch entry point --------------------------------------------
    def evaluate_actions(self, obs: torch.Tensor, actions: torch.Tensor):
        """SB3's ``evaluate_actions``; the log-probabilities also carry the intuition's
        gradient, and the logits the prior's bias."""
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._get_action_dist_from_latent(latent_pi, self._bias_for(obs))
        log_prob = distribution.log_prob(actions)
        values = self.value_net(latent_vf)
        entropy = distribution.entropy()
        rows = self._take_rows(obs)
        if rows is not None and self.intuition_coef > 0:
            term = self.term.loss(rows, distribution.distribution)
            self._loss_sum = self._loss_sum + term.detach().cpu()
            self._loss_count += 1
            log_prob = _AddGradient.apply(log_prob, term, self.intuition_coef)
        return values, log_prob, entropy

    # -- once per rollout ----------------------------------------------------------------
    def prepare_rows(self, raw_obs: torch.Tensor) -> torch.Tensor:
        """The intuition loss's rows for a rollout's raw observations, on the policy's device."""
        return self.term.prepare(raw_obs.to(self.device))

    @torch.no_grad()
    def rollout_distribution(self, obs: torch.Tensor, bias: torch.Tensor | None = None
                             ) -> torch.distributions.Distribution:
        """The (torch) action distribution on a rollout's observations, no gradient;
        ``bias``: the prior's bias of their raw observations (:meth:`prior_bias`)."""
        obs = obs.to(self.device)
        if not self.biased:
            return self.get_distribution(obs).distribution
        features = BaseModel.extract_features(self, obs, self.pi_features_extractor)
        latent_pi = self.mlp_extractor.forward_actor(features)
        return self._get_action_dist_from_latent(latent_pi, bias).distribution

    @torch.no_grad()
    def agreement(self, rows: torch.Tensor, dist: torch.distributions.Distribution) -> float:
        """Share of confident samples where the policy's top action is the intuition's."""
        return float(self.term.agreement(rows, dist))


def _copied(value: Any) -> Any:
    """A detached CPU copy of a (nested) state: the trust goes on changing its own."""
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().clone()
    if isinstance(value, dict):
        return {k: _copied(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_copied(v) for v in value)
    return value
