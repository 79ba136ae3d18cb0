"""The intuition as a policy: what it earns, measured before training.

``shire rollout`` and ``trust returns`` both read this module. The *teacher* acts greedily on
the intuition (the first most likely env action; Box: full torque on each leaning dimension,
the middle of a free one). Beside it, on the same episode seeds, a uniformly random policy,
and, for ``trust returns``, the teacher with one evidence row *dropped* (no opinion there:
a random action wherever the observation falls in that row). A row whose removal raises the
return is wrong. Every environment step these episodes take is counted (``Probe.steps``),
so that a run that measures its intuition pays for it.

Seeds: episode i of a probe is reset with ``seed + i``; ``probe_seed(run_seed)`` keeps a
training run's probe apart from its training envs, its evaluations and other runs' probes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from shire_dsl.guide import preference
from shire_dsl.guide.episode import run_episode

# The probe's seeds are drawn from the run seed and this tag, so that the probes of runs
# seeded s and s + 1 share no episode (evaluations use s + 500,000 and s + k * 1,000,000).
PROBE_SEED_TAG = 0x5EED23


def tagged_seed(tag: int, run_seed: int) -> int:
    """An episode seed below 2**31 of its own for what ``tag`` names, in a run seeded
    ``run_seed``: apart from the run's and from every other tag's."""
    state = np.random.SeedSequence([int(tag), int(run_seed)]).generate_state(1)[0]
    return int(state) >> 1


def probe_seed(run_seed: int) -> int:
    """The first episode seed of the probe of a run seeded ``run_seed`` (below 2**31)."""
    return tagged_seed(PROBE_SEED_TAG, run_seed)


class Teacher:
    """The intuition acting greedily, optionally with some evidence rows dropped.

    ``act(obs)`` gives the env action for one observation; ``visits`` accumulates, per
    evidence row, the steps spent there (soft states: the memberships).
    """

    def __init__(self, intuition: Any, space: Any, drop: Sequence[int] = (),
                 rng: np.random.Generator | None = None):
        from gymnasium import spaces

        self.intuition = intuition
        self.space = space
        self.discrete = isinstance(space, spaces.Discrete)
        k = intuition.constants(torch.device("cpu"), torch.float64)
        self._k = k
        self.table = k.table  # [E, C]
        E = self.table.shape[0]
        self.keep = np.ones(E)
        self.keep[list(drop)] = 0.0
        self.visits = np.zeros(E)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._row_action = [self._from_q(self.table[e:e + 1]) for e in range(E)]

    def _from_q(self, q: torch.Tensor) -> Any:
        """The greedy env action of an intuitive distribution q [1, C] (preferred_action's rule)."""
        k = self._k
        if self.discrete:
            return int(preference.first_top(preference.action_probs(q, k.config_to_action))[0])
        signs = torch.zeros(q.shape[0], self.intuition.spec.n_actions, dtype=q.dtype)
        signs[:, k.box_dims] = preference.signs(preference.leaning(q, k.q_cols))
        s = signs[0].numpy()
        mid, half = (self.space.high + self.space.low) / 2, (self.space.high - self.space.low) / 2
        return (mid + s * half).astype(self.space.dtype)

    def _random(self) -> Any:
        if self.discrete:
            return int(self.rng.integers(self.space.n))
        return self.rng.uniform(self.space.low, self.space.high).astype(self.space.dtype)

    def act(self, obs: Any) -> Any:
        e = self.intuition.encode(torch.as_tensor(np.asarray(obs)[None]), torch.float64)[0]
        if not e.is_floating_point():  # hard evidence: one row
            row = int(e)
            self.visits[row] += 1
            return self._row_action[row] if self.keep[row] else self._random()
        m = e.numpy()
        self.visits += m
        kept = m * self.keep
        if kept.sum() <= 1e-12:
            return self._random()
        return self._from_q(torch.from_numpy(kept)[None] @ self.table)


class RandomPolicy:
    """A uniformly random policy with its own seeded generator."""

    def __init__(self, space: Any, seed: int):
        self.space = space
        self.space.seed(seed)

    def act(self, obs: Any) -> Any:
        return self.space.sample()


@dataclass(frozen=True)
class Returns:
    """Episode returns of one policy on seeds seed, seed + 1, ... and the steps they took."""

    returns: tuple[float, ...]
    steps: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns)) if self.returns else math.nan

    @property
    def std(self) -> float:
        return float(np.std(self.returns)) if self.returns else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "std": self.std, "episodes": len(self.returns),
                "steps": self.steps, "returns": list(self.returns)}


