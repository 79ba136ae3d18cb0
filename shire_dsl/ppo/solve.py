"""The solved-state protocols: what SB3 keeps in ``EvalCallback`` +
``StopTrainingOnRewardThreshold``.

**The greedy check** (:class:`GreedyCheck`, the protocol of record: the paper's "solved"):
every ``greedy_interval`` env steps, ``greedy_episodes`` greedy episodes on their own envs;
when they average the Solved State Reward, ``solve_eval_episodes`` greedy episodes confirm
it. The first confirmed check is the run's greedy steps to solve. Checks go on after it, so
that a greedy competence that training erodes is seen (``held``: the share of later checks
that still pass), and the best confirmed policy is kept. Its env steps are not training steps
(the RL Zoo's rule) and are reported beside them.

**The trigger** (:class:`Solve`, the earlier protocol, kept as a second column): a check is
triggered only once ``solve_window`` training episodes have finished and the
mean return of the last ``solve_window`` of them reaches the Solved State Reward: a window
not yet full never triggers (the mean of a few lucky early episodes is not "100
consecutive episodes"). ``solve_eval_episodes`` evaluation episodes on separately seeded
envs then decide; after a failed check the next waits for ``solve_recheck_episodes``
more training episodes. The run stops at a confirmed solve if ``stop_on_solve`` says so.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from shire_dsl.ppo.algorithm import PPO
from shire_dsl.ppo.config import PPOConfig
from shire_dsl.ppo.evaluate import EvalResult, eval_seed, evaluate

CONFIRM_CHUNK = 10  # a confirmation's episodes per call (one episode per env)
GREEDY_SEED_OFFSET = 3_000_000  # greedy check k's envs: seed + offset + 1_000 k (+ 500 to confirm)


@dataclass
class SolveState:
    """What the protocol has seen (checkpointed as a dict of these fields)."""

    solved: bool = False
    steps: int | None = None  # env steps at the check that passed (``Solve.steps``)
    seconds: float | None = None
    eval: dict | None = None
    checks: int = 0
    episodes_at_last_check: int = -1
    stopped: bool = False
    history: list = field(default_factory=list)  # per check: its steps and eval mean


class Solve:
    """The protocol of one run (see the module docstring); ``check`` after every update."""

    def __init__(self, config: PPOConfig) -> None:
        self.config = config
        self.state = SolveState()

    def steps(self, ppo: PPO) -> int:
        """The env steps a solve is counted at: every step the run has taken. The one place
        the protocol reads a step count."""
        return ppo.global_step

    def check(self, ppo: PPO, wall_s: float) -> str:
        """Run a check if one is due; what it found, as a line for the progress log ("" if
        no check ran)."""
        c, s = self.config, self.state
        ssr = c.resolved_solved_reward
        if ssr is None or s.solved or len(ppo.ep_returns) < c.solve_window:
            return ""  # ep_returns keeps at least solve_window episodes (its maxlen)
        recent = ppo.return_mean(c.solve_window)
        if recent is None or recent < ssr:
            return ""
        if s.checks and ppo.episode_count - s.episodes_at_last_check < c.solve_recheck_episodes:
            return ""
        res = evaluate(ppo.policy, ppo.obs_norm, c.env_id, c.solve_eval_episodes,
                       seed=eval_seed(c.seed, s.checks), deterministic=c.eval_deterministic,
                       env_kwargs=c.env_kwargs)
        steps = self.steps(ppo)
        s.checks += 1
        s.episodes_at_last_check = ppo.episode_count
        s.history.append({"steps": steps, "mean": res.mean})
        if res.mean < ssr:
            return f"solve check {s.checks}: eval {res.mean:.2f} < {ssr:g}"
        s.solved, s.steps, s.seconds, s.eval = True, steps, wall_s, res.as_dict()
        s.stopped = c.stop_on_solve
        return f"SOLVED at {steps:,} steps: eval mean {res.mean:.2f} >= {ssr:g}"

    @property
    def stop(self) -> bool:
        """Whether training ends here (a confirmed solve, with ``stop_on_solve``)."""
        return self.state.stopped

    def result(self) -> dict[str, Any]:
        """The protocol's part of result.json."""
        s = self.state
        return {"solved_reward": self.config.resolved_solved_reward, "solved": s.solved,
                "steps_to_solve": s.steps, "seconds_to_solve": s.seconds, "solve_eval": s.eval,
                "solve_checks": s.checks, "stopped_on_solve": s.stopped}

    def state_dict(self) -> dict[str, Any]:
        return asdict(self.state)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.state = SolveState(**state)


def stops_at_solve(solve_stop: str, trigger_solved: bool, greedy_solved: bool | None) -> bool:
    """Whether a ``stop_on_solve`` run ends, by ``solve_stop`` ("both", "greedy", "trigger"),
    given what each protocol has solved; ``greedy_solved`` None: no greedy check runs, and it
    is not waited for (``greedy`` then falls back to the trigger)."""
    if greedy_solved is None:
        return trigger_solved
    return {"both": trigger_solved and greedy_solved, "greedy": greedy_solved,
            "trigger": trigger_solved}[solve_stop]


def greedy_seed(seed: int, check_index: int, confirm: bool = False) -> int:
    """Seed of greedy check ``check_index``'s envs (its confirmation's with ``confirm``),
    apart from the trigger's (:func:`~shire_dsl.ppo.evaluate.eval_seed`)."""
    return (seed + GREEDY_SEED_OFFSET + 1_000 * check_index + (500 if confirm else 0)) % 2**31


