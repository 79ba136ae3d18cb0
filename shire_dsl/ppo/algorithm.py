"""PPO with one hook for an auxiliary (intuition) loss, readable top to bottom.

One iteration (:meth:`PPO.iterate`) = collect a rollout (``num_envs x num_steps``
transitions into preallocated arrays) -> values and log-probabilities for the whole buffer
in one batched pass -> GAE with time-limit bootstrapping -> the intuition's once-per-rollout
step (:mod:`shire_dsl.guide.step`: λ, rows, trust, agreement) -> ``n_epochs`` of shuffled
minibatch updates of the clipped surrogate, where the intuition loss enters on the current
policy's distribution (the loss and its gradient: :mod:`shire_dsl.ppo.losses`). Nothing
here reads or writes a file: the run around it (config, checkpoints, metrics, the solve
protocol) is :mod:`shire_dsl.ppo.run`.

Choices that differ between PPO implementations, and which we take:
- Learning-rate and clip-range annealing are linear, full value at the first update.
- Target-KL early stop is checked per minibatch before its step, at 1.5x (SB3's rule).
- Time-limit truncation bootstraps: ``r_t += gamma * V(final_obs)`` (SB3's rule), and the
  episode is cut for GAE; termination does not bootstrap.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import torch

from shire_dsl.guide.mechanism import Guide
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from shire_dsl.guide.step import IntuitionStep, Rollout
from shire_dsl.ppo.config import PPOConfig
from shire_dsl.ppo.envs import make_vec_env, space_info
from shire_dsl.ppo.gae import gae
from shire_dsl.ppo.losses import Minibatch, MinibatchLoss, minibatches
from shire_dsl.ppo.normalize import ObsNormalizer, RewardNormalizer
from shire_dsl.ppo.optim import FlatAdam, clip_grad_norm_
from shire_dsl.ppo.policy import ActorCritic

RETURN_WINDOW = 100  # "the mean return of the last 100 training episodes"


class PPO:
    """One run's learning state: envs, policy, optimiser, normalisers, rollout storage.

    ``guide``: the run's guidance (:class:`~shire_dsl.guide.mechanism.Guide`; an
    :class:`~shire_dsl.guide.step.IntuitionStep` alone is the hinge pull; None: plain PPO).
    """

    def __init__(self, config: PPOConfig, guide: Guide | IntuitionStep | None = None) -> None:
        torch.set_num_threads(1)  # tiny networks: threads cost more than they give
        self.config = c = config
        if isinstance(guide, IntuitionStep):
            from shire_dsl.guide.mechanisms import HingePull

            guide = Guide([HingePull(guide.aux, {}, guide)])
        self.guide = guide
        self.intuition = intuition = guide.loss_step if guide is not None else None
        self.envs = make_vec_env(c.env_id, c.num_envs, c.vector_env, c.env_kwargs)
        self.space = space = space_info(self.envs.single_observation_space,
                                        self.envs.single_action_space)
        if space.discrete_obs and c.normalize_obs:
            self.envs.close()
            raise ValueError(f"normalize_obs: {c.env_id} has Discrete observations (one-hot "
                             "encoded); set normalize_obs = false")
        torch.manual_seed(c.seed)
        self.rng = np.random.default_rng(c.seed)
        self.policy = ActorCritic(space, c.hidden_sizes, c.log_std_init)
        if guide is not None and guide.biases:
            self.policy.prior = guide.logit_bias
        self.flat_param, self.flat_grad = self.policy.flatten_parameters()
        # the minibatch loss and its gradient (closed form where the networks allow)
        self.loss = MinibatchLoss(c, self.policy, self.flat_grad, space.discrete_actions,
                                  intuition.aux if intuition is not None else None)
        self.optimizer = FlatAdam(self.flat_param, self.flat_grad, c.learning_rate, eps=c.adam_eps)
        self.obs_norm = ObsNormalizer(space.obs_shape, c.normalize_obs, c.obs_clip)
        self.reward_norm = RewardNormalizer(c.num_envs, c.gamma, c.normalize_reward, c.reward_clip)
        # Preallocated rollout storage, [num_steps, num_envs, ...]. The raw observations are
        # kept for the intuition; the normalised ones feed the networks (the same array when
        # normalisation is off).
        T, N = c.num_steps, c.num_envs
        self.raw_obs = np.zeros((T, N, *space.obs_shape),
                                np.int64 if space.discrete_obs else np.float32)
        self.obs = np.zeros_like(self.raw_obs) if c.normalize_obs else self.raw_obs
        self.actions = np.zeros((T, N, *space.act_shape),
                                np.int64 if space.discrete_actions else np.float32)
        self.rewards = np.zeros((T, N), np.float32)
        self.dones = np.zeros((T, N), np.float32)
        # which steps the student chose (a guide that takes over chooses the others)
        self.student = np.ones((T, N), bool)
        self.global_step = self.update_idx = self.episode_count = 0
        window = intuition.schedule.window if intuition is not None else 0  # until_reward's
        self.ep_returns: deque[float] = deque(maxlen=max(RETURN_WINDOW, c.solve_window, window))
        self.ep_lengths: deque[int] = deque(maxlen=RETURN_WINDOW)
        self.reset_envs()

    def reset_envs(self) -> None:
        """Start fresh episodes; a resumed run's are seeded apart by its update count."""
        self.next_obs = self.envs.reset(seed=self.config.seed + 100_003 * self.update_idx)[0].copy()
        self.ep_ret = np.zeros(self.config.num_envs, np.float64)
        self.ep_len = np.zeros(self.config.num_envs, np.int64)
        self.ep_start = np.ones(self.config.num_envs, bool)  # the next step starts an episode
        self.ep_guided = np.zeros(self.config.num_envs, bool)  # a guide acted in it

    def return_mean(self, window: int = RETURN_WINDOW) -> float | None:
        """Mean return of the last ``window`` finished training episodes (None: none yet)."""
        return float(np.mean(list(self.ep_returns)[-window:])) if self.ep_returns else None

    def state_dict(self) -> dict:
        """What the algorithm needs to continue where it stopped: counters, networks,
        optimiser, normalisers, RNGs, the recent episodes, and the intuition step's state
        (SB3's ``_get_torch_save_params``). The envs are not saved: a resumed run starts
        fresh episodes (``reset_envs``)."""
        step = self.intuition.state_dict() if self.intuition is not None else {}
        guide = {"guide": self.guide.state_dict()} if self.guide is not None else {}
        return {**guide,
            "update": self.update_idx,
            "global_step": self.global_step,
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "obs_norm": self.obs_norm.state_dict(),
            "reward_norm": self.reward_norm.state_dict(),
            "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
            "episodes": {"count": self.episode_count, "returns": list(self.ep_returns),
                         "lengths": list(self.ep_lengths)},
            "schedule_latched_off": step.get("schedule_latched_off", False),
            "trust": step.get("trust"),
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue from ``state`` (:meth:`state_dict`'s)."""
        self.update_idx = int(state["update"])
        self.global_step = int(state["global_step"])
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self.reward_norm.load_state_dict(state["reward_norm"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
        self.episode_count = int(state["episodes"]["count"])
        self.ep_returns.clear()
        self.ep_returns.extend(float(x) for x in state["episodes"]["returns"])
        self.ep_lengths.clear()
        self.ep_lengths.extend(int(x) for x in state["episodes"]["lengths"])
        if self.intuition is not None:
            self.intuition.load_state_dict({"schedule_latched_off": state["schedule_latched_off"],
                                            "trust": state["trust"]})
        if self.guide is not None and "guide" in state:
            self.guide.load_state_dict(state["guide"])

    # -- 1. rollout ----------------------------------------------------------------------
    def collect_rollout(self) -> list[tuple[int, int, np.ndarray]]:
        """Step the envs ``num_steps`` times with the current policy. Returns the
        time-limit truncations as ``(t, env, final_obs)`` for bootstrapping."""
        c, space, rng, guide = self.config, self.space, self.rng, self.guide
        actor = self.policy.numpy_actor()
        clip_actions = not space.discrete_actions
        takes_over = guide is not None and guide.takes_over
        shapes = guide is not None and guide.shapes
        truncations: list[tuple[int, int, np.ndarray]] = []
        obs = self.next_obs
        for t in range(c.num_steps):
            self.raw_obs[t] = obs
            x = self.raw_obs[t]
            if c.normalize_obs:
                x = self.obs[t] = self.obs_norm(x, update=True)
            action = self.actions[t] = actor.sample(x, rng, self.raw_obs[t])
            if takes_over:  # who acts: the guide's steps are counted, not learnt from
                taken = guide.take_over(self.raw_obs[t], self.ep_start)
                self.student[t] = True
                if taken is not None:
                    mask, chosen = taken
                    action[mask] = chosen[mask]
                    self.actions[t] = action
                    self.student[t] = ~mask
                    self.ep_guided |= mask
            obs, reward, term, trunc, info = self.envs.step(
                np.clip(action, space.act_low, space.act_high) if clip_actions else action)
            done = term | trunc
            self.ep_ret += reward
            self.ep_len += 1
            if shapes:  # shaping reads the next state: the final one where an episode ended
                nxt = obs
                if done.any():
                    nxt = obs.copy()
                    for i in np.flatnonzero(done):
                        nxt[i] = info["final_obs"][i]
                reward = guide.reward(reward, nxt, done, term, self.global_step)
            self.rewards[t] = self.reward_norm(reward, done)
            self.dones[t] = done
            self.ep_start = done
            if not done.any():  # most steps end no episode: skip the masks (µs a step)
                continue
            for i in np.flatnonzero(done):
                if not self.ep_guided[i]:  # the training return is the student's own
                    self.ep_returns.append(float(self.ep_ret[i]))
                    self.ep_lengths.append(int(self.ep_len[i]))
                self.episode_count += 1
                if trunc[i] and not term[i]:
                    truncations.append((t, int(i), np.asarray(info["final_obs"][i])))
            self.ep_ret[done] = 0.0
            self.ep_len[done] = 0
            self.ep_guided[done] = False
        self.next_obs = obs.copy()  # the env may reuse its buffer
        self.global_step += c.rollout_size
        return truncations

    # -- 2. values, log-probs, advantages ------------------------------------------------
    def _normalized(self, raw: np.ndarray) -> torch.Tensor:
        x = (self.obs_norm(raw.astype(np.float32), update=False) if self.config.normalize_obs
             else raw.astype(self.raw_obs.dtype, copy=False))
        return torch.from_numpy(np.ascontiguousarray(x))

    @torch.no_grad()
    def compute_advantages(self, truncations) -> dict[str, torch.Tensor]:
        """The rollout as one batch [B = T * N]: obs, actions, the rollout policy's output
        and log-probabilities, GAE advantages, returns and values."""
        c, space = self.config, self.space
        T, N, B = c.num_steps, c.num_envs, c.rollout_size
        b_obs = torch.from_numpy(np.ascontiguousarray(self.obs.reshape(B, *space.obs_shape)))
        b_act = torch.from_numpy(self.actions.reshape(B, *space.act_shape))
        b_raw = torch.from_numpy(self.raw_obs.reshape(B, *space.obs_shape))
        bias = self.policy.prior_bias(b_raw)  # once per rollout: fixed per observation
        out = self.policy.actor_out(b_obs, bias)
        values = self.policy.value(b_obs).numpy().reshape(T, N)
        rewards = self.rewards
        gamma = c.gamma * (self.guide.discount(self.global_step) if self.guide is not None else 1.0)
        if truncations:
            final = self.policy.value(self._normalized(np.stack([o for _, _, o in truncations])))
            for (t, i, _), v in zip(truncations, final.numpy(), strict=True):
                rewards[t, i] += gamma * v
        next_value = self.policy.value(self._normalized(self.next_obs)).numpy()
        adv = gae(rewards, values, self.dones, next_value, gamma, c.gae_lambda)  # float32
        batch = {
            "obs": b_obs, "actions": b_act, "raw_obs": b_raw,
            "actor_out": out,  # the rollout policy's output (trust and agreement read it)
            "logprobs": self.policy.log_prob_entropy(out, b_act)[0],
            "advantages": torch.from_numpy(adv.reshape(B)),
            "returns": torch.from_numpy((adv + values).reshape(B)),
            "values": torch.from_numpy(values.reshape(B)),
        }
        if bias is not None:
            batch["bias"] = bias
        student = None
        if self.guide is not None and self.guide.takes_over:
            student = torch.from_numpy(self.student.reshape(B).copy())
        if self.guide is not None:
            self.guide.observe(b_raw, out, student)
        if student is not None and not bool(student.all()):
            # the guide's own steps leave the batch: no surrogate, no value loss on them
            keep = torch.from_numpy(np.flatnonzero(student.numpy()))
            batch = {k: v.index_select(0, keep) for k, v in batch.items()}
        return batch

    # -- 3. the intuition's step ---------------------------------------------------------
    def policy_output(self, out: torch.Tensor) -> CategoricalOutput | GaussianOutput:
        """The policy's output as the intuition reads it, from ``actor_out``."""
        if self.space.discrete_actions:
            return CategoricalOutput.from_logits(out)
        return GaussianOutput(out, self.policy.log_std.exp())

    def intuition_step(self, batch: dict[str, torch.Tensor]):
        """λ, the rows to train on, agreement and trust of this rollout (see guide.step)."""
        rollout = Rollout(batch["raw_obs"], batch["actions"], batch["advantages"],
                          lambda: self.policy_output(batch["actor_out"]))
        return self.intuition(rollout, self.global_step,
                              lambda: self.intuition.schedule.recent_mean(self.ep_returns))

    # -- 4. update -----------------------------------------------------------------------
    def update(self, batch: dict[str, torch.Tensor], rows: torch.Tensor | None = None,
               coef: float = 0.0) -> dict[str, float]:
        """``n_epochs`` of minibatch steps; ``coef`` times the intuition loss on ``rows``."""
        c = self.config
        frac = 1.0 - self.update_idx / c.num_updates  # update_idx: updates done before this
        lr = self.optimizer.lr = c.learning_rate * frac if c.anneal_lr else c.learning_rate
        clip = c.clip_coef * frac if c.anneal_clip else c.clip_coef
        ent_coef = c.ent_coef
        if c.ent_decay_steps is not None:  # linear to 0 over ent_decay_steps env steps
            ent_coef *= max(0.0, 1.0 - self.global_step / c.ent_decay_steps)
        use_aux = rows is not None and coef > 0.0
        # loss = policy + vf·value − ent·entropy (+ λ·intuition) = terms @ coefs: one op for the
        # whole sum (each autograd node costs µs here), on the stack the metrics log anyway.
        coefs = torch.tensor([1.0, c.vf_coef, -ent_coef if ent_coef > 0.0 else 0.0]
                             + ([coef] if use_aux else []))
        losses: list = []  # per minibatch: [policy, value, entropy(, intuition)], for loss.terms
        logratios: list[torch.Tensor] = []
        # the intuition's rows with what no minibatch changes computed (once per update)
        rows = self.loss.prepare_rows(rows, coefs, clip, ent_coef > 0.0) if use_aux else None
        for mb in minibatches(batch, rows, c, self.rng):
            step = self._minibatch_step(mb, clip, coefs, ent_coef > 0.0)
            if step is None:  # target KL reached: stop this update
                break
            losses.append(step[0])
            logratios.append(step[1])
        return self._update_metrics(batch, losses, logratios, clip, lr)

    def _minibatch_step(self, mb: Minibatch, clip: float, coefs: torch.Tensor,
                        entropy_grad: bool) -> tuple[torch.Tensor, torch.Tensor] | None:
        """One gradient step; its loss terms and log-ratios (None: stopped at target KL)."""
        step = self.loss.gradient(mb, clip, coefs, entropy_grad)  # into self.flat_grad
        if step is None:
            return None
        clip_grad_norm_(self.flat_grad, self.config.max_grad_norm)
        self.optimizer.step()
        return step

    def _update_metrics(self, batch: dict[str, torch.Tensor], losses: list,
                        logratios: list[torch.Tensor], clip: float, lr: float) -> dict[str, float]:
        row: dict[str, float] = {}
        if losses:
            # one contiguous row per term: the same sums with or without the intuition term
            pg, vl, en, *al = self.loss.terms(losses).mean(1).tolist()
            lr_all = torch.cat(logratios)
            ratio_all = lr_all.exp()
            row.update(policy_loss=pg, value_loss=vl, entropy=en,
                       intuition_loss=al[0] if al else math.nan,
                       approx_kl=float(((ratio_all - 1.0) - lr_all).mean()),
                       clip_frac=float(((ratio_all - 1.0).abs() > clip).float().mean()))
        y, v = batch["returns"].numpy(), batch["values"].numpy()
        var_y = float(np.var(y))
        row["explained_var"] = math.nan if var_y == 0 else 1.0 - float(np.var(y - v)) / var_y
        row["learning_rate"] = lr
        return row

    # -- the iteration -------------------------------------------------------------------
    def iterate(self) -> dict[str, float | None]:
        """One iteration: rollout, advantages, the intuition's step, update; its metrics."""
        batch = self.compute_advantages(self.collect_rollout())
        pull = self.intuition_step(batch) if self.intuition is not None else None
        row: dict[str, float | None] = dict(self.update(
            batch, None if pull is None else pull.rows, 0.0 if pull is None else pull.coef))
        self.update_idx += 1
        if pull is not None:
            row.update(pull.log())
        if self.guide is not None:
            row.update(self.guide.log())
        row.update(update=self.update_idx, steps=self.global_step, episodes=self.episode_count,
                   ep_return_mean=self.return_mean(),
                   ep_length_mean=float(np.mean(self.ep_lengths)) if self.ep_lengths else None)
        return row