def paired_se(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of a_i - b_i over the common episodes (se 0 for one pair)."""
    n = min(len(a), len(b))
    d = np.asarray(a[:n], np.float64) - np.asarray(b[:n], np.float64)
    if n < 2:
        return (float(d.mean()) if n else math.nan), 0.0
    return float(d.mean()), float(d.std(ddof=1) / math.sqrt(n))


@dataclass
class ProbeSettings:
    """The probe's stopping rules (episode counts are per policy measured)."""

    min_episodes: int = 2
    max_episodes: int = 10
    # stop measuring once the standard error is this share of |teacher - random| (the scale),
    # or once the teacher is clearly no better than random
    rel_se: float = 0.05
    z: float = 2.0  # a difference counts when it exceeds z standard errors
    ablate: bool = False  # drop rows whose removal raises the return
    ablate_always: bool = False  # ablate even a teacher no better than random (a row gate)
    ablate_share: float = 0.01  # only rows holding at least this share of the teacher's steps
    max_ablations: int = 8
    # competence: the teacher must earn this share of the way from random to ``solved`` (the
    # task's solved return) to guide; None (or no solved return): only "better than random"
    competence: float | None = None
    solved: float | None = None

    def bar(self, random_mean: float) -> float | None:
        """The return a competent teacher reaches, given random's mean (None: no bar)."""
        if self.competence is None or self.solved is None or not math.isfinite(random_mean):
            return None
        return random_mean + self.competence * (self.solved - random_mean)


@dataclass
class Probe:
    """What the probe measured (``as_dict`` goes into result.json as ``intuition_probe``)."""

    seed: int
    teacher: Returns
    random: Returns
    ablations: dict[int, Returns] = field(default_factory=dict)
    dropped: tuple[int, ...] = ()
    pruned: Returns | None = None
    labels: tuple[str, ...] = ()
    competence: float | None = None  # the settings' share and solved return, where set
    solved: float | None = None

    @property
    def steps(self) -> int:
        parts = [self.teacher, self.random, *self.ablations.values()]
        return sum(r.steps for r in parts) + (self.pruned.steps if self.pruned else 0)

    @property
    def chosen(self) -> Returns:
        """The teacher the run is guided by: the pruned one where it earns more."""
        if self.pruned is not None and self.pruned.mean > self.teacher.mean:
            return self.pruned
        return self.teacher

    @property
    def rows_dropped(self) -> tuple[int, ...]:
        return self.dropped if self.chosen is self.pruned else ()

    @property
    def teacher_return(self) -> float:
        return self.chosen.mean

    def useful(self, z: float = ProbeSettings.z) -> bool:
        """The guiding teacher earns clearly more than random (on the same episode seeds)."""
        gain, se = paired_se(self.chosen.returns, self.random.returns)
        return bool(gain > z * se and gain > 0)

    @property
    def bar(self) -> float | None:
        """The return the guiding teacher must reach to guide (None: no competence test)."""
        return ProbeSettings(competence=self.competence, solved=self.solved).bar(self.random.mean)

    def competent(self, z: float = ProbeSettings.z) -> bool:
        """The guiding teacher reaches the bar: its mean less ``z`` standard errors of its own
        episodes is at least ``bar`` (True where there is no bar)."""
        bar = self.bar
        if bar is None:
            return True
        return _lower(self.chosen.returns, z) >= bar

    def as_dict(self) -> dict[str, Any]:
        def name(e):
            return (self.labels[e] if e < len(self.labels) else str(e))
        return {
            "seed": self.seed, "steps": self.steps,
            "intuition_return": self.teacher.mean, "random_return": self.random.mean,
            "teacher_return": self.teacher_return, "useful": self.useful(),
            "intuition": self.teacher.as_dict(), "random": self.random.as_dict(),
            "ablations": {name(e): r.as_dict() for e, r in self.ablations.items()},
            "dropped": [name(e) for e in self.dropped],
            "rows_dropped": [name(e) for e in self.rows_dropped],
            "pruned": self.pruned.as_dict() if self.pruned is not None else None,
            "competence": None if self.bar is None else {
                "share": self.competence, "solved": self.solved, "bar": self.bar,
                "teacher_lower": _lower(self.chosen.returns, ProbeSettings.z),
                "met": self.competent()},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], labels: Sequence[str]) -> Probe:
        index = {label: e for e, label in enumerate(labels)}
        def ret(r):
            return (Returns(tuple(r["returns"]), int(r["steps"])))
        comp = d.get("competence") or {}  # absent in probes made before the test existed
        return cls(int(d["seed"]), ret(d["intuition"]), ret(d["random"]),
                   {index[k]: ret(v) for k, v in d["ablations"].items()},
                   tuple(index[k] for k in d["dropped"]),
                   ret(d["pruned"]) if d.get("pruned") else None, tuple(labels),
                   comp.get("share"), comp.get("solved"))


