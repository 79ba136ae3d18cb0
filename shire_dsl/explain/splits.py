"""Split statistics for ``shire explain --suggest``: each sample labelled by whether following
the intuition helped, the values a row could be split on, the best split of a row and how
sure it is (the method: :mod:`shire_dsl.explain.suggest`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.stats import binomtest

from shire_dsl.compiler import reference, runtime
from shire_dsl.explain.provenance import DISTRUSTED
from shire_dsl.explain.rollout import Rollout
from shire_dsl.explain.wording import share_of
from shire_dsl.guide import preference

# A side of a split holds at least this many samples, and this share of the row's.
MIN_SIDE = 30


MIN_SIDE_SHARE = 0.05


# Quantile levels of a value within a row tried as thresholds.
LEVELS = np.linspace(0.04, 0.96, 47)


# Bootstrap resamples of the episodes, and what makes a split convincing.
BOOTSTRAP = 200


SURE = 0.95


STABLE = 0.5


AGREE = 0.8  # a refit agrees with a split when it puts this share of the samples on its sides


@dataclass
class Labelled:
    """Per sample: its evidence row, x = f - pi (followed minus the policy's probability of
    following) and the normalised advantage; ``opinion`` per row."""

    row: np.ndarray
    x: np.ndarray
    adv: np.ndarray
    opinion: np.ndarray


def label(intuition: Any, rollout: Rollout) -> Labelled:
    """Each sample's row and follow contrast, by the follow test trust judges by
    (``preference.follows``, so there is one definition). Soft evidence: the sample's most
    likely row."""
    obs = torch.as_tensor(rollout.obs)
    evidence = intuition.encode(obs, torch.float64)
    if evidence.is_floating_point():
        evidence = evidence.argmax(-1)
    rows = evidence.cpu().numpy().astype(np.int64)
    pref = preference.of_intuition(intuition)
    f, pi = preference.follows(pref, rows, torch.as_tensor(rollout.actions), rollout.output)
    a = rollout.advantages.astype(np.float64)
    a = (a - a.mean()) / (a.std(ddof=1) + 1e-8) if a.size > 1 else a * 0.0
    opinion = pref.opinion.cpu().numpy().astype(bool)
    return Labelled(rows, np.asarray(f, np.float64) - pi, a, opinion)


def _kernel_values(intuition: Any, obs: np.ndarray) -> dict[str, np.ndarray]:
    """The observations and numeric lets the compiled kernel computes (those the net uses)."""
    kernel = intuition.kernel
    convert = runtime.box_obs if intuition.checked.env.obs_kind == "box" else runtime.discrete_obs
    x, dt = convert(torch.as_tensor(obs), kernel.OBS_N, kernel.ENV_ID, torch.float64)
    out = {}
    computed = kernel.encode.values(x, dt)
    for m in kernel.VALUES:
        if m.kind in ("observation", "let") and m.numeric:
            v = computed[m.ident]
            arr = v.double().cpu().numpy() if isinstance(v, torch.Tensor) else np.float64(v)
            out[m.name] = np.array(np.broadcast_to(arr, (obs.shape[0],)), np.float64)
    return out


def values(intuition: Any, obs: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    """(name, "observation" | "let", value [N]) for every numeric observation and let the
    file declares, as the compiled kernel computes them; those the net does not use (the
    kernel leaves them out) through the reference evaluator, the kernel's specification.
    Values constant over the samples are left out."""
    checked = intuition.checked
    names = [(o.name, "observation") for o in checked.observations]
    names += [(v.name, "let") for v in checked.lets if v.type == "number"]
    obs = np.asarray(obs)
    have = _kernel_values(intuition, obs)
    missing = [n for n, _ in names if n not in have]
    if missing:
        rows = [obs[i].tolist() if obs.ndim > 1 else int(obs[i]) for i in range(obs.shape[0])]
        envs = [reference.encode_sample(checked, o).env for o in rows]
        have.update({n: np.array([e[n] for e in envs], np.float64) for n in missing})
    return [(n, kind, have[n]) for n, kind in names if np.ptp(have[n]) > 0]


def candidates(v: np.ndarray) -> np.ndarray:
    """Thresholds tried on one value: its quantiles, rounded to three significant digits
    of the value's spread (so that a value near zero is cut at 0, not at 2e-8)."""
    finite = v[np.isfinite(v)]
    if finite.size == 0:
        return np.zeros(0)
    q = np.quantile(finite, LEVELS)
    spread = float(q[-1] - q[0]) or float(np.ptp(finite))
    if spread <= 0:
        return np.zeros(0)
    decimals = 2 - math.floor(math.log10(spread))
    q = np.unique(np.round(q, decimals)) + 0.0  # + 0.0: no -0
    return q[(q > finite.min()) & (q <= finite.max())]


