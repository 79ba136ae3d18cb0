"""Per-evidence-row trust: let go of the intuition where the returns say it is wrong.

Every evidence row e (one combination of abstract states) carries a trust t_e in [0, 1]
that multiplies that row's loss term. It is learned from the rollouts, once per rollout,
with no gradient: the per-abstract-state analogue of the Q-filter of DDPG from
demonstrations (clone the teacher only where the critic agrees).

The rule, per rollout (``RowTrust.update``):

1. Advantages A_i are normalised over the rollout (mean 0, standard deviation 1).
2. In row e the intuition *prefers* a set of env actions P_e (Discrete: the actions whose
   action-level probability exceeds uniform, 1/n; Box: the sign of each dimension whose
   node leans either way). Sample i *follows* the intuition, f_i = 1, when its sampled
   action lies in P_e (Box: every leaning dimension has the preferred sign), and the
   rollout's policy followed it with probability pi_i = pi(P_e | s_i).
3. With x_i = f_i - pi_i, the least-squares slope of A on x,

       D_e = sum_i x_i A_i / sum_i x_i^2,

   estimates Q(s, follow) - Q(s, not follow) in row e (in units of the advantage's
   spread): since V(s) = pi Q_follow + (1 - pi) Q_not, a following sample's advantage is
   (1 - pi) D and a deviating one's is -pi D. Unlike a plain difference of the mean
   advantages of following and deviating samples, this is not fooled by a policy that
   deviates only where deviating is right, and samples the policy was sure about (x
   near 0) carry no weight instead of noise. Soft evidence weighs each sample by its
   membership of the row.
4. The sums are running sums over the whole run. When a row's information sum_i x_i^2
   exceeds ``memory``, every sum of that row is scaled down to it: old evidence is
   forgotten only as fast as new evidence replaces it. A policy that always follows
   the intuition (x = 0) therefore leaves the verdict where it was, instead of letting
   the row drift back to the prior (the "no-contrast trap": advantages compare an action
   with the policy's own average, so agreement alone is no evidence).
5. The verdict: t_e is the probability that following the intuition is the better choice
   in row e, Phi(rate * D_e / se_e) (se_e = sigma_e / sqrt(sum x^2), sigma_e the residual
   spread with ten pseudo-samples of unit variance, so that a handful of samples cannot
   look certain), blended with the prior by the evidence there is:

       t_e = (1 - w_e) * prior + w_e * Phi(rate * D_e / se_e),   w_e = I_e / (I_e + 10),

   I_e = sum x^2 over the whole run (not capped by ``memory``). No evidence keeps the
   prior; clear evidence either way decides; a gap that fades into the noise (as happens
   once the policy has learnt to act well there) leaves the row near one half, not back
   at the prior.

Rows where the intuition has no opinion (P_e empty or every action) keep the prior;
their loss term is zero or near zero anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.special import ndtr

from shire_dsl.guide import preference
from shire_dsl.guide.arrays import as_numpy
from shire_dsl.guide.policy_output import PolicyOutput
from shire_dsl.guide.preference import Preference
from shire_dsl.lang.model import TRUST_KINDS

# Pseudo-samples of unit variance in a row's residual variance (see RowTrust._compute).
VARIANCE_PRIOR = 10.0
# Information (sum x^2) at which a row's verdict and its prior weigh the same.
INFORMATION_PRIOR = 10.0
# ``gated``: below GATE_LOW standard errors a row keeps its prior; from GATE_HIGH on its
# verdict counts in full; linear in between.
GATE_LOW, GATE_HIGH = 1.0, 2.0


def _standardized(adv: np.ndarray) -> np.ndarray:
    """``(adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)`` by numpy's own steps (its mean and
    variance are these sums, in this order), without their Python layers and without taking
    ``adv - mean`` twice."""
    n = adv.shape[0]
    d = adv - np.add.reduce(adv) / n
    return d / (np.sqrt(np.add.reduce(d * d) / (n - 1)) + 1e-8)


def gate(z: np.ndarray) -> np.ndarray:
    """How far a row with evidence z (in standard errors) may leave its prior, in [0, 1]."""
    return np.clip((np.abs(z) - GATE_LOW) / (GATE_HIGH - GATE_LOW), 0.0, 1.0)


@dataclass(frozen=True)
class TrustSettings:
    """The estimator's parameters (see the module docstring); ``kind`` is one of TRUST_KINDS
    other than ``off``."""

    kind: str = "advantage"
    prior: float = 1.0  # the trust of a row with no evidence
    rate: float = 1.0  # sharpness: the verdict is Phi(rate * gap / standard error)
    memory: float = 1000.0  # cap on a row's information sum x^2 (about 4000 samples at pi = 0.5)
    # returns (guide/returns.py): drop the rows whose removal raises the greedy return; halve
    # a pull that has not improved the student's return by ``progress`` of |R_T - R_0| for
    # ``patience`` of the step budget (None: never).
    ablate: bool = False
    patience: float | None = 0.05
    progress: float = 0.05
    # returns: the share of the way from random's return to the task's solved return that
    # the teacher must earn to guide (None: any teacher clearly better than random guides);
    # 1, the teacher solves the task, chosen on tuning seeds (returns_tuning/TUNING.md)
    competence: float | None = 1.0

    def __post_init__(self) -> None:
        for name, lo, hi in (("prior", 0.0, 1.0), ("rate", 0.0, math.inf),
                             ("memory", 0.0, math.inf)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"trust {name} must be a finite number in [{lo:g}, {hi:g}], "
                                 f"got {v!r}")
        if self.patience is not None and not (math.isfinite(self.patience) and self.patience > 0):
            raise ValueError(f"trust patience must be a share of the step budget > 0, "
                             f"got {self.patience!r}")
        if self.competence is not None and not (isinstance(self.competence, int | float)
                                                and math.isfinite(self.competence)
                                                and self.competence >= 0):
            raise ValueError(f"trust competence must be a finite share >= 0 of the way from "
                             f"random to solved, got {self.competence!r}")
        if self.memory <= 0:
            raise ValueError(f"trust memory must be > 0, got {self.memory!r}")
        if self.kind not in TRUST_KINDS or self.kind == "off":
            raise ValueError(f"trust kind must be one of {', '.join(TRUST_KINDS[1:])}, "
                             f"got {self.kind!r}")


class RowTrust:
    """Running per-row evidence and the trust it gives (see the module docstring).

    ``update`` once per rollout; ``sample_weights(evidence)`` gives each sample's trust
    (its row's, or the membership-weighted mean for soft evidence) to scale its loss rows.

    The bookkeeping runs in numpy on the CPU: it is a few dozen operations on arrays of a
    rollout's length, once per rollout, where each torch call would cost several times its
    arithmetic (and an accelerator would only add transfers). Inputs may be torch tensors
    on any device; what comes back (``values()``, ``gap``, ``sample_weights``) is torch.
    """

    SUMS = ("n", "sxx", "sxy", "syy")

    def __init__(self, pref: Preference, settings: TrustSettings | None = None,
                 labels: tuple[str, ...] | None = None):
        self.preference = pref
        self.settings = settings or TrustSettings()
        E = pref.n_evidence
        self.labels = labels if labels is not None else tuple(str(e) for e in range(E))
        self._opinion = as_numpy(pref.opinion, np.float64)
        self._sums = np.zeros((len(self.SUMS), E))
        self.last_contrast: tuple[np.ndarray, np.ndarray] | None = None
        self._seen = np.zeros(E)
        self._opened = np.zeros(E)  # gated: the widest gate each row has reached (it latches)
        self.updates = 0
        self._t = np.full(E, self.settings.prior)
        self._values = torch.from_numpy(self._t)

    # ------------------------------------------------------------ evidence
    def update(self, evidence: torch.Tensor, actions: torch.Tensor, advantages: torch.Tensor,
               policy: PolicyOutput) -> None:
        """Add one rollout's evidence.

        ``evidence``: indices [N] (int64) or memberships [N, E] (soft states);
        ``actions``: the sampled env actions [N] (Discrete) or [N, D] (Box);
        ``advantages``: [N], as GAE gave them (normalised here);
        ``policy``: the rollout policy's output on those samples (``CategoricalOutput`` or
        ``GaussianOutput``).
        """
        soft = evidence.is_floating_point()
        adv = as_numpy(advantages, np.float64).reshape(-1)
        self.last_contrast = None
        if adv.size < 2:
            return
        adv = _standardized(adv)
        ev = as_numpy(evidence, np.float64) if soft else as_numpy(evidence).reshape(-1).astype(np.int64)
        f, pi = preference.follows(self.preference, ev, actions, policy)
        x = f - pi
        # this rollout's per-sample contrast and advantage (read by the per-sample kinds)
        self.last_contrast = ((ev * x).sum(1) if soft else x, adv)
        E = self._sums.shape[1]
        if soft:
            w = ev * self._opinion  # [N, E]
            wx = w * x
            new = np.stack([w.sum(0), (wx * x).sum(0), adv @ wx, np.square(adv) @ w])
        else:
            w = self._opinion[ev]
            wx = w * x
            new = np.empty((4, E))
            new[0], new[1] = np.bincount(ev, w, E), np.bincount(ev, wx * x, E)
            new[2], new[3] = np.bincount(ev, wx * adv, E), np.bincount(ev, w * np.square(adv), E)
        self._seen = self._seen + new[1]  # all the information ever seen (never forgotten)
        sums = self._sums + new
        info = sums[1]
        memory = self.settings.memory
        if (info > memory).any():
            sums = sums * np.where(info > memory, memory / np.maximum(info, 1e-300), 1.0)
        self._sums = sums
        self.updates += 1
        stats = self.row_stats()  # once: the gate and the verdict read the same numbers
        self._opened = np.maximum(self._opened, gate(self._z(stats)))
        self._set(self._compute(stats))

    def _set(self, t: np.ndarray) -> None:
        self._t = t
        self._values = torch.from_numpy(t)

    def row_stats(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per row: the gap D_e (0 without evidence), its standard error se_e, whether it
        has evidence, and the evidence weight w_e = I_e / (I_e + INFORMATION_PRIOR)."""
        n, sxx, sxy, syy = self._sums
        has = sxx > 1e-9
        sxx_safe = np.maximum(sxx, 1e-300)
        gap = np.where(has, sxy / sxx_safe, 0.0)
        # the residual variance, with VARIANCE_PRIOR pseudo-samples of unit variance (the
        # advantages are normalised) so that a handful of samples cannot look certain
        resid = (np.maximum(syy - gap * sxy, 0.0) + VARIANCE_PRIOR) / (n - 1.0 + VARIANCE_PRIOR)
        se = np.sqrt(resid) / np.sqrt(sxx_safe)
        return gap, se, has, self._seen / (self._seen + INFORMATION_PRIOR)

    def z(self) -> np.ndarray:
        """Per row, rate * D_e / se_e: the evidence in standard errors (0 without any)."""
        return self._z(self.row_stats())

    def _z(self, stats: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        gap, se, has, _ = stats
        return np.where(has, self.settings.rate * gap / se, 0.0)

    @property
    def opinion(self) -> np.ndarray:
        """Per row, 1.0 where the intuition has an opinion (prefers something, not everything),
        else 0.0 [E] (float64: it weighs each sample's evidence)."""
        return self._opinion

    @property
    def opened(self) -> np.ndarray:
        """Per row, the widest significance gate reached so far (``gated``; it never closes)."""
        return self._opened

    def _compute(self, stats: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
                 ) -> np.ndarray:
        s = self.settings
        stats = self.row_stats() if stats is None else stats
        w, z = stats[3], self._z(stats)
        if s.kind == "gated":  # leave the prior only as far as the evidence was significant
            w = w * self._opened
        return np.clip((1.0 - w) * s.prior + w * ndtr(z), 0.0, 1.0)

    # ------------------------------------------------------------ what it says
    def values(self) -> torch.Tensor:
        """t [E] (float64), one trust per evidence row."""
        return self._values

    @property
    def sums(self) -> torch.Tensor:
        """The running sums [4, E] (``SUMS``: n, sum x^2, sum x A, sum A^2), float64."""
        return torch.from_numpy(self._sums)

    @property
    def seen(self) -> torch.Tensor:
        """All the information sum x^2 ever seen per row [E] (never forgotten), float64."""
        return torch.from_numpy(self._seen)

    def gap(self) -> torch.Tensor:
        """D_e [E]: the estimated advantage of following the intuition (nan: no evidence)."""
        _, sxx, sxy, _ = self._sums
        has = sxx > 1e-9
        return torch.from_numpy(np.where(has, sxy / np.maximum(sxx, 1e-300), math.nan))

    def mean(self) -> float:
        """Mean trust over the rows where the intuition has an opinion (nan if none)."""
        op = self._opinion > 0
        return float(self._t[op].mean()) if op.any() else math.nan

    def sample_weights(self, evidence: torch.Tensor, dtype: torch.dtype = torch.float32
                       ) -> torch.Tensor:
        """Each sample's trust [N]: its row's, or the membership-weighted mean (soft)."""
        if evidence.is_floating_point():
            w = as_numpy(evidence, np.float64) @ self._t
        else:
            w = self._t[as_numpy(evidence).reshape(-1).astype(np.int64, copy=False)]
        return torch.from_numpy(w).to(device=evidence.device, dtype=dtype)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {"sums": self.sums.clone(), "seen": self.seen.clone(), "updates": self.updates,
                "settings": [self.settings.prior, self.settings.rate, self.settings.memory],
                "kind": self.settings.kind, "opened": torch.from_numpy(self._opened.copy())}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        sums = torch.as_tensor(state["sums"], dtype=torch.float64)
        if tuple(sums.shape) != self._sums.shape:
            raise ValueError(f"trust state has {sums.shape[1]} evidence rows; this intuition has "
                             f"{self._sums.shape[1]} (was the .intuit file changed?)")
        self._sums = sums.numpy().copy()
        self._seen = torch.as_tensor(state["seen"], dtype=torch.float64).numpy().copy()
        self.updates = int(state["updates"])
        if "opened" not in state:
            raise ValueError("trust state has no 'opened' gate (saved by a version before 0.1.0); "
                             "train the run again")
        self._opened = torch.as_tensor(state["opened"], dtype=torch.float64).numpy().copy()
        self._set(self._compute())


class IntuitionTrust:
    """Trust bound to one compiled intuition, for one training run (it holds that run's
    evidence; the intuition itself stays stateless and cacheable).

    Once per rollout, after the advantages are known, :meth:`step` adds the rollout's
    evidence and returns its rows with each sample's loss columns scaled by its trust.
    """

    def __init__(self, intuition: Any, settings: TrustSettings):
        self.intuition = intuition
        labels = tuple(intuition.ir.evidence_label(e) for e in range(intuition.ir.n_evidence))
        self.row_trust = RowTrust(preference.of_intuition(intuition), settings, labels)

    @property
    def settings(self) -> TrustSettings:
        return self.row_trust.settings

    @property
    def labels(self) -> tuple[str, ...]:
        return self.row_trust.labels

    def values(self) -> torch.Tensor:
        """t [E] (float64), one per evidence row, in the intuition's evidence order."""
        return self.row_trust.values()

    def mean(self) -> float:
        return self.row_trust.mean()

    def step(self, rows: torch.Tensor, raw_obs: Any, actions: torch.Tensor,
             advantages: torch.Tensor, output: PolicyOutput) -> torch.Tensor:
        """Update from one rollout (raw observations, sampled actions, GAE advantages, the
        rollout policy's output on those samples); return ``rows`` scaled by trust."""
        with torch.no_grad():
            evidence = self.intuition.encode(raw_obs, torch.float64)
            self.row_trust.update(evidence, actions, advantages, output)
            weight = self.row_trust.sample_weights(evidence, rows.dtype).to(rows.device)
            return self.intuition.scale_rows(rows, weight)

    def state_dict(self) -> dict[str, Any]:
        return self.row_trust.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.row_trust.load_state_dict(state)

