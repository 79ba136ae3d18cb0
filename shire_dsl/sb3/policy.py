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
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from shire_dsl import registry
from shire_dsl.guide import compile_source
from shire_dsl.sb3._adapter import intuition_term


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
    Every other argument is ``ActorCriticPolicy``'s.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule,
                 *args: Any, intuition: str, intuition_coef: float | None = None,
                 env_kwargs: dict[str, Any] | None = None, **kwargs: Any):
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)
        self.intuition_source, file = read_intuition(intuition)
        self.env_kwargs = dict(env_kwargs or {})
        self.intuition = compile_source(self.intuition_source, file, self.env_kwargs)
        self.term = intuition_term(self.intuition)
        self.base_coef = float(self.term.coef if intuition_coef is None else intuition_coef)
        self.intuition_coef = self.base_coef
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
        data.update(intuition=self.intuition_source, intuition_coef=self.base_coef)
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
        return {"trust": self._trust_state}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self._trust_state = state.get("trust")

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
        """SB3's ``evaluate_actions``; the log-probabilities also carry the intuition's gradient."""
        features = self.extract_features(obs)
        if self.share_features_extractor:
            latent_pi, latent_vf = self.mlp_extractor(features)
        else:
            pi_features, vf_features = features
            latent_pi = self.mlp_extractor.forward_actor(pi_features)
            latent_vf = self.mlp_extractor.forward_critic(vf_features)
        distribution = self._get_action_dist_from_latent(latent_pi)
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
    def rollout_distribution(self, obs: torch.Tensor) -> torch.distributions.Distribution:
        """The (torch) action distribution on a rollout's observations, no gradient."""
        return self.get_distribution(obs.to(self.device)).distribution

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
