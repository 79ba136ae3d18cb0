"""The fitted CPTs are pgmpy's estimates from the same data (to 1e-9): Dirichlet with the
written CPT as pseudo-counts, maximum likelihood at strength 0, EM with a hidden node, and
soft states by membership weights. The data frames here are built from the observations
with numpy, not through the kernel, so that the encoding is checked too."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from shire_dsl.fit.data import checked_pairs
from shire_dsl.fit.estimate import fit_intuition
from shire_dsl.guide import compile_source

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    from pgmpy.estimators import BayesianEstimator, ExpectationMaximization
    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.models import DiscreteBayesianNetwork

TWO_STATES = """
intuition two for "CartPole-v1" {
  observe theta = obs[2], omega = obs[3]
  state lean {left, right} = threshold(theta, 0.0)
  state fall {left, right} = threshold(omega, 0.0)
  node push {left, right} given lean, fall {
    (left, left): 0.9, 0.1
    (right, right): 0.1, 0.9
    default: 0.6, 0.4
  }
  actions discrete {
    0: push=left
    1: push=right
  }
}
"""

HIDDEN = """
intuition hid for "CartPole-v1" {
  observe theta = obs[2], omega = obs[3]
  state lean {left, right} = threshold(theta, 0.0)
  state fall {left, right} = threshold(omega, 0.0)
  node danger {low, high} given lean, fall {
    (left, left): 0.3, 0.7
    (left, right): 0.8, 0.2
    (right, left): 0.75, 0.25
    (right, right): 0.35, 0.65
  }
  node push {left, right} given danger, lean {
    (low, left): 0.6, 0.4
    (low, right): 0.45, 0.55
    (high, left): 0.85, 0.15
    (high, right): 0.2, 0.8
  }
  actions discrete {
    0: push=left
    1: push=right
  }
}
"""

SOFT = TWO_STATES.replace("threshold(theta, 0.0)", "threshold(theta, 0.0) softness 0.05")


def _data(seed: int, n: int = 600):
    rng = np.random.default_rng(seed)
    obs = rng.normal(0.0, 0.1, size=(n, 4))
    # actions that lean on the angle, so the fit has something to find
    p_right = 1 / (1 + np.exp(-obs[:, 2] / 0.05))
    actions = (rng.random(n) < p_right).astype(np.int64)
    return obs, actions


def _frame(obs, actions) -> pd.DataFrame:
    lr = np.array(["left", "right"])
    return pd.DataFrame({"lean": lr[(obs[:, 2] >= 0).astype(int)],
                         "fall": lr[(obs[:, 3] >= 0).astype(int)], "push": lr[actions]})


def _by_name(cpd, node, parents: tuple[str, ...], names):
    """The CPD as our [rows, states] table, read by state name."""
    rows = []
    for combo in np.ndindex(*[len(names[p]) for p in parents]):
        given = {p: names[p][i] for p, i in zip(parents, combo, strict=True)}
        rows.append([cpd.get_value(**{node: s}, **given) for s in names[node]])
    return np.array(rows)


NAMES = {"lean": ["left", "right"], "fall": ["left", "right"], "push": ["left", "right"],
         "danger": ["low", "high"]}


@pytest.mark.parametrize("strength", [0.0, 7.0])
def test_dirichlet_with_the_written_cpt_as_pseudo_counts(strength):
    intuition = compile_source(TWO_STATES)
    obs, actions = _data(0)
    fit = fit_intuition(intuition, checked_pairs(obs, actions, intuition, "test"), strength)
    model = DiscreteBayesianNetwork([("lean", "push"), ("fall", "push")])
    prior = np.array(intuition.checked.node("push").table)  # rows (lean, fall), our order
    alpha = strength * prior.T  # pgmpy: columns are the sorted parents (fall, lean)
    alpha = alpha.reshape(2, 2, 2).transpose(0, 2, 1).reshape(2, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = BayesianEstimator(model, _frame(obs, actions), state_names=NAMES)
        cpd = est.estimate_cpd("push", prior_type="dirichlet", pseudo_counts=alpha)
    expected = _by_name(cpd, "push", ("lean", "fall"), NAMES)
    np.testing.assert_allclose(fit.node("push").table, expected, rtol=0, atol=1e-9)
    counts = _frame(obs, actions).groupby(["lean", "fall"]).size().to_numpy()
    np.testing.assert_array_equal(fit.node("push").counts, counts)


def test_hidden_node_is_pgmpys_expectation_maximization():
    intuition = compile_source(HIDDEN)
    obs, actions = _data(1, 400)
    fit = fit_intuition(intuition, checked_pairs(obs, actions, intuition, "test"), 0.0,
                        max_iter=6, atol=0.0)
    assert fit.em_iterations == 6
    model = DiscreteBayesianNetwork([("lean", "danger"), ("fall", "danger"), ("danger", "push"),
                                     ("lean", "push")], latents={"danger"})
    # pgmpy names a latent's states 0, 1, ...: the written CPTs as its starting point.
    names = {**NAMES, "danger": [0, 1]}
    ck = intuition.checked
    init = {
        "lean": TabularCPD("lean", 2, [[0.5], [0.5]], state_names={"lean": names["lean"]}),
        "fall": TabularCPD("fall", 2, [[0.5], [0.5]], state_names={"fall": names["fall"]}),
        "danger": TabularCPD("danger", 2, np.array(ck.node("danger").table).T,
                             evidence=["lean", "fall"], evidence_card=[2, 2],
                             state_names={v: names[v] for v in ("danger", "lean", "fall")}),
        "push": TabularCPD("push", 2, np.array(ck.node("push").table).T,
                           evidence=["danger", "lean"], evidence_card=[2, 2],
                           state_names={v: names[v] for v in ("push", "danger", "lean")}),
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        em = ExpectationMaximization(model, _frame(obs, actions))
        cpds = {c.variable: c for c in em.get_parameters(
            latent_card={"danger": 2}, init_cpds=init, max_iter=6, atol=0.0, show_progress=False)}
    np.testing.assert_allclose(fit.node("danger").table,
                               _by_name(cpds["danger"], "danger", ("lean", "fall"), names),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(fit.node("push").table,
                               _by_name(cpds["push"], "push", ("danger", "lean"), names),
                               rtol=0, atol=1e-9)
    assert fit.node("danger").expected and fit.node("push").expected
    assert fit.node("danger").counts.sum() == pytest.approx(len(actions))


def test_soft_state_enters_by_its_membership_weights():
    intuition = compile_source(SOFT)
    obs, actions = _data(2, 300)
    fit = fit_intuition(intuition, checked_pairs(obs, actions, intuition, "test"), 3.0)
    up = 1 / (1 + np.exp(-obs[:, 2] / 0.05))  # membership of lean=right
    lr = np.array(["left", "right"])
    fall = lr[(obs[:, 3] >= 0).astype(int)]
    frame = pd.concat([
        pd.DataFrame({"lean": "left", "fall": fall, "push": lr[actions], "_weight": 1 - up}),
        pd.DataFrame({"lean": "right", "fall": fall, "push": lr[actions], "_weight": up}),
    ], ignore_index=True)
    prior = np.array(intuition.checked.node("push").table)
    alpha = (3.0 * prior.T).reshape(2, 2, 2).transpose(0, 2, 1).reshape(2, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = BayesianEstimator(DiscreteBayesianNetwork([("lean", "push"), ("fall", "push")]),
                                frame, state_names=NAMES)
        cpd = est.estimate_cpd("push", prior_type="dirichlet", pseudo_counts=alpha, weighted=True)
    np.testing.assert_allclose(fit.node("push").table,
                               _by_name(cpd, "push", ("lean", "fall"), NAMES), rtol=0, atol=1e-9)
    assert fit.node("push").counts.sum() == pytest.approx(300)


def test_a_row_without_data_keeps_the_written_one():
    intuition = compile_source(TWO_STATES)
    obs, actions = _data(3)
    keep = (obs[:, 2] < 0) | (obs[:, 3] < 0)  # no sample with lean=right and fall=right
    fit = fit_intuition(intuition, checked_pairs(obs[keep], actions[keep], intuition, "t"), 0.0)
    push = fit.node("push")
    assert push.counts[3] == 0
    np.testing.assert_array_equal(push.table[3], [0.1, 0.9])
    assert not np.allclose(push.table[:3], push.prior[:3])


def test_box_actions_count_by_the_sign_of_each_dimension():
    text = """