def _scan(v: np.ndarray, x: np.ndarray, a: np.ndarray, cand: np.ndarray, min_side: int
          ) -> tuple[float, int]:
    """Best (gain, candidate index) of one value; gain -inf when no candidate qualifies."""
    if cand.size == 0:
        return -math.inf, -1
    order = np.argsort(v, kind="stable")
    vs = v[order]
    cxy = np.concatenate([[0.0], np.cumsum((x * a)[order])])
    cxx = np.concatenate([[0.0], np.cumsum((x * x)[order])])
    pos = np.searchsorted(vs, cand, side="left")  # samples below t: state one of threshold()
    n = v.shape[0]
    bxy, bxx = cxy[pos], cxx[pos]
    axy, axx = cxy[-1] - bxy, cxx[-1] - bxx
    ok = (pos >= min_side) & (n - pos >= min_side) & (bxx > 1e-6) & (axx > 1e-6)
    ok &= np.sign(bxy) * np.sign(axy) < 0  # the sides must disagree
    gain = np.where(ok, np.abs(bxy) + np.abs(axy) - abs(cxy[-1]), -math.inf)
    k = int(np.argmax(gain))
    return float(gain[k]), k


def best_split(vals: list[np.ndarray], cands: list[np.ndarray], x: np.ndarray, a: np.ndarray,
               min_side: int) -> tuple[int, float, float]:
    """(value index, threshold, gain) of the best split over all values; index -1 if none."""
    best = (-1, math.nan, -math.inf)
    for j, (v, c) in enumerate(zip(vals, cands, strict=True)):
        gain, k = _scan(v, x, a, c, min_side)
        if gain > best[2]:
            best = (j, float(c[k]), gain)
    return best


@dataclass(frozen=True)
class Side:
    """One side of a split: its samples, the advantage of following there (D, in units of
    the advantage's std), the share of samples labelled helped, and the sign test's p."""

    n: int
    gap: float
    helped: float
    p_sign: float


def side(x: np.ndarray, a: np.ndarray) -> Side:
    y = x * a
    sxx = float(x @ x)
    up, down = int((y > 0).sum()), int((y < 0).sum())
    p = binomtest(up, up + down).pvalue if up + down else 1.0
    return Side(int(x.shape[0]), float(y.sum() / sxx) if sxx > 1e-12 else math.nan,
                up / (up + down) if up + down else math.nan, float(p))


@dataclass
class RowSuggestion:
    """What the rollout says about one evidence row, and the split it suggests."""

    row: int
    names: tuple[str, ...]  # the row's states, one per abstract state
    trust: float | None  # the run's final trust in it (trust.csv), if it had trust
    samples: int
    gap: float  # D over the whole row
    gain: float = math.nan  # the split's score (see the module docstring)
    value: str | None = None  # the split: which value, of which kind, at which threshold
    kind: str | None = None
    threshold: float | None = None
    below: Side | None = None
    above: Side | None = None
    keep: float = math.nan  # share of resamples in which both sides keep their signs
    stable: float = math.nan  # share of resamples whose refit split agrees with this one
    same: float = math.nan  # share of resamples whose refit splits on the same value
    resamples: int = 0  # how many bootstrap resamples those shares are of
    band: tuple[float, float] | None = None  # 5-95 % of those refits' thresholds
    convincing: bool = False
    why: str = ""  # when not convincing: why not
    text: str | None = None  # ready-to-paste .intuit lines (convincing splits only)
    skipped: list[str] = field(default_factory=list)  # action nodes the split cannot reach
    refined: str | None = field(default=None, repr=False)  # the whole file, split applied

    @property
    def label(self) -> str:
        return "(" + ", ".join(self.names) + ")"

    @property
    def distrusted(self) -> bool:
        return self.trust is not None and self.trust < DISTRUSTED

    def as_dict(self) -> dict[str, Any]:
        keys = ("row", "trust", "samples", "gap", "gain", "value", "kind", "threshold", "keep",
                "stable", "same", "resamples", "convincing", "why", "text", "skipped")
        out = {k: getattr(self, k) for k in keys}
        out.update(states=list(self.names), distrusted=self.distrusted,
                   band=None if self.band is None else list(self.band),
                   below=None if self.below is None else vars(self.below),
                   above=None if self.above is None else vars(self.above))
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in out.items()}


