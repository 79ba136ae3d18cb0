"""The one place an auxiliary loss (the intuition loss) enters PPO.

PPO knows nothing about intuitions: it accepts any object with the three methods of
:class:`AuxiliaryLoss`. The compiled intuition from ``shire_dsl.load`` (an
``IntuitionLoss``) satisfies it, and so does any small hand-written loss (the tests use one).

The cost model follows docs/design.md ("Where the cost goes"): whatever depends on the
observations alone is computed once per rollout by ``prepare``; per minibatch only the
policy side and the loss are computed, by ``loss``, on the *current* policy's output, so
the term is differentiable in the policy's parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import torch

from shire_dsl.guide.policy_output import PolicyOutput

# The training episodes whose mean return until_reward compares with R, unless the schedule
# says `over N episodes` (``until_reward:R:N``): one definition, the language's.
from shire_dsl.lang.model import UNTIL_REWARD_WINDOW

ScheduleKind = Literal["constant", "linear", "until_reward"]
SCHEDULE_KINDS: tuple[str, ...] = ("constant", "linear", "until_reward")


@runtime_checkable
class AuxiliaryLoss(Protocol):
    """An auxiliary loss PPO adds to its own, scaled by a coefficient λ(t).

    ``prepare(raw_obs)``
        Called ONCE per rollout on the whole buffer's RAW (un-normalised) observations:
        shape ``[N, obs_dim]`` float32 for ``Box`` observations, ``[N]`` int64 for
        ``Discrete`` ones. Returns per-sample rows ``[N, K]``: whatever the loss and the
        agreement need per sample that depends on the observations alone, so that a
        minibatch costs only the policy side. PPO indexes it with each minibatch's indices.
        ``raw_obs`` is a view of the rollout buffer: do not keep it past the call (the next
        rollout overwrites it); the returned tensor is PPO's to keep for the update.
    ``loss(rows, output)``
        ``rows[minibatch_idx]`` and the CURRENT policy's output for those observations (see
        :mod:`shire_dsl.guide.policy_output`): ``CategoricalOutput(log_probs [B, n], probs [B, n])``
        for ``Discrete`` actions, ``GaussianOutput(loc [B, D], scale [D])`` for ``Box``, both
        in the graph. Returns a differentiable scalar.
    ``agreement(rows, output)``
        Once per update, on the whole buffer's rows and the policy's output for it: a scalar
        in [0, 1], the share of samples where the policy's most likely action is one the
        intuition prefers, over the rows where the intuition is confident; nan if there are
        none. Logged, never differentiated.

    Optional attributes PPO reads when present (the compiled intuition carries them):
    ``coef: float``, ``schedule: str`` ("constant" | "linear" | "until_reward"),
    ``schedule_value: float | None`` and ``env_id: str``. Run-config values override them.

    Optional ``new_trust(kind, prior, rate, memory)``: a fresh per-evidence-row trust for one run
    (``shire_dsl.guide.trust.IntuitionTrust``), or None for a constant pull. PPO calls
    its ``step(rows, raw_obs, actions, advantages, output)`` once per rollout, after the
    advantages and before the update, with the rollout policy's output on the buffer; it
    returns the rows to train on (each sample's loss columns scaled by its trust). PPO
    logs ``mean()`` and ``values()`` (per row, named by ``labels``) and checkpoints
    ``state_dict()`` / ``load_state_dict()``.

    Optional ``loss_grad(rows, log_probs, probs, scale) -> (loss, d/d probs, d/d log_probs)``
    of ``scale`` times the loss (one gradient None), for ``Discrete`` actions, without a
    graph: PPO's closed-form head (``ppo/head.py``) adds it to its own gradient. Without it
    PPO takes ``loss`` through autograd (the same numbers, to the last bit).
    """

    def prepare(self, raw_obs: torch.Tensor) -> torch.Tensor: ...

    def loss(self, rows: torch.Tensor, output: PolicyOutput) -> torch.Tensor: ...

    def agreement(self, rows: torch.Tensor, output: PolicyOutput) -> torch.Tensor: ...


def parse_schedule(text: str) -> tuple[ScheduleKind, float | None, int | None]:
    """Parse ``constant``, ``linear:N`` or ``until_reward:R[:N]`` into (kind, value,
    window): the window is until_reward's N episodes (``UNTIL_REWARD_WINDOW`` if not
    given), None for the others. Raise ValueError with a hint."""
    name, sep, arg = text.strip().partition(":")
    name = name.strip()
    if name == "constant":
        if sep:
            raise ValueError(f"schedule 'constant' takes no value (got {text!r})")
        return "constant", None, None
    window = None
    if name == "until_reward":
        arg, _, episodes = arg.partition(":")
        window = _window(text, episodes) if episodes.strip() else UNTIL_REWARD_WINDOW
    if name not in ("linear", "until_reward"):
        raise ValueError(
            f"unknown schedule {text!r}; expected constant, linear:N or until_reward:R"
        )
    if not sep or not arg.strip():
        expected = "linear:N (steps)" if name == "linear" else "until_reward:R (reward)"
        raise ValueError(f"schedule {name!r} needs a value: {expected}")
    try:
        value = float(arg)
    except ValueError:
        raise ValueError(f"schedule {text!r}: {arg.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"schedule {text!r}: value must be finite")
    if name == "linear" and value <= 0:
        raise ValueError(f"schedule {text!r}: the number of steps must be > 0")
    return name, value, window  # type: ignore[return-value]


def _window(text: str, episodes: str) -> int:
    try:
        n = int(episodes)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"schedule {text!r}: the window {episodes.strip()!r} must be a whole "
                         "number of episodes >= 1, as in until_reward:200:10")
    return n


def format_schedule(kind: str, value: float | None, window: int | None = None) -> str:
    """Inverse of :func:`parse_schedule` (the default window is left out)."""
    if kind == "constant" or value is None:
        return kind
    shown = int(value) if kind == "linear" and float(value).is_integer() else value
    if kind == "until_reward" and window not in (None, UNTIL_REWARD_WINDOW):
        return f"{kind}:{shown}:{window}"
    return f"{kind}:{shown}"


@dataclass
class CoefSchedule:
    """λ(t): constant, linear decay to zero over N steps, or on until a reward is reached.

    ``until_reward`` switches the loss off for good (latched) the first time the mean
    return of the last ``window`` training episodes (``recent_mean``) reaches R. The
    default window is 10 (``UNTIL_REWARD_WINDOW``): the authors' released code averages
    100, but a pull that itself holds the policy a little below R keeps a 100-episode mean
    below R for good, while a 10-episode mean crosses R as soon as the policy can reach it.
    The latch is part of the checkpoint.
    """

    coef: float
    kind: ScheduleKind = "constant"
    value: float | None = None
    latched_off: bool = False
    window: int = UNTIL_REWARD_WINDOW

    def recent_mean(self, returns) -> float | None:
        """The mean of the last ``window`` of ``returns`` (finished training episodes, oldest
        first; all of them while fewer have finished); None before the first."""
        recent = list(returns)[-self.window:]
        return float(sum(recent) / len(recent)) if recent else None

    def __call__(self, step: int, recent_return_mean: float | None) -> float:
        if self.kind == "linear":
            assert self.value is not None
            return self.coef * max(0.0, 1.0 - step / self.value)
        if self.kind == "until_reward":
            assert self.value is not None
            if (
                not self.latched_off
                and recent_return_mean is not None
                and recent_return_mean >= self.value
            ):
                self.latched_off = True
            return 0.0 if self.latched_off else self.coef
        return self.coef
