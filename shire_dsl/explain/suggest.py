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
   (:func:`shire_dsl.guide.preference.follows`, the test trust judges by). The sample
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

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shire_dsl.explain.provenance import own_trust, scoring_intuitions
from shire_dsl.explain.report import evidence_names
from shire_dsl.explain.rewrite import refine_source, snippet
from shire_dsl.explain.rollout import collect
from shire_dsl.explain.splits import BOOTSTRAP, RowSuggestion, analyse_row, label, values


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
    the one ``scoring_intuitions`` picks (the run's own, or the shipped default).
    ``seed``: of the first episode (default: the run's final evaluation's seed)."""
    import shire_dsl
    from shire_dsl.ppo import load_agent
    from shire_dsl.ppo.evaluate import default_rollout_seed

    agent = load_agent(run_dir, env_kwargs)  # env_kwargs: laid over the run's own
    if seed is None:
        seed = default_rollout_seed(agent.config.seed)
    scoring = scoring_intuitions([run_dir], intuition_path)[0]
    path = scoring.path
    intuition = shire_dsl.load(path, env_kwargs=agent.config.env_kwargs)
    if intuition.env_id != agent.config.env_id:
        raise ValueError(f"{path} is for {intuition.env_id}, but the run trained "
                         f"{agent.config.env_id}")
    rollout = collect(run_dir, agent, episodes, seed)
    lab = label(intuition, rollout)
    vals = values(intuition, rollout.obs)
    names = evidence_names(intuition.checked)
    trust = own_trust(run_dir, scoring, len(names)) or [None] * len(names)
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