def _mean_se(returns: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (se 0 for one episode; nan mean for none)."""
    a = np.asarray(returns, np.float64)
    if len(a) < 2:
        return (float(a.mean()) if len(a) else math.nan), 0.0
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(len(a)))


def _lower(returns: Sequence[float], z: float) -> float:
    """Mean less ``z`` standard errors."""
    mean, se = _mean_se(returns)
    return mean - z * se


def _measure(env: Any, act: Callable[[Any], Any], seed: int, n_max: int,
             done: Callable[[list[float]], bool]) -> Returns:
    """Episodes on seeds seed, seed + 1, ... until ``done(returns)`` or ``n_max`` of them."""
    returns: list[float] = []
    steps = 0
    while len(returns) < n_max and not (returns and done(returns)):
        ep = run_episode(env, act, seed + len(returns))
        returns.append(ep.total)
        steps += len(ep.rewards)
    return Returns(tuple(returns), steps)


def probe(intuition: Any, seed: int, settings: ProbeSettings | None = None,
          env_kwargs: dict[str, Any] | None = None, labels: Sequence[str] = ()) -> Probe:
    """Measure the intuition as a policy on ``gymnasium.make(intuition.env_id, **env_kwargs)``:
    the teacher and a random policy, paired on the same seeds until the standard error of
    their difference is ``rel_se`` of it (between ``min_episodes`` and ``max_episodes``);
    then each well-visited row dropped in turn, and the teacher without every row whose
    removal raised the return by more than ``z`` standard errors."""
    import gymnasium as gym

    s = settings or ProbeSettings()
    env = gym.make(intuition.env_id, **dict(env_kwargs or {}))
    try:
        return _probe(env, intuition, seed, s, tuple(labels))
    finally:
        env.close()


def _probe(env: Any, intuition: Any, seed: int, s: ProbeSettings,
           labels: tuple[str, ...]) -> Probe:
    rng = np.random.default_rng(seed)
    teacher = Teacher(intuition, env.action_space, rng=rng)
    rand = RandomPolicy(env.action_space, seed)
    t_ret: list[float] = []
    r_ret: list[float] = []
    t_steps = r_steps = 0
    while len(t_ret) < s.max_episodes:  # paired: teacher and random on the same seed
        ep = run_episode(env, teacher.act, seed + len(t_ret))
        t_ret.append(ep.total)
        t_steps += len(ep.rewards)
        ep = run_episode(env, rand.act, seed + len(r_ret))
        r_ret.append(ep.total)
        r_steps += len(ep.rewards)
        gain, se = paired_se(t_ret, r_ret)
        if len(t_ret) >= s.min_episodes and (se <= s.rel_se * abs(gain)
                                             or (len(t_ret) >= 3 and gain + s.z * se < 0)
                                             or (len(t_ret) >= 3 and _short(t_ret, r_ret, s))):
            break
    out = Probe(seed, Returns(tuple(t_ret), t_steps), Returns(tuple(r_ret), r_steps),
                labels=labels, competence=s.competence, solved=s.solved)
    if not s.ablate or not (s.ablate_always or out.useful(s.z)):
        return out
    # the scale of a return difference: teacher against random, or (a teacher no better
    # than random, ablated anyway) the spread of their returns
    scale = abs(out.teacher.mean - out.random.mean) or float(np.std([*t_ret, *r_ret])) or 1.0
    for e in _rows_to_ablate(intuition, teacher.visits, s):
        dropped = Teacher(intuition, env.action_space, drop=(e,), rng=rng)
        out.ablations[e] = _measure(env, dropped.act, seed, len(t_ret),
                                    _decided(t_ret, scale, s))
    out.dropped = tuple(e for e, r in out.ablations.items()
                        if _raises(r.returns, t_ret, scale, s))
    if out.dropped:
        pruned = Teacher(intuition, env.action_space, drop=out.dropped, rng=rng)
        out.pruned = _measure(env, pruned.act, seed, len(t_ret), lambda r: False)
    return out


def _short(t_ret: list[float], r_ret: list[float], s: ProbeSettings) -> bool:
    """The teacher clearly falls short of the competence bar: its mean plus ``z`` standard
    errors is below it (so more episodes would not make it guide)."""
    bar = s.bar(float(np.mean(r_ret)))
    if bar is None:
        return False
    mean, se = _mean_se(t_ret)
    return mean + s.z * se < bar


def _rows_to_ablate(intuition: Any, visits: np.ndarray, s: ProbeSettings) -> list[int]:
    """The rows with an opinion that held at least ``ablate_share`` of the teacher's steps,
    most visited first, at most ``max_ablations`` of them."""
    opinion = preference.of_intuition(intuition).opinion.numpy()
    share = visits / max(visits.sum(), 1e-12)
    rows = [e for e in np.argsort(-share, kind="stable")
            if opinion[e] and share[e] >= s.ablate_share]
    return [int(e) for e in rows[:s.max_ablations]]


def _decided(base: list[float], scale: float, s: ProbeSettings
             ) -> Callable[[list[float]], bool]:
    """Stop an ablation once its paired difference from the teacher is clear either way."""
    def done(returns: list[float]) -> bool:
        if len(returns) < s.min_episodes:
            return False
        gain, se = paired_se(returns, base)
        return se <= s.rel_se * scale or abs(gain) > s.z * se + s.rel_se * scale
    return done


def _raises(returns: Sequence[float], base: Sequence[float], scale: float,
            s: ProbeSettings) -> bool:
    gain, se = paired_se(returns, base)
    return bool(gain > s.z * se and gain > s.rel_se * scale)


__all__ = ["PROBE_SEED_TAG", "Probe", "ProbeSettings", "RandomPolicy", "Returns", "Teacher",
           "probe", "probe_seed"]
