"""The solved-state protocol as one object: what SB3 keeps in ``EvalCallback`` +
``StopTrainingOnRewardThreshold``.

A check is triggered only once ``solve_window`` training episodes have finished and the
mean return of the last ``solve_window`` of them reaches the Solved State Reward: a window
not yet full never triggers (the mean of a few lucky early episodes is not "100
consecutive episodes"). ``solve_eval_episodes`` evaluation episodes on separately seeded
envs then decide; after a failed check the next waits for ``solve_recheck_episodes``
more training episodes. The run stops at a confirmed solve if ``stop_on_solve`` says so.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from shire_dsl.ppo.algorithm import PPO
from shire_dsl.ppo.config import PPOConfig
from shire_dsl.ppo.evaluate import eval_seed, evaluate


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
