"""``shire explain RUN --suggest``: where in a row the intuition is right, and where wrong.

A row of the intuition (one combination of abstract states) is often right in part of its
states and wrong in the rest. This module finds, for each such row, the observation
component or ``let`` value and the threshold that best separates the two parts, and
writes the refinement as ``.intuit`` text: a new two-state ``state`` and, in each node
that holds the row, two rows in its place (the row as it was where following it helped,
no opinion where it hurt).

How the samples are labelled, without the run's own trust:

1. The run's policy is rolled out, sampling its actions (a greedy policy never deviates,
   and without deviations there is nothing to compare), for ``episodes`` episodes from
   ``seed``. GAE advantages A come from the run's value function with its gamma and
   lambda (rewards scaled as the run scaled them; a truncated episode bootstraps from V of
   its final observation, as the trainer does), normalised to mean 0 and std 1.
2. Sample i *follows* the intuition, f_i = 1, when its action is one the row prefers, and
   the policy followed with probability pi_i; both by the guide's one rule
   (:mod:`shire_dsl.guide.trust`: ``Preference`` and the trust's follow test). The sample
   is labelled helped or hurt by the sign of y_i = (f_i - pi_i) A_i.
3. On a side s of a split the advantage of following is the least-squares slope of A on
   x = f - pi, D_s = sum x A / sum x^2 (the trust's estimator, per side). A split is scored
   by the signed advantage it recovers: |sum_below y| + |sum_above y| - |sum_row y|, what
   following the row only on the side where it helps gains over following it everywhere
   or nowhere. It is positive only where the sides disagree (D below and D above of
   opposite signs), and largest where the verdict flips: a split on which following hurts
   on both sides gives the author nothing to write, and a least-squares score would put
   the threshold of a gradual trend at its median instead of where it crosses zero.
4. Candidate thresholds are quantiles of each value within the row, rounded to three
   significant digits of the value's spread, so that the counts printed are those of the
   threshold printed.
5. How sure: the episodes are resampled with replacement (``bootstrap`` times, seeded);
   each resample refits the best split and re-measures both sides at the chosen
   threshold. A split is *convincing* when in at least 95 % of the resamples the two
   sides keep their signs, and in at least half the refit agrees with it: the same side
   helps for at least 80 % of the samples (on whichever value: lets are often close
   kin of the observations they are made of, and either names the split). Each side
   also gets a sign test of helped against hurt samples (it ignores that samples within
   an episode are correlated: the bootstrap does not).

Values are every observation and numeric ``let`` the file declares, as the compiled
kernel computes them, or, for those the net does not use (the kernel leaves them out), the
reference evaluator (:mod:`shire_dsl.compiler.reference`): nothing here re-evaluates the
language.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import binomtest

from shire_dsl.compiler import reference, runtime
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from shire_dsl.guide.trust import IntuitionTrust, TrustSettings
from shire_dsl.lang import ast
from shire_dsl.lang.errors import Span
from shire_dsl.lang.format import format_tree
from shire_dsl.lang.parser import parse_with_comments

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
# Below this final trust (trust.csv) a row counts as distrusted (explain's OVERRULED).
DISTRUSTED = 0.5
_SYNTHETIC = Span(0, 0, 0, 0)  # new lines carry no source line: no comment attaches to them


# ---------------------------------------------------------------- the rollout


@dataclass
class Rollout:
    """Samples of the run's stochastic policy: raw observations, the actions taken (as the
    trainer stores them: Box actions before clipping), GAE advantages, each sample's
    episode, and the policy's output on every observation."""

    obs: np.ndarray
    actions: np.ndarray
    advantages: np.ndarray
    episode: np.ndarray
    output: CategoricalOutput | GaussianOutput
    returns: list[float] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(self.advantages.shape[0])


