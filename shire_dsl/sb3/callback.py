"""``IntuitionCallback``: the once-per-rollout half of the intuition loss inside SB3.

At the start of training it makes sure the model collects into an
:class:`~shire_dsl.sb3.buffer.IntuitionRolloutBuffer` linked to the policy and to the
``VecNormalize`` wrapper (if any), and that ``model.policy_kwargs`` carries the intuition's
text. At the end of every rollout (after SB3 has computed the advantages, before it trains)
the intuition step our PPO takes too (:mod:`shire_dsl.guide.step`): λ(t) from the schedule,
the rows of the intuition loss from the rollout's raw observations, per-evidence-row trust
(or one's own hook), the agreement; then ``train/intuition_loss``, ``train/intuition_coef``,
``train/trust_mean`` and ``train/agreement`` through SB3's logger.

A policy whose guide has mechanisms beside the hinge (the logit prior): the callback starts
them before the first rollout (their env steps counted), and after every rollout gives the
buffer the bias of its raw observations (each minibatch's ``evaluate_actions`` adds it),
lets them observe the rollout and logs what they log (``train/prior_overruled``). Without
the hinge there is no pull and no trust.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from shire_dsl.guide.auxiliary import UNTIL_REWARD_WINDOW, CoefSchedule, parse_schedule
from shire_dsl.guide.mechanism import StartContext
from shire_dsl.guide.probe import probe_seed
from shire_dsl.guide.step import IntuitionStep, Rollout
from shire_dsl.sb3._adapter import RETURNS_API, TrustTerm, guide_output
from shire_dsl.sb3.buffer import IntuitionRolloutBuffer
from shire_dsl.sb3.policy import IntuitionPolicy

# (rows [N, K], actions [N, ...], advantages [N]) -> rows to train on; see IntuitionCallback.
TrustHook = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


class IntuitionCallback(BaseCallback):
    """Schedules, prepares and logs the intuition loss of an :class:`IntuitionPolicy`.

    :param schedule: ``constant``, ``linear:N`` or ``until_reward:R``; None takes the
        intuition file's. ``until_reward:R[:N]`` reads the mean return of the
        last N (default 10) finished episodes, as ``shire train`` does.
    :param trust: the trust (``shire_dsl.guide.trust``), updated once per rollout from its
        actions and advantages: None takes the intuition file's ``trust`` option (the
        compiler's default where it has none); a kind (``"off"``, ``"advantage"``,
        ``"gated"``, ``"critic"``, ``"returns"``: docs/trust.md) chooses; a callable ``(rows, actions,
        advantages) -> rows`` replaces it with one's own (rows, actions and advantages
        flattened in the buffer's sample order, on the policy's device). Subclasses may
        override :meth:`update_trust` instead. The trust's state is copied into the policy
        after every rollout (buffers; critic's heads as its extra state), so ``model.save()``
        keeps it and a new callback after ``PPO.load`` continues from it.
    :param agreement: log ``train/agreement`` (one forward pass over the rollout, shared
        with the trust).
    :param solved_reward: the task's solved return, for ``trust returns``'s competence test
        (None: the project's table, else the env spec's ``reward_threshold``).
    """

    def __init__(self, schedule: str | None = None, trust: str | TrustHook | None = None,
                 agreement: bool = True, verbose: int = 0, solved_reward: float | None = None):
        super().__init__(verbose)
        self.solved_reward = solved_reward
        self.schedule_text = schedule
        self.trust_hook: TrustHook | None = trust if callable(trust) else None
        self.trust_kind: str | None = None if callable(trust) else trust
        self.trust: TrustTerm | None = None
        self.log_agreement = agreement
        self.schedule: CoefSchedule | None = None
        self.intuition_step: IntuitionStep | None = None

    # -- setup ---------------------------------------------------------------------------
    def _init_callback(self) -> None:
        policy = self.model.policy
        if not isinstance(policy, IntuitionPolicy):
            raise TypeError(
                f"IntuitionCallback needs an IntuitionPolicy; the model's policy is "
                f"{type(policy).__name__} (use policy=IntuitionPolicy or 'IntuitionPolicy')")
        venv = self.model.get_vec_normalize_env()
        policy.read_raw_from(venv)  # the prior's raw observations
        # model.save() writes the model's policy_kwargs: make them hold the text, not a path
        # (and that the policy is given normalised observations, for a prior after loading).
        if isinstance(self.model.policy_kwargs, dict):
            self.model.policy_kwargs["intuition"] = policy.intuition_source
            if policy.normalized_obs:
                self.model.policy_kwargs["normalized_obs"] = True
        if not policy.policy_guide.hinge and (self.trust_hook is not None
                                             or self.trust_kind not in (None, "off")):
            raise ValueError(f"trust weighs the hinge's pull, and the policy's guide "
                             f"{policy.policy_guide.text!r} has none")
        buffer = self.model.rollout_buffer
        if not isinstance(buffer, IntuitionRolloutBuffer):
            buffer = IntuitionRolloutBuffer(
                buffer.buffer_size, buffer.observation_space, buffer.action_space,
                device=buffer.device, gae_lambda=buffer.gae_lambda, gamma=buffer.gamma,
                n_envs=buffer.n_envs)
            self.model.rollout_buffer = buffer
            self.model.rollout_buffer_class = IntuitionRolloutBuffer
        buffer.link(policy, venv)
        if self.schedule_text is not None:
            kind, value, window = parse_schedule(self.schedule_text)
        else:
            kind, value, window = policy.term.schedule
        self.schedule = CoefSchedule(policy.base_coef, kind, value,
                                     window=window or UNTIL_REWARD_WINDOW)
        kept = self.model.ep_info_buffer.maxlen if self.model.ep_info_buffer is not None else None
        if kind == "until_reward" and kept is not None and kept < self.schedule.window:
            raise ValueError(f"until_reward over {self.schedule.window} episodes needs the "
                             f"model's stats_window_size >= {self.schedule.window} (it is {kept})")
        if self.trust_hook is None and self.trust is None and policy.policy_guide.hinge:
            self.trust = policy.term.new_trust(self.trust_kind)
            saved = policy.trust_state()  # a loaded model's: continue from its evidence
            if self.trust is not None and saved is not None:
                self.trust.load_state_dict(saved)
        custom = (type(self).update_trust is not IntuitionCallback.update_trust
                  and policy.policy_guide.hinge)
        trusted = self.trust_hook is not None or self.trust is not None or custom
        self.intuition_step = IntuitionStep(_PolicyIntuition(policy), self.schedule,
                                            _CallbackTrust(self) if trusted else None,
                                            self.log_agreement)

    def _on_training_start(self) -> None:
        """``trust returns`` measures the intuition as a policy before the first rollout, on
        ``gymnasium.make`` of the intuition's env seeded apart from the model's; its env
        steps are added to ``num_timesteps`` (so they count, in the logs and the budget)."""
        assert self.intuition_step is not None
        seed = self.model.seed if self.model.seed is not None else 0
        budget = int(self.locals.get("total_timesteps", self.model._total_timesteps))
        policy = self.model.policy
        solved = self.solved_reward
        if solved is None:
            from shire_dsl.ppo.config import solved_reward_of

            solved = solved_reward_of(policy.intuition.env_id)
        env_kwargs = getattr(policy, "env_kwargs", None)
        steps = self.intuition_step.measure(probe_seed(seed), budget, env_kwargs, solved)
        if policy.guide is not None:  # e.g. a prior's row gate: its probe's steps count too
            steps += policy.guide.start(StartContext(
                seed, budget, policy.intuition.env_id, dict(env_kwargs or {}),
                float(self.model.gamma), solved))
        self.model.num_timesteps += steps
        if steps and self.verbose:
            print(f"IntuitionCallback: measured the intuition in {steps} env steps (counted)")
        if steps and self.model.num_timesteps >= self.model._total_timesteps:
            warnings.warn(f"IntuitionCallback: measuring the intuition took {steps} env steps, "
                          f"which count in learn()'s total_timesteps; none are left for a "
                          f"rollout (learn more steps, or trust='off' for no probe)", stacklevel=2)

    def _on_step(self) -> bool:
        return True

    # -- once per rollout ----------------------------------------------------------------
    def update_trust(self, rows: torch.Tensor, raw_obs: torch.Tensor, actions: torch.Tensor,
                     advantages: torch.Tensor, dist: torch.distributions.Distribution | None
                     ) -> torch.Tensor:
        """The once-per-rollout trust step: the rollout's rows in, the rows to train on out."""
        if self.trust_hook is not None:
            return self.trust_hook(rows, actions, advantages)
        if self.trust is not None and dist is not None:
            return self.trust.step(rows, raw_obs.to(rows.device), actions, advantages, dist)
        return rows

    def _recent_return(self) -> float | None:
        """until_reward's mean: the same window of finished episodes as ``shire train``'s."""
        assert self.schedule is not None
        return self.schedule.recent_mean(e["r"] for e in self.model.ep_info_buffer or ())

    def _on_rollout_end(self) -> None:
        policy: IntuitionPolicy = self.model.policy
        buffer: IntuitionRolloutBuffer = self.model.rollout_buffer
        assert self.intuition_step is not None
        last_loss = policy.pop_intuition_loss()  # the previous train()'s minibatches
        if last_loss is not None:
            self.logger.record("train/intuition_loss", last_loss)
        device = policy.device
        actions = torch.as_tensor(buffer.swap_and_flatten(buffer.actions), device=device)
        if isinstance(self.model.action_space, spaces.Discrete):
            actions = actions.reshape(-1).long()
        advantages = torch.as_tensor(
            buffer.swap_and_flatten(buffer.advantages), device=device).reshape(-1)
        raw = buffer.raw_obs()
        # the prior's bias of the raw observations, for every minibatch's evaluate_actions
        bias = buffer.prior_bias = policy.prior_bias(raw)
        # The rollout policy's output (before this rollout's update): trust and agreement.
        dist: list[torch.distributions.Distribution] = []

        def output() -> torch.distributions.Distribution:
            if not dist:
                dist.append(policy.rollout_distribution(buffer.obs(), bias))
            return dist[0]

        rollout = Rollout(raw.to(device), actions, advantages, output)
        out = self.intuition_step(rollout, self.num_timesteps, self._recent_return)
        if policy.guide is not None:
            policy.guide.observe(raw, guide_output(output()).detach().cpu(), None)
            for key, value in policy.guide.log().items():
                if value is not None:
                    self.logger.record(f"train/{key}", value)
        policy.intuition_coef = out.coef
        buffer.intuition_rows = out.rows if out.coef > 0 else None
        if self.trust is not None:
            policy.keep_trust_state(self.trust.state_dict())  # saved with the model
        for key, value in out.log().items():
            if value is not None:
                self.logger.record(f"train/{key}", value)


class _PolicyIntuition:
    """The policy's intuition as the intuition step reads it (rows on the policy's device)."""

    def __init__(self, policy: IntuitionPolicy):
        self.policy = policy

    def prepare(self, raw_obs: torch.Tensor) -> torch.Tensor:
        return self.policy.prepare_rows(raw_obs)

    def agreement(self, rows: torch.Tensor, dist: torch.distributions.Distribution) -> float:
        return self.policy.agreement(rows, dist)


class _CallbackTrust:
    """The callback's :meth:`IntuitionCallback.update_trust` in the trust's place of the
    intuition step (so that a hook, a subclass or a replaced method is what runs)."""

    def __init__(self, callback: IntuitionCallback):
        self.callback = callback

    def step(self, rows: torch.Tensor, raw_obs: torch.Tensor, actions: torch.Tensor,
             advantages: torch.Tensor, dist: torch.distributions.Distribution) -> torch.Tensor:
        return self.callback.update_trust(rows, raw_obs, actions, advantages, dist)

    def mean(self) -> float | None:
        trust = self.callback.trust
        return None if trust is None else trust.mean()

    def __getattr__(self, name: str) -> Any:
        trust = self.__dict__["callback"].trust
        if name in RETURNS_API and trust is not None:
            return getattr(trust, name)
        raise AttributeError(name)
