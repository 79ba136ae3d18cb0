"""One training run around the algorithm: config, resume, checkpoints, metrics, the solve
protocol (:mod:`shire_dsl.ppo.solve`), result.json.

:func:`train` (or :class:`Run` and its :meth:`Run.run`) builds the intuition's step from the
config and the auxiliary loss, the :class:`~shire_dsl.ppo.algorithm.PPO` that learns, and a
run directory (``shire_dsl.io.runlog``), then per iteration: the algorithm's metrics row,
the timing columns, the writers (metrics.csv, trust.csv, guide.csv, TensorBoard), the solve check, a
checkpoint.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shire_dsl.guide.auxiliary import (
    UNTIL_REWARD_WINDOW,
    AuxiliaryLoss,
    CoefSchedule,
    format_schedule,
    parse_schedule,
)
from shire_dsl.guide.mechanism import Guide, StartContext
from shire_dsl.guide.probe import probe_seed
from shire_dsl.guide.step import IntuitionStep
from shire_dsl.io import runlog
from shire_dsl.io.rundir import BEST_FILE, GUIDE_FILE
from shire_dsl.ppo.algorithm import PPO
from shire_dsl.ppo.config import PPOConfig
from shire_dsl.ppo.config_sources import config_to_toml
from shire_dsl.ppo.evaluate import FINAL_EVAL, eval_seed, evaluate
from shire_dsl.ppo.normalize import ObsNormalizer
from shire_dsl.ppo.policy import ActorCritic
from shire_dsl.ppo.solve import GreedyCheck, Solve, stops_at_solve

CHECKPOINT_FORMAT = 1

__all__ = ["Run", "TrainOutput", "eval_seed", "intuition_step", "resolve_intuition", "run_guide",
           "train"]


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


def intuition_step(config: PPOConfig, aux: AuxiliaryLoss | None
                   ) -> tuple[PPOConfig, IntuitionStep | None]:
    """The run's intuition step (None without aux) and the config that says what ran:
    coefficient, schedule and the trust's resolved settings filled in."""
    config, schedule = resolve_intuition(config, aux)
    if aux is None:
        return config, None
    trust = None  # per-evidence-row trust: this run's own state (the intuition is stateless)
    new_trust = getattr(aux, "new_trust", None)  # optional: see AuxiliaryLoss
    if new_trust is None and config.intuition_trust not in (None, "off"):
        raise ValueError(f"intuition_trust: the auxiliary loss {aux!r} has no new_trust()")
    if new_trust is not None:
        trust = new_trust(config.intuition_trust, config.intuition_trust_prior,
                          config.intuition_trust_rate, config.intuition_trust_memory,
                          config.intuition_trust_ablate, config.intuition_trust_patience,
                          config.intuition_trust_competence)
    t = trust.settings if trust is not None else None
    config = config.model_copy(update={
        "intuition_trust": t.kind if t else "off",
        "intuition_trust_prior": t.prior if t else None,
        "intuition_trust_rate": t.rate if t else None,
        "intuition_trust_memory": t.memory if t else None,
        "intuition_trust_ablate": t.ablate if t and t.kind == "returns" else None,
        "intuition_trust_patience": (t.patience or 0.0) if t and t.kind == "returns" else None,
        "intuition_trust_competence": ((t.competence or 0.0) if t and t.kind == "returns"
                                       else None)})
    return config, IntuitionStep(aux, schedule, trust)


def run_guide(config: PPOConfig, aux: AuxiliaryLoss | None) -> tuple[PPOConfig, Guide | None]:
    """The run's guide (None without aux, or for ``guide off``) and the config that says what
    ran: the guide's canonical text, and the hinge's coefficient, schedule and trust where the
    guide pulls (a guide without the hinge builds no trust)."""
    if aux is None:
        config, _ = resolve_intuition(config, aux)
        return config, None
    from shire_dsl.guide.mechanisms import build_guide, guide_text, resolve_parts

    text = guide_text(config.guide, aux)
    parts = resolve_parts(text)
    config = config.model_copy(update={"guide": text})
    if any(kind == "hinge" for kind, _ in parts):
        config, step = intuition_step(config, aux)
    else:
        config, _ = resolve_intuition(config, aux)
        config, step = config.model_copy(update={"intuition_trust": "off"}), None
    return config, build_guide(parts, aux, step)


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


