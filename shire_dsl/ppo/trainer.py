"""PPO with one hook for an auxiliary (intuition) loss, readable top to bottom.

One iteration = collect a rollout (``num_envs x num_steps`` transitions into preallocated
arrays) -> values, log-probabilities and the auxiliary loss's per-sample table for the
whole buffer in one batched pass each -> GAE with time-limit bootstrapping -> ``n_epochs``
of shuffled minibatch updates of the clipped surrogate, where the auxiliary loss enters
on the current policy's distribution -> log a metrics row -> solved-state check ->
checkpoint.

Choices that differ between PPO implementations, and which we take:
- Value loss is ``mse(V, R)`` times ``vf_coef`` (Stable-Baselines3's scale, so the same
  ``vf_coef`` means the same thing there and here); optional value clipping is CleanRL's
  ``max(unclipped, clipped)``.
- Learning-rate and clip-range annealing are linear, full value at the first update.
- Target-KL early stop is checked per minibatch before its step, at 1.5x (SB3's rule).
- Time-limit truncation bootstraps: ``r_t += gamma * V(final_obs)`` (SB3's rule), and the
  episode is cut for GAE; termination does not bootstrap.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shire_dsl.guide.aux import (
    UNTIL_REWARD_WINDOW,
    AuxiliaryLoss,
    CoefSchedule,
    format_schedule,
    parse_schedule,
)
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from shire_dsl.io import runlog
from shire_dsl.ppo.config import PPOConfig, config_to_toml
from shire_dsl.ppo.envs import make_vec_env, space_info
from shire_dsl.ppo.evaluate import FINAL_EVAL, eval_seed, evaluate
from shire_dsl.ppo.normalize import ObsNormalizer, RewardNormalizer
from shire_dsl.ppo.optim import FlatAdam, clip_grad_norm_
from shire_dsl.ppo.policy import ActorCritic

CHECKPOINT_FORMAT = 1
RETURN_WINDOW = 100  # "the mean return of the last 100 training episodes"


def resolve_intuition(config: PPOConfig, aux: AuxiliaryLoss | None) -> tuple[PPOConfig, CoefSchedule | None]:
    """Fill ``intuition_coef``/``intuition_schedule`` from the aux object where the config
    leaves them unset, and build λ(t). The returned config is the one saved with the run."""
    if aux is None:
        if config.intuition is not None:
            raise ValueError(
                "config.intuition is set but no auxiliary loss was given: load the "
                "intuition (shire_dsl.load) and pass it as aux"
            )
        return config, None
    for method in ("prepare", "loss", "agreement"):
        if not callable(getattr(aux, method, None)):
            raise TypeError(f"auxiliary loss {aux!r} has no method {method}()")
    coef = config.intuition_coef
    if coef is None:
        coef = float(getattr(aux, "coef", 1.0))
    schedule = config.intuition_schedule
    if schedule is None:
        kind = getattr(aux, "schedule", "constant") or "constant"
        schedule = format_schedule(kind, getattr(aux, "schedule_value", None),
                                   getattr(aux, "schedule_window", None))
    kind, value, window = parse_schedule(schedule)
    config = config.model_copy(update={"intuition_coef": coef, "intuition_schedule": schedule})
    return config, CoefSchedule(coef, kind, value, window=window or UNTIL_REWARD_WINDOW)


@dataclass
class TrainOutput:
    """What :func:`train` returns: the result (as in result.json), the metrics rows, and
    the trained policy with its observation normaliser."""

    result: dict[str, Any]
    metrics: list[dict[str, Any]]
    policy: ActorCritic
    obs_norm: ObsNormalizer
    config: PPOConfig
    run_dir: Path | None = None


@dataclass
class _SolveState:
    solved: bool = False
    steps: int | None = None
    seconds: float | None = None
    eval: dict | None = None
    checks: int = 0
    episodes_at_last_check: int = -1
    stopped: bool = False
    history: list = field(default_factory=list)


class PPO:
    """The state of one training run; :meth:`run` trains it to the end."""

    def __init__(
        self,
        config: PPOConfig,
        aux: AuxiliaryLoss | None = None,
        run_dir: str | Path | None = None,
        resume: bool = False,
        progress: bool = False,
        stream=None,
    ) -> None:
        torch.set_num_threads(1)  # tiny networks: threads cost more than they give
        config, self.schedule = resolve_intuition(config, aux)
        # Per-evidence-row trust: this run's own state (the intuition itself is stateless).
        self.trust = None
        if aux is not None:
            new_trust = getattr(aux, "new_trust", None)  # optional: see AuxiliaryLoss
            if new_trust is None and config.intuition_trust == "advantage":
                raise ValueError(f"intuition_trust: the auxiliary loss {aux!r} has no new_trust()")
            if new_trust is not None:
                self.trust = new_trust(config.intuition_trust, config.intuition_trust_prior,
                                       config.intuition_trust_rate, config.intuition_trust_memory)
            t = self.trust.settings if self.trust is not None else None
            config = config.model_copy(update={  # the config saved with the run says what ran
                "intuition_trust": "advantage" if t else "off",
                "intuition_trust_prior": t.prior if t else None,
                "intuition_trust_rate": t.rate if t else None,
                "intuition_trust_memory": t.memory if t else None})
        self.config = c = config
        self.aux = aux
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.progress = runlog.Progress(c.steps_run, progress, stream)

        self.envs = make_vec_env(c.env_id, c.num_envs, c.vector_env, c.env_kwargs)
        self.space = space = space_info(
            self.envs.single_observation_space, self.envs.single_action_space
        )
        if space.discrete_obs and c.normalize_obs:
            self.envs.close()
            raise ValueError(
                f"normalize_obs: {c.env_id} has Discrete observations (one-hot encoded); "
                "set normalize_obs = false"
            )

        torch.manual_seed(c.seed)
        self.rng = np.random.default_rng(c.seed)
        self.policy = ActorCritic(space, c.hidden_sizes, c.log_std_init)
        self.flat_param, self.flat_grad = self.policy.flatten_parameters()
        self.optimizer = FlatAdam(self.flat_param, self.flat_grad, c.learning_rate,
                                  eps=c.adam_eps)
        self.obs_norm = ObsNormalizer(space.obs_shape, c.normalize_obs, c.obs_clip)
        self.reward_norm = RewardNormalizer(c.num_envs, c.gamma, c.normalize_reward, c.reward_clip)

        # Preallocated rollout storage, [num_steps, num_envs, ...]. The raw observations
        # are kept for the auxiliary loss; the normalised ones feed the networks (the same
        # array when normalisation is off).
        T, N = c.num_steps, c.num_envs
        obs_dtype = np.int64 if space.discrete_obs else np.float32
        act_dtype = np.int64 if space.discrete_actions else np.float32
        self.raw_obs = np.zeros((T, N, *space.obs_shape), obs_dtype)
        self.obs = np.zeros_like(self.raw_obs) if c.normalize_obs else self.raw_obs
        self.actions = np.zeros((T, N, *space.act_shape), act_dtype)
        self.rewards = np.zeros((T, N), np.float32)
        self.dones = np.zeros((T, N), np.float32)

        self.global_step = 0
        self.update_idx = 0
        self.wall_offset = 0.0
        self.episode_count = 0
        window = self.schedule.window if self.schedule is not None else 0
        self.ep_returns: deque[float] = deque(maxlen=max(RETURN_WINDOW, c.solve_window, window))
        self.ep_lengths: deque[int] = deque(maxlen=RETURN_WINDOW)
        self.solve = _SolveState()
        self.metrics: list[dict[str, Any]] = []

        try:
            self._open_run_dir(resume)
        except BaseException:
            self.envs.close()
            raise
        # Resumed runs start fresh episodes (env state is not checkpointed), seeded apart.
        reset_seed = c.seed + 100_003 * self.update_idx
        self.next_obs, _ = self.envs.reset(seed=reset_seed)
        self.next_obs = self.next_obs.copy()
        self.ep_ret = np.zeros(N, np.float64)
        self.ep_len = np.zeros(N, np.int64)

    # -- run directory -----------------------------------------------------------------
    def _open_run_dir(self, resume: bool) -> None:
        self.writer = self.tb = self.trust_writer = None
        if self.run_dir is None:
            if resume:
                raise ValueError("resume needs a run directory")
            return
        d = self.run_dir
        if resume:
            ckpt_path = d / runlog.CHECKPOINT_FILE
            if ckpt_path.exists():
                self._restore(runlog.load_checkpoint(ckpt_path))
            self.writer = runlog.MetricsWriter(d / runlog.METRICS_FILE, self.update_idx)
            if self.trust is not None:
                self.trust_writer = runlog.MetricsWriter(
                    d / runlog.TRUST_FILE, self.update_idx, self._trust_columns())
            if self.update_idx:
                self.progress.message(
                    f"resuming {d} at update {self.update_idx} ({self.global_step:,} steps)"
                )
        else:
            if (d / runlog.METRICS_FILE).exists():
                raise FileExistsError(f"{d} already holds a run; resume it or pick another dir")
            d.mkdir(parents=True, exist_ok=True)
            runlog.write_atomic(d / runlog.CONFIG_FILE, config_to_toml(self.config))
            self.writer = runlog.MetricsWriter(d / runlog.METRICS_FILE)
            if self.trust is not None:
                self.trust_writer = runlog.MetricsWriter(d / runlog.TRUST_FILE,
                                                         columns=self._trust_columns())
        if self.config.tensorboard:
            self.tb = runlog.TensorBoardLog(d / "tb")

    def _trust_columns(self) -> tuple[str, ...]:
        return ("update", "steps", *self.trust.labels)

    def checkpoint_state(self) -> dict:
        """Everything needed to continue: networks, optimiser, normalisers, RNGs, counters."""
        s = self.solve
        return {
            "format": CHECKPOINT_FORMAT,
            "update": self.update_idx,
            "global_step": self.global_step,
            "wall_s": self._wall(),
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "obs_norm": self.obs_norm.state_dict(),
            "reward_norm": self.reward_norm.state_dict(),
            "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
            "episodes": {
                "count": self.episode_count,
                "returns": list(self.ep_returns),
                "lengths": list(self.ep_lengths),
            },
            "solve": {
                "solved": s.solved, "steps": s.steps, "seconds": s.seconds, "eval": s.eval,
                "checks": s.checks, "episodes_at_last_check": s.episodes_at_last_check,
                "stopped": s.stopped, "history": s.history,
            },
            "schedule_latched_off": bool(self.schedule and self.schedule.latched_off),
            "trust": self.trust.state_dict() if self.trust is not None else None,
        }

    def _restore(self, state: dict) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"unsupported checkpoint format {state.get('format')!r}")
        self.update_idx = int(state["update"])
        self.global_step = int(state["global_step"])
        self.wall_offset = float(state["wall_s"])
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self.reward_norm.load_state_dict(state["reward_norm"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
        self.episode_count = int(state["episodes"]["count"])
        self.ep_returns.extend(float(x) for x in state["episodes"]["returns"])
        self.ep_lengths.extend(int(x) for x in state["episodes"]["lengths"])
        self.solve = _SolveState(**state["solve"])
        if self.schedule is not None:
            self.schedule.latched_off = bool(state["schedule_latched_off"])
        if self.trust is not None and state.get("trust") is not None:
            self.trust.load_state_dict(state["trust"])

    def _save_checkpoint(self) -> None:
        if self.run_dir is not None:
            for log in (self.writer, self.trust_writer):  # the rows it claims, durable first
                if log is not None:
                    log.sync()
            runlog.save_checkpoint(self.run_dir / runlog.CHECKPOINT_FILE, self.checkpoint_state())

    # -- helpers -------------------------------------------------------------------------
    def _wall(self) -> float:
        return self.wall_offset + (time.perf_counter() - self._t0)

    def _return_mean(self, window: int = RETURN_WINDOW) -> float | None:
        if not self.ep_returns:
            return None
        recent = list(self.ep_returns)[-window:]
        return float(np.mean(recent))

    def _torch_obs(self, obs: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(obs))

    # -- 1. rollout ----------------------------------------------------------------------
    def collect_rollout(self) -> list[tuple[int, int, np.ndarray]]:
        """Step the envs ``num_steps`` times with the current policy. Returns the
        time-limit truncations as ``(t, env, final_obs)`` for bootstrapping."""
        c, space = self.config, self.space
        actor = self.policy.numpy_actor()
        rng = self.rng
        raw_obs, obs_buf, actions = self.raw_obs, self.obs, self.actions
        rewards, dones = self.rewards, self.dones
        normalize = c.normalize_obs
        obs_norm, reward_norm = self.obs_norm, self.reward_norm
        clip_actions = not space.discrete_actions
        low, high = space.act_low, space.act_high
        step = self.envs.step
        ep_ret, ep_len = self.ep_ret, self.ep_len
        truncations: list[tuple[int, int, np.ndarray]] = []

        obs = self.next_obs
        for t in range(c.num_steps):
            raw_obs[t] = obs
            if normalize:
                x = obs_buf[t] = obs_norm(raw_obs[t], update=True)
            else:
                x = raw_obs[t]
            action = actor.sample(x, rng)
            actions[t] = action
            obs, reward, term, trunc, info = step(
                np.clip(action, low, high) if clip_actions else action
            )
            done = term | trunc
            ep_ret += reward
            ep_len += 1
            rewards[t] = reward_norm(reward, done)
            dones[t] = done
            if done.any():
                for i in np.flatnonzero(done):
                    self.ep_returns.append(float(ep_ret[i]))
                    self.ep_lengths.append(int(ep_len[i]))
                    self.episode_count += 1
                    if trunc[i] and not term[i]:
                        truncations.append((t, int(i), np.asarray(info["final_obs"][i])))
                ep_ret[done] = 0.0
                ep_len[done] = 0
        self.next_obs = obs.copy()  # the env may reuse its buffer
        self.global_step += c.rollout_size
        return truncations

    # -- 2. values, log-probs, advantages ----------------------------------------------
    def _normalized(self, raw: np.ndarray) -> np.ndarray:
        if self.config.normalize_obs:
            return self.obs_norm(raw.astype(np.float32), update=False)
        return raw.astype(self.raw_obs.dtype, copy=False)

    @torch.no_grad()
    def compute_advantages(self, truncations) -> dict[str, torch.Tensor]:
        c = self.config
        T, N = c.num_steps, c.num_envs
        B = T * N
        space = self.space
        b_obs = self._torch_obs(self.obs.reshape(B, *space.obs_shape))
        b_act = torch.from_numpy(self.actions.reshape(B, *space.act_shape))
        out = self.policy.actor_out(b_obs)
        b_logp = self.policy.log_prob_entropy(out, b_act)[0]
        values = self.policy.value(b_obs).numpy().reshape(T, N)
        last_value = self.policy.value(self._torch_obs(self._normalized(self.next_obs))).numpy()

        rewards = self.rewards
        if truncations:
            final = np.stack([self._normalized(o) for _, _, o in truncations])
            final_v = self.policy.value(self._torch_obs(final)).numpy()
            for (t, i, _), v in zip(truncations, final_v, strict=True):
                rewards[t, i] += c.gamma * v

        # GAE, a reverse loop over time (vectorised over envs).
        adv = np.zeros((T, N), np.float32)
        gae = np.zeros(N, np.float32)
        not_done = 1.0 - self.dones
        gamma, lam = np.float32(c.gamma), np.float32(c.gamma * c.gae_lambda)
        next_value = last_value
        for t in range(T - 1, -1, -1):
            delta = rewards[t] + gamma * next_value * not_done[t] - values[t]
            gae = delta + lam * not_done[t] * gae
            adv[t] = gae
            next_value = values[t]
        returns = adv + values
        return {
            "obs": b_obs,
            "actions": b_act,
            "actor_out": out,  # the rollout policy's output (trust and agreement read it)
            "logprobs": b_logp,
            "advantages": torch.from_numpy(adv.reshape(B)),
            "returns": torch.from_numpy(returns.reshape(B)),
            "values": torch.from_numpy(values.reshape(B)),
        }

    # -- 3. update -------------------------------------------------------------------------
    def update(self, batch: dict[str, torch.Tensor], prepared: torch.Tensor | None,
               aux_coef: float) -> dict[str, float]:
        c = self.config
        policy, optimizer, flat_grad = self.policy, self.optimizer, self.flat_grad
        frac = 1.0 - self.update_idx / c.num_updates  # update_idx: updates done before this
        lr = c.learning_rate * frac if c.anneal_lr else c.learning_rate
        optimizer.lr = lr
        clip = c.clip_coef * frac if c.anneal_clip else c.clip_coef
        use_aux = prepared is not None and aux_coef > 0.0
        detach = c.intuition_detach

        b_obs, b_act, b_logp = batch["obs"], batch["actions"], batch["logprobs"]
        b_adv, b_ret, b_val = batch["advantages"], batch["returns"], batch["values"]
        B = b_obs.shape[0]
        full_batch = c.batch_size >= B  # one minibatch: order is irrelevant, skip the gathers
        ent_coef = c.ent_coef
        if c.ent_decay_steps is not None:  # linear to 0 over ent_decay_steps env steps
            ent_coef *= max(0.0, 1.0 - self.global_step / c.ent_decay_steps)
        entropy_grad = ent_coef > 0.0  # else the entropy is only logged

        def neg_normalized(adv: torch.Tensor) -> torch.Tensor:
            if c.norm_adv and adv.numel() > 1:  # per-minibatch advantage normalisation
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            return -adv

        full_neg_adv = neg_normalized(b_adv) if full_batch else None
        aux_loss_of = self._aux_loss_fn() if use_aux else None
        # loss = policy + vf·value − ent·entropy (+ λ·intuition) = terms @ coefs: one op for the
        # whole sum (each autograd node costs µs here), on the stack the metrics log anyway.
        coefs = torch.tensor([1.0, c.vf_coef, -ent_coef if entropy_grad else 0.0]
                             + ([aux_coef] if use_aux else []))
        losses: list[torch.Tensor] = []  # per minibatch: [policy, value, entropy(, intuition)]
        logratios: list[torch.Tensor] = []
        stop = False
        for _epoch in range(c.n_epochs):
            perm = None if full_batch else torch.from_numpy(self.rng.permutation(B))
            for start in range(0, B, c.batch_size):
                if perm is None:
                    obs, act, old_logp, neg_adv, ret = b_obs, b_act, b_logp, full_neg_adv, b_ret
                    idx = None
                else:
                    idx = perm[start : start + c.batch_size]
                    obs, act = b_obs.index_select(0, idx), b_act.index_select(0, idx)
                    old_logp, ret = b_logp.index_select(0, idx), b_ret.index_select(0, idx)
                    neg_adv = neg_normalized(b_adv.index_select(0, idx))
                out = policy.actor_out(obs)
                new_logp, entropy, log_probs, probs = policy.log_prob_entropy(
                    out, act, entropy_grad, want_probs=use_aux)
                logratio = new_logp - old_logp
                ratio = logratio.exp()
                if c.target_kl is not None:
                    with torch.no_grad():
                        approx_kl = ((ratio - 1.0) - logratio).mean().item()
                    if approx_kl > 1.5 * c.target_kl:
                        stop = True
                        break

                # the clipped surrogate, as a loss: max(-A r, -A clip(r, 1 - eps, 1 + eps))
                pg_loss = torch.max(
                    neg_adv * ratio, neg_adv * ratio.clamp(1.0 - clip, 1.0 + clip)
                ).mean()

                value = policy.value(obs)
                if c.value_clip is not None:
                    old_v = b_val if idx is None else b_val.index_select(0, idx)
                    v_clipped = old_v + (value - old_v).clamp(-c.value_clip, c.value_clip)
                    v_loss = torch.max((value - ret).square(), (v_clipped - ret).square()).mean()
                else:
                    v_loss = (value - ret).square().mean()
                terms = [pg_loss, v_loss, entropy.mean()]
                if use_aux:  # the intuition loss, on the current policy's outputs
                    rows = prepared if idx is None else prepared.index_select(0, idx)
                    if detach:  # the same value added, no gradient
                        with torch.no_grad():
                            terms.append(aux_loss_of(rows, out, log_probs, probs))
                    else:
                        terms.append(aux_loss_of(rows, out, log_probs, probs))
                stacked = torch.stack(terms)
                loss = stacked @ coefs

                flat_grad.zero_()
                loss.backward()
                clip_grad_norm_(flat_grad, c.max_grad_norm)
                optimizer.step()

                losses.append(stacked.detach())
                logratios.append(logratio.detach())
            if stop:
                break

        row: dict[str, float] = {}
        if losses:
            # one contiguous row per term: the same sums with or without the intuition term
            pg, vl, en, *al = torch.stack(losses, dim=1).mean(1).tolist()
            lr_all = torch.cat(logratios)
            ratio_all = lr_all.exp()
            row.update(
                policy_loss=pg, value_loss=vl, entropy=en,
                intuition_loss=al[0] if al else math.nan,
                approx_kl=float(((ratio_all - 1.0) - lr_all).mean()),
                clip_frac=float(((ratio_all - 1.0).abs() > clip).float().mean()),
            )
        y, v = b_ret.numpy(), b_val.numpy()
        var_y = float(np.var(y))
        row["explained_var"] = math.nan if var_y == 0 else 1.0 - float(np.var(y - v)) / var_y
        row["learning_rate"] = lr
        if prepared is not None:  # of the policy that collected the rollout, on its samples
            # (like ep_return_mean in the same row; and no extra forward pass)
            output = self._policy_output(batch["actor_out"])
            row["agreement"] = float(self.aux.agreement(prepared, output))
        return row

    def _aux_loss_fn(self):
        """(prepared rows, actor output, log-probabilities, probabilities) -> the auxiliary loss,
        on the policy's output as a small typed value (no distribution per minibatch)."""
        loss = self.aux.loss
        if self.space.discrete_actions:
            return lambda rows, out, log_probs, probs: loss(
                rows, CategoricalOutput(log_probs, probs))
        log_std = self.policy.log_std
        return lambda rows, out, log_probs, probs: loss(rows, GaussianOutput(out, log_std.exp()))

    def _policy_output(self, out: torch.Tensor) -> CategoricalOutput | GaussianOutput:
        if self.space.discrete_actions:
            return CategoricalOutput.from_logits(out)
        return GaussianOutput(out, self.policy.log_std.exp())

    # -- 4. solved-state protocol ---------------------------------------------------------
    def check_solved(self) -> str:
        """Confirm a crossing of the training-return mean with evaluation episodes.

        Triggered only once ``solve_window`` training episodes have finished and the mean
        return of the last ``solve_window`` of them reaches the Solved State Reward: a
        window not yet full never triggers (the mean of a few lucky early episodes is not
        "100 consecutive episodes"). ``solve_eval_episodes`` evaluation episodes on
        separately seeded envs then decide; after a failed check the next waits for
        ``solve_recheck_episodes`` more training episodes.
        """
        c, s = self.config, self.solve
        ssr = c.resolved_solved_reward
        if ssr is None or s.solved or len(self.ep_returns) < c.solve_window:
            return ""  # ep_returns keeps at least solve_window episodes (its maxlen)
        recent = self._return_mean(c.solve_window)
        if recent is None or recent < ssr:
            return ""
        if s.checks and self.episode_count - s.episodes_at_last_check < c.solve_recheck_episodes:
            return ""
        res = evaluate(
            self.policy, self.obs_norm, c.env_id, c.solve_eval_episodes,
            seed=eval_seed(c.seed, s.checks), deterministic=c.eval_deterministic,
            env_kwargs=c.env_kwargs,
        )
        s.checks += 1
        s.episodes_at_last_check = self.episode_count
        s.history.append({"steps": self.global_step, "mean": res.mean})
        if res.mean < ssr:
            return f"solve check {s.checks}: eval {res.mean:.2f} < {ssr:g}"
        s.solved, s.steps, s.seconds, s.eval = True, self.global_step, self._wall(), res.as_dict()
        return f"SOLVED at {self.global_step:,} steps: eval mean {res.mean:.2f} >= {ssr:g}"

    # -- the loop --------------------------------------------------------------------------
    def run(self) -> TrainOutput:
        c = self.config
        self._t0 = time.perf_counter()
        session_start_step = self.global_step
        try:
            while self.update_idx < c.num_updates and not self.solve.stopped:
                truncations = self.collect_rollout()
                batch = self.compute_advantages(truncations)
                prepared = None
                coef = 0.0
                if self.aux is not None:
                    # only until_reward reads the return (a list and a mean per update otherwise)
                    recent = (self.schedule.recent_mean(self.ep_returns)
                              if self.schedule.kind == "until_reward" else None)
                    coef = self.schedule(self.global_step, recent)
                    raw = torch.from_numpy(
                        self.raw_obs.reshape(c.rollout_size, *self.space.obs_shape)
                    )
                    with torch.no_grad():
                        prepared = self.aux.prepare(raw)
                        if self.trust is not None:  # this rollout's evidence, then its rows
                            output = self._policy_output(batch["actor_out"])
                            prepared = self.trust.step(prepared, raw, batch["actions"],
                                                       batch["advantages"], output)
                row = self.update(batch, prepared, coef)
                self.update_idx += 1

                wall = self._wall()
                row.update(
                    update=self.update_idx, steps=self.global_step, wall_s=wall,
                    episodes=self.episode_count, ep_return_mean=self._return_mean(),
                    ep_length_mean=float(np.mean(self.ep_lengths)) if self.ep_lengths else None,
                    intuition_coef=coef if self.aux is not None else None,
                    trust_mean=self.trust.mean() if self.trust is not None else None,
                    sps=(self.global_step - session_start_step)
                    / max(1e-9, time.perf_counter() - self._t0),
                )
                self.metrics.append(row)
                if self.writer is not None:
                    self.writer.write(row)
                if self.trust_writer is not None:
                    self.trust_writer.write({
                        "update": self.update_idx, "steps": self.global_step,
                        **dict(zip(self.trust.labels, self.trust.values().tolist(), strict=True))})
                if self.tb is not None:
                    self.tb.write(row)

                note = self.check_solved()
                if note:
                    self.progress.message(note)
                if self.solve.solved and c.stop_on_solve:
                    self.solve.stopped = True
                self.progress.update(self.global_step, row["sps"], row["ep_return_mean"])

                last = self.update_idx >= c.num_updates or self.solve.stopped
                if last or (c.checkpoint_every and self.update_idx % c.checkpoint_every == 0):
                    self._save_checkpoint()
            result = self._finish()
        finally:
            self.progress.close()
            self.envs.close()
            for log in (self.writer, self.trust_writer):
                if log is not None:
                    log.close()
            if self.tb is not None:
                self.tb.close()
        return TrainOutput(result, self.metrics, self.policy, self.obs_norm, c, self.run_dir)

    def _finish(self) -> dict[str, Any]:
        c, s = self.config, self.solve
        final = None
        if c.final_eval_episodes:
            final = evaluate(
                self.policy, self.obs_norm, c.env_id, c.final_eval_episodes,
                seed=eval_seed(c.seed, FINAL_EVAL), deterministic=c.eval_deterministic,
                env_kwargs=c.env_kwargs,
            ).as_dict()
        result = {
            "env_id": c.env_id,
            "seed": c.seed,
            "intuition": c.intuition,
            "intuition_coef": c.intuition_coef if self.aux is not None else None,
            "intuition_schedule": c.intuition_schedule if self.aux is not None else None,
            "intuition_detach": c.intuition_detach if self.aux is not None else None,
            "solved_reward": c.resolved_solved_reward,
            "solved": s.solved,
            "steps_to_solve": s.steps,
            "seconds_to_solve": s.seconds,
            "solve_eval": s.eval,
            "solve_checks": s.checks,
            "stopped_on_solve": s.stopped,
            "total_steps": self.global_step,
            "updates": self.update_idx,
            "wall_s": self._wall(),
            "final_eval": final,
        }
        if self.run_dir is not None:
            runlog.write_json(self.run_dir / runlog.RESULT_FILE, result)
        return result


def train(
    config: PPOConfig,
    aux: AuxiliaryLoss | None = None,
    run_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool = False,
    stream=None,
) -> TrainOutput:
    """Train PPO on ``config`` (optionally with an auxiliary loss); write ``run_dir`` if given.

    With ``resume=True`` the run continues from ``run_dir``'s checkpoint (``config`` should
    be the run's saved config, see :func:`load_saved_config`).
    """
    return PPO(config, aux, run_dir, resume, progress, stream).run()