def _sample_action(agent: Any, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action of the stochastic policy, drawn with ``rng`` (numpy, so it is seeded)."""
    dist = agent.distribution(np.asarray(obs)[None])
    if isinstance(dist, torch.distributions.Categorical):
        p = dist.probs[0].double().numpy()
        return np.asarray(rng.choice(p.shape[0], p=p / p.sum()))
    loc, scale = dist.loc[0].double().numpy(), dist.scale[0].double().numpy()
    return loc + scale * rng.standard_normal(loc.shape)


def _reward_scale(run_dir: Path, config: Any) -> tuple[float, float]:
    """What the trainer divided rewards by (the saved return std), and its clip."""
    if not config.normalize_reward:
        return 1.0, math.inf
    from shire_dsl.io import runlog

    state = runlog.load_checkpoint(run_dir / runlog.CHECKPOINT_FILE)["reward_norm"]
    return math.sqrt(float(np.asarray(state["var"])) + 1e-8), float(config.reward_clip)


def _gae(rewards: np.ndarray, values: np.ndarray, last: float, gamma: float,
         lam: float) -> np.ndarray:
    """GAE of one finished episode; ``last`` is V of what follows its last step (0 if the
    episode terminated)."""
    adv = np.zeros_like(values)
    gae, next_v = 0.0, last
    for t in range(len(values) - 1, -1, -1):
        gae = rewards[t] + gamma * next_v - values[t] + gamma * lam * gae
        adv[t] = gae
        next_v = values[t]
    return adv


def _episode(env: Any, agent: Any, rng: np.random.Generator, seed: int, scale: tuple[float, float]
             ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, float]:
    """Observations, actions, GAE advantages and the return of one episode."""
    c = agent.config
    obs, _ = env.reset(seed=seed)
    seen, acts, rewards, final = [], [], [], None
    box = not agent.space.discrete_actions
    while True:
        seen.append(np.array(obs, copy=True))
        a = _sample_action(agent, obs, rng)
        acts.append(a)
        step = np.clip(a, agent.space.act_low, agent.space.act_high) if box else int(a)
        obs, reward, term, trunc, _ = env.step(step)
        rewards.append(float(reward))
        if term or trunc:
            final = None if term else np.array(obs, copy=True)
            break
    total = float(sum(rewards))
    r = np.clip(np.asarray(rewards) / scale[0], -scale[1], scale[1])
    values = agent.value(np.stack(seen)).double().numpy()
    last = 0.0 if final is None else float(agent.value(final[None])[0])
    return seen, acts, _gae(r, values, last, c.gamma, c.gae_lambda), total


def collect(run_dir: str | Path, agent: Any, episodes: int, seed: int) -> Rollout:
    """Roll out ``agent`` (the run's, ``load_agent(run_dir)``) for ``episodes`` episodes,
    episode k on env seed ``seed + k``, actions drawn from a generator seeded by ``seed``."""
    import gymnasium as gym

    config = agent.config
    env = gym.make(config.env_id, **dict(config.env_kwargs or {}))
    rng = np.random.default_rng(seed)
    scale = _reward_scale(Path(run_dir), config)
    obs, acts, adv, ep, returns = [], [], [], [], []
    try:
        for k in range(episodes):
            o, a, g, total = _episode(env, agent, rng, seed + k, scale)
            obs += o
            acts += a
            adv.append(g)
            ep.append(np.full(len(o), k))
            returns.append(total)
    finally:
        env.close()
    x = np.stack(obs)
    from shire_dsl.guide.policy_output import from_distribution

    return Rollout(x, np.stack(acts), np.concatenate(adv), np.concatenate(ep),
                   from_distribution(agent.distribution(x)), returns)


# ---------------------------------------------------------------- labels and values


@dataclass
class Labelled:
    """Per sample: its evidence row, x = f - pi (followed minus the policy's probability of
    following) and the normalised advantage; ``opinion`` per row."""

    row: np.ndarray
    x: np.ndarray
    adv: np.ndarray
    opinion: np.ndarray


def label(intuition: Any, rollout: Rollout) -> Labelled:
    """Each sample's row and follow contrast, by the guide's preferred-action rule (the
    trust's own follow test, so there is one definition). Soft evidence: the sample's
    most likely row."""
    obs = torch.as_tensor(rollout.obs)
    evidence = intuition.encode(obs, torch.float64)
    if evidence.is_floating_point():
        evidence = evidence.argmax(-1)
    rows = evidence.cpu().numpy().astype(np.int64)
    judge = IntuitionTrust(intuition, TrustSettings()).trust
    f, pi = judge._follow(rows, torch.as_tensor(rollout.actions), rollout.output, False)
    a = rollout.advantages.astype(np.float64)
    a = (a - a.mean()) / (a.std(ddof=1) + 1e-8) if a.size > 1 else a * 0.0
    opinion = judge.preference.opinion.cpu().numpy().astype(bool)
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


# ---------------------------------------------------------------- the split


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


# ---------------------------------------------------------------- one row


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
        out.why = (f"both sides keep their signs in only {_of(out.keep, bootstrap)} resamples "
                   f"(needs {SURE:.0%})" if out.keep < SURE else
                   f"the refit agrees with the split in only {_of(out.stable, bootstrap)} "
                   f"resamples (needs {STABLE:.0%})")
    return out


# ---------------------------------------------------------------- the .intuit text


def _number(v: float) -> ast.Expr:
    text = np.format_float_positional(abs(v), trim="-")
    num = ast.Number(abs(v), text, _SYNTHETIC)
    return ast.Unary("-", num, _SYNTHETIC) if v < 0 else num


def _uniform(k: int) -> tuple[ast.Expr, ...]:
    """k equal probabilities, as short as they can be written exactly (0.5, or 1 / 3)."""
    text = repr(1.0 / k)
    if len(text) <= 6:
        return tuple(ast.Number(1.0 / k, text, _SYNTHETIC) for _ in range(k))
    one, kk = ast.Number(1.0, "1", _SYNTHETIC), ast.Number(float(k), str(k), _SYNTHETIC)
    return tuple(ast.Binary("/", one, kk, _SYNTHETIC) for _ in range(k))


def _fresh(tree: ast.IntuitionFile, base: str) -> str:
    """``base``, or ``base_2``, ``base_3``...: a name the file does not use yet."""
    used: set[str] = set()
    for item in tree.items:
        if isinstance(item, ast.ObserveIndex):
            used |= {b.name.name for b in item.bindings}
        elif isinstance(item, ast.ObserveDecode):
            used |= {n.name for n in item.names}
        elif isinstance(item, ast.Let | ast.StateDecl | ast.NodeDecl):
            used.add(item.name.name)
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    return name


def _applied_row(item: ast.NodeDecl, key: tuple[str, ...], line: int) -> ast.Row:
    """The row of ``item`` that supplies ``key`` (the checker's ``row_lines`` says on which
    line; of the rows on it, the matching one with the most named states)."""
    def matches(r: ast.Row) -> bool:
        return r.key is None or all(k.name in ("_", s) for k, s in zip(r.key, key, strict=True))

    rows = [r for r in item.rows if r.span.line == line and matches(r)]
    return max(rows, key=lambda r: -1 if r.key is None else sum(k.name != "_" for k in r.key))


def _split_node(checked: Any, item: ast.NodeDecl, state_of: dict[str, str], new: str,
                helped_below: bool) -> ast.NodeDecl | None:
    """``item`` with ``new`` as its last parent: its rows as they were for either state of
    ``new`` (``_``), and for the split row the row's distribution on the side where
    following helped and a uniform one on the other. None: the node says nothing in the
    row (uniform there). The caller makes sure that its parents are the row's states."""
    node = checked.node(item.name.name)
    key = tuple(state_of[p.name] for p in item.parents)
    r = checked.row_index(node.name, {p.name: checked.state(p.name).states.index(s)
                                      for p, s in zip(item.parents, key, strict=True)})
    probs = node.table[r]
    if max(probs) - min(probs) < 1e-9:
        return None
    src = _applied_row(item, key, node.row_lines[r])
    wild = ast.Ident("_", _SYNTHETIC)
    ids = tuple(ast.Ident(s, _SYNTHETIC) for s in key)
    sides = (ast.Ident("below", _SYNTHETIC), ast.Ident("above", _SYNTHETIC))
    keep, flat = src.probs, _uniform(len(item.states))
    new_rows = tuple(ast.Row((*ids, s), p, _SYNTHETIC)
                     for s, p in zip(sides, (keep, flat) if helped_below else (flat, keep),
                                     strict=True))
    rows: list[ast.Row] = []
    exact = src.key is not None and all(k.name != "_" for k in src.key)
    for row in item.rows:
        if row is src and exact:  # wholly replaced by the two new rows
            rows += new_rows
            continue
        rows.append(row if row.key is None else replace(row, key=(*row.key, wild)))
        if row is src:
            rows += new_rows
    return replace(item, parents=(*item.parents, ast.Ident(new, _SYNTHETIC)), rows=tuple(rows))


def refine_source(checked: Any, s: RowSuggestion) -> tuple[str, str, list[str], list[str]]:
    """The file's text with suggestion ``s`` applied (canonical: ``shire fmt`` leaves it as it
    is), the new state's name, the nodes that changed, and the action nodes left alone
    because they read another node or only some of the row's states (splitting those
    would reach other rows too)."""
    tree, comments = parse_with_comments(checked.source, checked.file)
    state_of = dict(zip([st.name for st in checked.states], s.names, strict=True))
    new = _fresh(tree, f"{s.value}_side")
    helped_below = s.below is not None and s.below.gap > 0
    items, changed, skipped, last_state = list(tree.items), [], [], -1
    for i, item in enumerate(items):
        if isinstance(item, ast.StateDecl):
            last_state = i
        elif isinstance(item, ast.NodeDecl) and item.name.name in checked.action_nodes:
            if sorted(p.name for p in item.parents) != sorted(state_of):
                if item.parents:
                    skipped.append(item.name.name)
                continue
            split = _split_node(checked, item, state_of, new, helped_below)
            if split is not None:
                items[i] = split
                changed.append(item.name.name)
    decl = ast.StateDecl(ast.Ident(new, _SYNTHETIC),
                         (ast.Ident("below", _SYNTHETIC), ast.Ident("above", _SYNTHETIC)),
                         ast.Threshold(ast.Name(s.value, _SYNTHETIC), _number(s.threshold),
                                       _SYNTHETIC), None, _SYNTHETIC)
    items.insert(last_state + 1, decl)
    text = format_tree(replace(tree, items=tuple(items)), checked.source, comments)
    return text, new, changed, skipped


def snippet(text: str, state: str, nodes: list[str]) -> str:
    """The lines of ``text`` to paste: the new state's line and the changed nodes' blocks."""
    lines = text.splitlines()
    out = [ln for ln in lines if ln.strip().startswith(f"state {state} ")]
    for name in nodes:
        start = next(i for i, ln in enumerate(lines) if ln.strip().startswith(f"node {name} "))
        indent = lines[start][: len(lines[start]) - len(lines[start].lstrip())]
        end = next(i for i in range(start + 1, len(lines)) if lines[i] == indent + "}")
        out += ["", *lines[start:end + 1]]
    return "\n".join(out)


# ---------------------------------------------------------------- a run


@dataclass
class Suggestions:
    run_dir: str
    intuition_file: str
    env_id: str
    episodes: int
    seed: int
    samples: int
    mean_return: float
    gamma: float
    gae_lambda: float
    rows: list[RowSuggestion]
    quiet: list[RowSuggestion]  # rows analysed that are trusted and show no convincing flip
    refined: str | None = None  # the file with the best convincing suggestion applied (``best``)

    @property
    def best(self) -> RowSuggestion | None:
        sure = [r for r in self.rows if r.convincing and r.refined is not None]
        return max(sure, key=lambda r: (r.distrusted, r.gain)) if sure else None

    def as_dict(self) -> dict[str, Any]:
        head = {k: getattr(self, k) for k in ("run_dir", "intuition_file", "env_id", "episodes",
                                              "seed", "samples", "mean_return", "gamma",
                                              "gae_lambda")}
        return {**head, "rows": [r.as_dict() for r in self.rows],
                "quiet": [r.as_dict() for r in self.quiet]}


def suggest_run(run_dir: str | Path, episodes: int = 20, seed: int | None = None,
                intuition_path: str | Path | None = None, bootstrap: int = BOOTSTRAP,
                env_kwargs: dict[str, Any] | None = None) -> Suggestions:
    """Roll out the run's policy and find, row by row, where following the intuition helped
    and where it hurt (see the module docstring). The intuition: ``intuition_path``, else
    the one ``report.scoring_intuitions`` picks (the run's own, or the shipped default).
    ``seed``: of the first episode (default: the run's final evaluation's seed)."""
    import shire_dsl
    from shire_dsl.explain.report import OWN, evidence_names, final_trust, scoring_intuitions
    from shire_dsl.ppo import load_agent
    from shire_dsl.ppo.evaluate import default_rollout_seed

    agent = load_agent(run_dir, env_kwargs)  # env_kwargs: laid over the run's own
    if seed is None:
        seed = default_rollout_seed(agent.config.seed)
    path, why = scoring_intuitions([run_dir], intuition_path)[0]
    intuition = shire_dsl.load(path, env_kwargs=agent.config.env_kwargs)
    if intuition.env_id != agent.config.env_id:
        raise ValueError(f"{path} is for {intuition.env_id}, but the run trained "
                         f"{agent.config.env_id}")
    rollout = collect(run_dir, agent, episodes, seed)
    lab = label(intuition, rollout)
    vals = values(intuition, rollout.obs)
    names = evidence_names(intuition.checked)
    # the run's trust speaks of this intuition only if the run trained with it
    trust = (final_trust(run_dir, len(names)) if why == OWN else None) or [None] * len(names)
    rng = np.random.default_rng(seed)
    rows, quiet = [], []
    for e, combo in enumerate(names):
        if not lab.opinion[e] or not (lab.row == e).any():
            continue
        r = analyse_row(e, combo, trust[e], lab, vals, rollout.episode, rng, bootstrap)
        (rows if r.distrusted or r.convincing else quiet).append(r)
    out = Suggestions(str(run_dir), str(intuition.checked.file), agent.config.env_id, episodes,
                      seed, rollout.n, float(np.mean(rollout.returns)), agent.config.gamma,
                      agent.config.gae_lambda, rows, quiet)
    for r in rows:
        if not r.convincing:
            continue
        text, state, nodes, r.skipped = refine_source(intuition.checked, r)
        if nodes:
            r.text = snippet(text, state, nodes)
            r.refined = text
    best = out.best
    out.refined = None if best is None else best.refined
    return out


# ---------------------------------------------------------------- the report


def _side_line(name: str, op: str, t: float, s: Side) -> str:
    verdict = "helped" if s.gap > 0 else "hurt"
    return (f"    {name} {op} {_fmt(t)}: {s.n} samples, following {verdict} (D {s.gap:+.2f}); "
            f"{s.helped:.0%} of its samples helped (sign test p {s.p_sign:.2g})")


def _of(share: float, n: int) -> str:
    return f"{round(share * n)} of {n}"


def _fmt(v: float, digits: int | None = None) -> str:
    """``v`` as written in the .intuit text (positional), or to ``digits`` significant ones."""
    if digits is None:
        return np.format_float_positional(v, trim="-")
    return np.format_float_positional(v, precision=digits, fractional=False, trim="-")


def _row_lines(r: RowSuggestion, s: Suggestions) -> list[str]:
    trust = "no trust recorded" if r.trust is None else (
        f"trust {r.trust:.2f}" + (" (distrusted)" if r.distrusted else ""))
    out = [f"row {r.label}: {trust}; {r.samples} samples, following the intuition: D {r.gap:+.2f}"]
    if r.value is None:
        return [*out, f"  no split is convincing: {r.why}"]
    out += [f"  best split: {r.value} ({r.kind}) at {_fmt(r.threshold)}",
            _side_line(r.value, "<", r.threshold, r.below),
            _side_line(r.value, ">=", r.threshold, r.above)]
    band = "" if r.band is None else (f", thresholds {_fmt(r.band[0], 3)} to "
                                      f"{_fmt(r.band[1], 3)} (5-95 %)")
    out.append(f"  bootstrap over the {s.episodes} episodes (seed {s.seed}): both sides keep their "
               f"signs in {_of(r.keep, r.resamples)} resamples; the refit best split agrees with "
               f"it in {_of(r.stable, r.resamples)} and is on {r.value} in "
               f"{_of(r.same, r.resamples)}{band}")
    if not r.convincing:
        return [*out, f"  no split is convincing: {r.why}"]
    if r.skipped:
        out.append(f"  not split: {', '.join(r.skipped)} (it reads another node or only some of "
                   "the row's states, so a split there would reach other rows; split it by hand)")
    if r.text is None:
        return [*out, "  no node reads exactly the row's states: nothing to paste"]
    keep, drop = ("<", ">=") if r.below.gap > 0 else (">=", "<")
    out.append(f"  suggestion: keep the row where {r.value} {keep} {_fmt(r.threshold)}, and let it "
               f"say nothing (uniform) where {r.value} {drop} {_fmt(r.threshold)}. In "
               f"{s.intuition_file}, add the state after the last state line and replace the "
               "nodes:")
    return [*out, "", *["      " + ln if ln else "" for ln in (r.text or "").splitlines()], ""]


def _quiet_line(r: RowSuggestion) -> str:
    trust = "" if r.trust is None else f"trust {r.trust:.2f}, "
    head = f"  {r.label}: {trust}{r.samples} samples, D {r.gap:+.2f}"
    if r.value is None:
        return f"{head}; {r.why}"
    return (f"{head}; best split {r.value} < {_fmt(r.threshold)} (D {r.below.gap:+.2f} | "
            f"{r.above.gap:+.2f}): signs kept in {_of(r.keep, r.resamples)} resamples, refit "
            f"agrees in {_of(r.stable, r.resamples)}")


def render(s: Suggestions) -> str:
    """The text ``shire explain RUN --suggest`` prints."""
    out = [f"{s.run_dir}: {s.env_id}, intuition {s.intuition_file}",
           f"rolled out the run's stochastic policy: {s.episodes} episodes from seed {s.seed}, "
           f"{s.samples} samples, mean return {s.mean_return:.1f}",
           f"advantages: GAE with the run's value function (gamma {s.gamma:g}, lambda "
           f"{s.gae_lambda:g}), normalised; D is the advantage of following the intuition in "
           "units of their std (the trust's estimator), > 0 where following helped", ""]
    if not s.rows:
        out.append("no row was distrusted and no row's verdict flips convincingly inside it")
    for r in s.rows:
        out += _row_lines(r, s)
    if s.quiet:
        out.append("trusted rows with no convincing flip:")
        out += [_quiet_line(r) for r in s.quiet]
    return "\n".join(out).rstrip("\n")