class Run:
    """One training run: the algorithm plus its run directory; :meth:`run` trains it.

    ``algorithm``: the PPO class the run drives (a subclass may change a part of it)."""

    algorithm: type[PPO] = PPO
    # Set by request_stop(): the update in progress finishes, checkpoints, and run() raises
    # KeyboardInterrupt (the CLI's first Ctrl-C). loggers: more mirrors of the metrics rows
    # (runlog.WandbLog), which their owner opens, finishes and closes.
    stop_requested = False
    loggers: tuple[Any, ...] = ()

    def request_stop(self) -> None:
        """Stop after the update in progress, with a checkpoint, so the run resumes there."""
        self.stop_requested = True

    def __init__(self, config: PPOConfig, aux: AuxiliaryLoss | None = None,
                 run_dir: str | Path | None = None, resume: bool = False,
                 progress: bool = False, stream=None) -> None:
        config, guide = run_guide(config, aux)
        self.config = config
        self.aux = aux
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.progress = runlog.Progress(config.steps_run, progress, stream)
        self.ppo = self.algorithm(config, guide)
        self.solve = Solve(config)
        self.greedy = GreedyCheck(config)
        self.metrics: list[dict[str, Any]] = []
        self.wall_offset = 0.0
        self.writer = self.tb = self.trust_writer = self.guide_writer = None
        try:
            self._open_run_dir(resume)
        except BaseException:
            self.ppo.envs.close()
            raise

    @property
    def trust(self):
        step = self.ppo.intuition
        return None if step is None else step.trust

    # -- run directory -----------------------------------------------------------------
    def _open_run_dir(self, resume: bool) -> None:
        if self.run_dir is None:
            if resume:
                raise ValueError("resume needs a run directory")
            return
        d = self.run_dir
        kept = None  # a resumed run keeps its rows through the checkpoint's update
        if resume:
            ckpt_path = d / runlog.CHECKPOINT_FILE
            if ckpt_path.exists():
                self._restore(runlog.load_checkpoint(ckpt_path))
                self.ppo.reset_envs()  # fresh episodes, seeded apart (env state is not saved)
            kept = self.ppo.update_idx
            if self.ppo.update_idx:
                self.progress.message(f"resuming {d} at update {self.ppo.update_idx} "
                                      f"({self.ppo.global_step:,} steps)")
        else:
            if (d / runlog.METRICS_FILE).exists():
                raise FileExistsError(f"{d} already holds a run; resume it or pick another dir")
            d.mkdir(parents=True, exist_ok=True)
            runlog.write_atomic(d / runlog.CONFIG_FILE, config_to_toml(self.config))
        self.writer = runlog.MetricsWriter(d / runlog.METRICS_FILE, kept)
        if self.trust is not None:
            self.trust_writer = runlog.MetricsWriter(d / runlog.TRUST_FILE, kept,
                                                     ("update", "steps", *self.trust.labels))
        if self.ppo.guide is not None and self.ppo.guide.labels:
            self.guide_writer = runlog.MetricsWriter(d / GUIDE_FILE, kept,
                                                     ("update", "steps", *self.ppo.guide.labels))
        if self.config.tensorboard:
            self.tb = runlog.TensorBoardLog(d / "tb")

    def checkpoint_state(self) -> dict:
        """Everything needed to continue: the algorithm's state, the solve protocol's, the
        wall time so far."""
        return {"format": CHECKPOINT_FORMAT, "wall_s": self._wall(),
                "solve": self.solve.state_dict(), "greedy": self.greedy.state_dict(),
                **self.ppo.state_dict()}

    def _restore(self, state: dict) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"unsupported checkpoint format {state.get('format')!r}")
        self.ppo.load_state_dict(state)
        self.solve.load_state_dict(state["solve"])
        if "greedy" in state:
            self.greedy.load_state_dict(state["greedy"])
        self.wall_offset = float(state["wall_s"])

    def _save_checkpoint(self) -> None:
        if self.run_dir is not None:
            for log in (self.writer, self.trust_writer, self.guide_writer):  # durable first
                if log is not None:
                    log.sync()
            runlog.save_checkpoint(self.run_dir / runlog.CHECKPOINT_FILE, self.checkpoint_state())

    def _wall(self) -> float:
        return self.wall_offset + (time.perf_counter() - self._t0)

    # -- the loop --------------------------------------------------------------------------
    def _measure_intuition(self) -> None:
        """Before the first update, a trust that judges the intuition as a policy measures it
        on separately seeded envs; those steps count, in the run's steps and its budget."""
        c, p = self.config, self.ppo
        if p.guide is None or p.update_idx:
            return
        steps = 0
        if p.intuition is not None:
            steps += p.intuition.measure(probe_seed(c.seed), c.steps_run, c.env_kwargs,
                                         c.resolved_solved_reward)
        steps += p.guide.start(StartContext(c.seed, c.steps_run, c.env_id, dict(c.env_kwargs),
                                            c.gamma, c.resolved_solved_reward))
        if steps:
            p.global_step += steps
            self.progress.message(f"measured the intuition in {steps:,} env steps (counted)")
            if not self._room():
                self.progress.message(f"the {c.steps_run:,}-step budget holds no whole rollout "
                                      f"after them: one rollout of {c.rollout_size:,} runs anyway")

    def _room(self) -> bool:
        """Whether the budget holds another whole rollout; the first always runs, so that a
        budget the probe used up still trains (and checkpoints) once."""
        c, p = self.config, self.ppo
        return p.update_idx == 0 or p.global_step + c.rollout_size <= c.steps_run

    def run(self) -> TrainOutput:
        c, p = self.config, self.ppo
        self._t0 = time.perf_counter()
        self._measure_intuition()
        session_start_step = p.global_step
        try:  # the budget counts every env step, the intuition's measurement included
            while p.update_idx < c.num_updates and not self._solved_stop() and self._room():
                row = p.iterate()
                row.update(wall_s=self._wall(), sps=(p.global_step - session_start_step)
                           / max(1e-9, time.perf_counter() - self._t0))
                if p.intuition is None:
                    row.update(intuition_coef=None, trust_mean=None, intuition_return=None,
                               random_return=None)
                greedy_note, row["greedy_return"] = self.greedy.check(p, self._wall())
                self._log(row)
                for note in (greedy_note, self.solve.check(p, self._wall())):
                    if note:
                        self.progress.message(note)
                self.progress.update(p.global_step, row["sps"], row["ep_return_mean"])
                last = p.update_idx >= c.num_updates or self._solved_stop() or not self._room()
                if last or (c.checkpoint_every and p.update_idx % c.checkpoint_every == 0):
                    self._save_checkpoint()
                if self.stop_requested:  # this update is whole: keep it, then stop
                    self._save_checkpoint()
                    raise KeyboardInterrupt
            result = self._finish()
        finally:
            self.progress.close()
            p.envs.close()
            for log in (self.writer, self.trust_writer, self.guide_writer, self.tb):
                if log is not None:
                    log.close()
        return TrainOutput(result, self.metrics, p.policy, p.obs_norm, c, self.run_dir)

    def _solved_stop(self) -> bool:
        """Whether ``stop_on_solve`` ends the run here: once the protocols ``solve_stop``
        names have solved (a protocol that cannot run, such as a greedy check turned off,
        is not waited for)."""
        c = self.config
        greedy = self.greedy.state.solved if self.greedy.enabled else None
        return c.stop_on_solve and stops_at_solve(c.solve_stop, self.solve.state.solved, greedy)

    def _log(self, row: dict[str, Any]) -> None:
        self.metrics.append(row)
        if self.writer is not None:
            self.writer.write(row)
        if self.trust_writer is not None:
            values = dict(zip(self.trust.labels, self.trust.values().tolist(), strict=True))
            self.trust_writer.write({"update": row["update"], "steps": row["steps"], **values})
        if self.guide_writer is not None:
            guide = self.ppo.guide
            self.guide_writer.write({"update": row["update"], "steps": row["steps"],
                                     **dict(zip(guide.labels, guide.values(), strict=True))})
        if self.tb is not None:
            self.tb.write(row)
        for log in self.loggers:
            log.write(row)

    def _finish(self) -> dict[str, Any]:
        c, p = self.config, self.ppo
        final = None
        if c.final_eval_episodes:
            final = evaluate(p.policy, p.obs_norm, c.env_id, c.final_eval_episodes,
                             seed=eval_seed(c.seed, FINAL_EVAL), deterministic=c.eval_deterministic,
                             env_kwargs=c.env_kwargs).as_dict()
        guided = self.aux is not None
        result = {
            "env_id": c.env_id,
            "seed": c.seed,
            "intuition": c.intuition,
            "intuition_coef": c.intuition_coef if guided else None,
            "intuition_schedule": c.intuition_schedule if guided else None,
            "intuition_detach": c.intuition_detach if guided else None,
            "guide": c.guide if guided else None,
            "guide_report": p.guide.report() if p.guide is not None else None,
            **self.solve.result(),
            **self.greedy.result(),
            "total_steps": p.global_step,
            "updates": p.update_idx,
            "wall_s": self._wall(),
            "final_eval": final,
            "intuition_trust": (p.intuition.report() if p.intuition is not None else None),
        }
        if self.run_dir is not None:
            if self.greedy.best is not None:  # the best confirmed greedy policy
                runlog.save_checkpoint(self.run_dir / BEST_FILE, self.greedy.best)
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
    return Run(config, aux, run_dir, resume, progress, stream).run()