intuition p for "Pendulum-v1" {
  observe s = obs[1]
  state side {neg, pos} = threshold(s, 0.0)
  node torque {negative, positive} given side {
    neg: 0.5, 0.5
    pos: 0.5, 0.5
  }
  actions box {
    0: torque
  }
}
"""
    intuition = compile_source(text)
    obs = np.array([[1.0, -0.5, 0.0], [1.0, -0.2, 0.0], [1.0, 0.3, 0.0], [1.0, 0.4, 0.0]])
    actions = np.array([[-1.5], [0.7], [1.2], [2.0]])
    fit = fit_intuition(intuition, checked_pairs(obs, actions, intuition, "t"), 0.0)
    np.testing.assert_allclose(fit.node("torque").table, [[0.5, 0.5], [0.0, 1.0]])


SWIMMER = """
intuition s for "Swimmer-v5" {
  observe a = obs[0]
  state side {neg, pos} = threshold(a, 0.0)
  node first {negative, positive} given side { neg: 0.5, 0.5  pos: 0.5, 0.5 }
  node second {negative, positive} given side { neg: 0.5, 0.5  pos: 0.5, 0.5 }
  actions box {
    0: first
    1: second
  }
}
"""


def test_a_box_action_of_exactly_zero_is_neither_sign_and_counts_half_to_each():
    from shire_dsl.fit.estimate import action_weights, zero_actions

    pytest.importorskip("mujoco")
    intuition = compile_source(SWIMMER)
    ir = intuition.ir
    actions = np.array([[0.0, 0.5], [-0.3, 0.0], [0.0, 0.0], [0.2, -0.1]])
    # configurations (first, second), first most significant: nn, np, pn, pp
    np.testing.assert_allclose(action_weights(ir, actions), [
        [0, 0.5, 0, 0.5], [0.5, 0.5, 0, 0], [0.25, 0.25, 0.25, 0.25], [0, 0, 1, 0]])
    assert zero_actions(ir, actions) == 3
    obs = np.zeros((4, 8))
    obs[:, 0] = -1.0
    fit = fit_intuition(intuition, checked_pairs(obs, actions, intuition, "t"), 0.0)
    np.testing.assert_allclose(fit.node("first").table[0], [0.5, 0.5])  # 0.5 + 0.5 + 0 + 1 of 4
    np.testing.assert_allclose(fit.node("second").table[0], [0.5, 0.5])  # 0 + 0.5 + 0.5 + 1 of 4


def test_all_zero_box_actions_give_uniform_rows_and_out_of_bounds_ones_a_count(tmp_path, capsys):
    from shire_dsl.cli import main

    path = tmp_path / "p.intuit"
    assert main(["new", "--env", "Pendulum-v1", "-o", str(path), "-q"]) == 0
    obs = np.random.default_rng(0).normal(0, 1, (100, 3))
    zeros, outside = tmp_path / "z.npz", tmp_path / "o.npz"
    np.savez(zeros, obs=obs, actions=np.zeros((100, 1)))
    actions = np.full((100, 1), -1.0)
    actions[:7] = 5.0
    np.savez(outside, obs=obs, actions=actions)
    assert main(["fit", str(path), "--npz", str(zeros)]) == 0
    out, err = capsys.readouterr()
    assert "0.5, 0.5  # fit: " in out and "0.995" not in out
    assert "100 of 100 actions are exactly 0 in a bound dimension: neither sign" in err
    assert main(["fit", str(path), "--npz", str(outside)]) == 0
    err = capsys.readouterr().err
    assert "7 of 100 actions lie outside Pendulum-v1's bounds [-2, 2]" in err
    assert main(["fit", str(path), "--npz", str(outside), "-q"]) == 0
    assert capsys.readouterr().err == ""