@dataclass
class GreedyState:
    """What the greedy check has seen (checkpointed as a dict of these fields)."""

    solved: bool = False
    steps: int | None = None  # env steps at the first confirmed check
    seconds: float | None = None
    eval: dict | None = None  # the confirmation that solved
    checks: int = 0
    eval_steps: int = 0  # env steps the checks and confirmations took (not training steps)
    next_at: int = 0
    history: list = field(default_factory=list)  # per check: [steps, mean, confirmed mean]
    best_mean: float | None = None
    best_steps: int | None = None


class GreedyCheck:
    """The greedy protocol of one run (see the module docstring); ``check`` after every
    update. ``best``: the best confirmed policy so far (state dicts), or None."""

    def __init__(self, config: PPOConfig) -> None:
        self.config = config
        self.state = GreedyState(next_at=config.greedy_interval)
        self.best: dict | None = None

    @property
    def enabled(self) -> bool:
        return self.config.greedy_interval > 0 and self.config.resolved_solved_reward is not None

    def _eval(self, ppo: PPO, episodes: int, seed: int):
        c = self.config
        res = evaluate(ppo.policy, ppo.obs_norm, c.env_id, episodes, seed=seed,
                       deterministic=True, env_kwargs=c.env_kwargs)
        self.state.eval_steps += res.steps
        return res

    def _confirm(self, ppo: PPO, seed: int):
        """``solve_eval_episodes`` greedy episodes, in chunks of CONFIRM_CHUNK (chunk j on
        seeds from ``seed + CONFIRM_CHUNK * j``); where the env's highest return is known
        (``registry.MAX_RETURN``), stopped once the mean can no longer reach the solved return:
        the same verdict, sooner. A stopped confirmation's mean is over the episodes played."""
        from shire_dsl.registry import MAX_RETURN

        c = self.config
        n, ssr, top = c.solve_eval_episodes, c.resolved_solved_reward, MAX_RETURN.get(c.env_id)
        returns: list[float] = []
        while len(returns) < n:
            k = min(CONFIRM_CHUNK, n - len(returns))
            returns += self._eval(ppo, k, seed + len(returns)).returns
            if top is not None and sum(returns) + (n - len(returns)) * top < ssr * n:
                break
        arr = np.asarray(returns)
        return EvalResult(float(arr.mean()), float(arr.std()), len(returns), tuple(returns))

    def check(self, ppo: PPO, wall_s: float) -> tuple[str, float | None]:
        """Run a check if one is due: a line for the progress log ("" if none ran, or
        nothing to say) and the greedy mean for the metrics row (None if none ran)."""
        c, s = self.config, self.state
        if not self.enabled or ppo.global_step < s.next_at:
            return "", None
        interval = c.greedy_interval
        s.next_at = (ppo.global_step // interval + 1) * interval
        ssr = c.resolved_solved_reward
        res = self._eval(ppo, c.greedy_episodes, greedy_seed(c.seed, s.checks))
        steps = ppo.global_step
        entry = [steps, res.mean, None]
        s.history.append(entry)
        s.checks += 1
        if res.mean < ssr or (s.solved and res.mean <= (s.best_mean or 0.0)):
            return "", res.mean  # after a solve, confirm only what may beat the best kept
        conf = self._confirm(ppo, greedy_seed(c.seed, s.checks - 1, True))
        entry[2] = conf.mean
        if s.best_mean is None or conf.mean > s.best_mean:
            s.best_mean, s.best_steps = conf.mean, steps
            self.best = {"policy": copy.deepcopy(ppo.policy.state_dict()),
                         "obs_norm": copy.deepcopy(ppo.obs_norm.state_dict()),
                         "global_step": steps, "eval": conf.as_dict()}
        if conf.mean < ssr or s.solved:
            return "", res.mean
        s.solved, s.steps, s.seconds, s.eval = True, steps, wall_s, conf.as_dict()
        return (f"GREEDY SOLVED at {steps:,} steps: {c.solve_eval_episodes} greedy episodes "
                f"average {conf.mean:.2f} >= {ssr:g}"), res.mean

    def held(self) -> float | None:
        """After the first solve, the share of later checks whose greedy mean still reaches
        the solved return (None before a solve or without later checks)."""
        s, ssr = self.state, self.config.resolved_solved_reward
        if not s.solved:
            return None
        later = [m for steps, m, _ in s.history if steps > s.steps]
        return sum(m >= ssr for m in later) / len(later) if later else None

    def result(self) -> dict[str, Any]:
        """The greedy protocol's part of result.json."""
        s = self.state
        return {"greedy_solved": s.solved if self.enabled else None,
                "greedy_steps_to_solve": s.steps, "greedy_seconds_to_solve": s.seconds,
                "greedy_solve_eval": s.eval, "greedy_checks": s.checks,
                "greedy_interval": self.config.greedy_interval if self.enabled else 0,
                "greedy_episodes": self.config.greedy_episodes,
                "greedy_eval_steps": s.eval_steps, "greedy_held": self.held(),
                "greedy_best": ({"steps": s.best_steps, "mean": s.best_mean}
                                if s.best_steps is not None else None),
                "greedy_history": s.history}

    def state_dict(self) -> dict[str, Any]:
        return {**asdict(self.state), "best": self.best}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        state = dict(state)
        self.best = state.pop("best", None)
        self.state = GreedyState(**state)