def _bootstrap(vals: list[np.ndarray], cands: list[np.ndarray], lab: tuple[np.ndarray, ...],
               split: tuple[int, float], min_side: int, rng: np.random.Generator, n: int
               ) -> tuple[float, float, float, tuple[float, float] | None]:
    """Resample the row's episodes ``n`` times. Returns the shares of resamples in which
    both sides of the split keep their signs, in which the refit best split (on any value)
    agrees with it (the same side helps, for at least AGREE of the samples), and in which
    it is on the same value; and the 5-95 % band of those same-value refits' thresholds."""
    x, a, ep = lab
    j, t = split
    below = vals[j] < t
    signs = np.sign(x[below] @ a[below]), np.sign(x[~below] @ a[~below])
    groups = [np.flatnonzero(ep == e) for e in np.unique(ep)]
    keep, agree, same, ts = 0, 0, 0, []
    for _ in range(n):
        idx = np.concatenate([groups[g] for g in rng.integers(0, len(groups), len(groups))])
        xb, ab, bb = x[idx], a[idx], below[idx]
        keep += int(np.sign(xb[bb] @ ab[bb]) == signs[0] and np.sign(xb[~bb] @ ab[~bb]) == signs[1])
        jj, tt, _ = best_split([v[idx] for v in vals], cands, xb, ab, min_side)
        if jj < 0:
            continue
        part = vals[jj][idx] < tt
        overlap = float(np.mean(part == bb))
        if np.sign(xb[part] @ ab[part]) != signs[0]:
            overlap = 1.0 - overlap  # the refit's helped side is its upper one
        agree += int(overlap >= AGREE)
        if jj == j:
            same += 1
            ts.append(tt)
    band = (float(np.quantile(ts, 0.05)), float(np.quantile(ts, 0.95))) if ts else None
    return keep / n, agree / n, same / n, band


def analyse_row(e: int, names: tuple[str, ...], trust: float | None, lab: Labelled,
                vals: list[tuple[str, str, np.ndarray]], episode: np.ndarray,
                rng: np.random.Generator, bootstrap: int = BOOTSTRAP) -> RowSuggestion:
    """The best split of row ``e`` and how sure it is (see the module docstring)."""
    m = lab.row == e
    x, a, ep = lab.x[m], lab.adv[m], episode[m]
    whole = side(x, a)
    out = RowSuggestion(e, names, trust, int(m.sum()), whole.gap)
    min_side = max(MIN_SIDE, math.ceil(MIN_SIDE_SHARE * out.samples))
    if out.samples < 2 * min_side:
        out.why = f"too few samples ({out.samples}; a split needs {min_side} on each side)"
        return out
    row_vals = [v[m] for _, _, v in vals]
    cands = [candidates(v) for v in row_vals]
    j, t, out.gain = best_split(row_vals, cands, x, a, min_side)
    if j < 0:
        out.why = ("following " + ("helped" if whole.gap > 0 else "hurt") + " on both sides of "
                   "every threshold tried: no value separates where it helps from where it hurts")
        return out
    below = row_vals[j] < t
    out.value, out.kind, out.threshold = vals[j][0], vals[j][1], t
    out.below, out.above = side(x[below], a[below]), side(x[~below], a[~below])
    out.keep, out.stable, out.same, out.band = _bootstrap(row_vals, cands, (x, a, ep), (j, t),
                                                          min_side, rng, bootstrap)
    out.resamples = bootstrap
    out.convincing = out.keep >= SURE and out.stable >= STABLE
    if not out.convincing:
        out.why = (f"both sides keep their signs in only {share_of(out.keep, bootstrap)} resamples "
                   f"(needs {SURE:.0%})" if out.keep < SURE else
                   f"the refit agrees with the split in only {share_of(out.stable, bootstrap)} "
                   f"resamples (needs {STABLE:.0%})")
    return out
