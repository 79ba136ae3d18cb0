"""``shire explain RUN --suggest``: a row right on one side of a threshold and wrong on the
other gets that threshold suggested, as .intuit text that checks and is fmt-clean."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from shire_dsl.cli import main
from shire_dsl.explain.rewrite import refine_source
from shire_dsl.explain.splits import Labelled, RowSuggestion, Side, analyse_row
from shire_dsl.guide import preference
from shire_dsl.guide.intuition import compile_source
from shire_dsl.lang import check_source
from shire_dsl.lang.format import format_source

ROOT = Path(__file__).resolve().parents[2]

# Always push left: right where the pole falls to the left (lean < 0), wrong where it falls
# to the right. The state on the cart's position says nothing about that.
HALF_LEFT = """\
# Always push left.
intuition half_left for "CartPole-v1" {
  observe x = obs[0], theta = obs[2], omega = obs[3]

  let lean = theta + 0.5 * omega

  state cart {left_half, right_half} = threshold(x, 0.0)

  node push {left, right} given cart {
    left_half: 0.9, 0.1
    right_half: 0.9, 0.1
  }

  actions discrete {
    0: push=left
    1: push=right
  }

  loss hinge coef 0.1 trust advantage
}
"""


def _synthetic(flip_at: float | None, n: int = 4000, episodes: int = 40, seed: int = 0):
    """One row's samples: values v (the one that matters) and w (noise); following helps
    where v < flip_at and hurts above it (None: following does nothing anywhere)."""
    rng = np.random.default_rng(seed)
    v, w = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    pi = rng.uniform(0.2, 0.8, n)
    x = (rng.random(n) < pi).astype(float) - pi
    effect = 0.0 if flip_at is None else np.where(v < flip_at, 1.0, -1.0)
    adv = x * effect + rng.normal(0, 1, n)
    lab = Labelled(np.zeros(n, np.int64), x, adv, np.array([True]))
    vals = [("v", "observation", v), ("w", "let", w)]
    return lab, vals, np.arange(n) * episodes // n


def test_a_row_right_below_a_threshold_and_wrong_above_gets_that_threshold():
    lab, vals, ep = _synthetic(0.3)
    r = analyse_row(0, ("only",), 0.1, lab, vals, ep, np.random.default_rng(1), bootstrap=100)
    assert r.distrusted and r.convincing, r.why
    assert r.value == "v" and r.kind == "observation"
    assert abs(r.threshold - 0.3) < 0.1
    assert r.below.gap > 0 > r.above.gap
    assert r.below.n + r.above.n == r.samples == 4000
    assert r.keep >= 0.95 and r.stable >= 0.5


def test_no_split_is_convincing_when_following_does_nothing():
    for seed in range(3):
        lab, vals, ep = _synthetic(None, seed=seed)
        r = analyse_row(0, ("only",), None, lab, vals, ep, np.random.default_rng(seed),
                        bootstrap=100)
        assert not r.convincing and r.why


def test_too_few_samples_say_so():
    lab, vals, ep = _synthetic(0.3, n=50)
    r = analyse_row(0, ("only",), 0.2, lab, vals, ep, np.random.default_rng(0), bootstrap=10)
    assert not r.convincing and r.value is None and "too few samples" in r.why


def _suggestion(names, value, threshold, helped_below=True) -> RowSuggestion:
    up, down = Side(100, 0.5, 0.6, 0.01), Side(100, -0.5, 0.4, 0.01)
    below, above = (up, down) if helped_below else (down, up)
    return RowSuggestion(0, names, 0.1, 200, -0.1, 1.0, value, "observation", threshold,
                         below, above, convincing=True)


def _preferences(text: str, obs: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """For each observation: whether its row has an opinion, and the actions it prefers."""
    intuition = compile_source(text)
    pref = preference.of_intuition(intuition)
    e = intuition.encode(torch.tensor(obs, dtype=torch.float64))
    return pref.opinion[e].numpy(), pref.preferred[e].numpy()


def test_the_refined_file_checks_is_fmt_clean_and_drops_the_row_only_where_it_hurt():
    checked = check_source(HALF_LEFT, "half.intuit")
    text, state, nodes, skipped = refine_source(checked, _suggestion(("left_half",), "omega", -0.05))
    assert state == "omega_side" and nodes == ["push"] and skipped == []
    check_source(text, "refined.intuit")
    assert format_source(text) == text
    assert "state omega_side {below, above} = threshold(omega, -0.05)" in text
    assert "# Always push left." in text  # the comments stay
    # x < 0 (left_half): omega below the threshold keeps "push left", above says nothing;
    # x > 0 (right_half) is as it was either way.
    opinion, preferred = _preferences(text, [[-1, 0, 0, -0.5], [-1, 0, 0, 0.5],
                                             [1, 0, 0, -0.5], [1, 0, 0, 0.5]])
    assert opinion.tolist() == [True, False, True, True]
    assert preferred[[0, 2, 3]].tolist() == [[True, False]] * 3


def test_splits_of_exact_rows_in_three_nodes_and_a_let_check():
    """LunarLander's velocity net: the row is named in two nodes (the third says 0.5 / 0.5
    there, its default), the helped side above the threshold, a let as the value."""
    path = ROOT / "intuitions" / "lunarlander.intuit"
    checked = check_source(path.read_text(), str(path))
    s = _suggestion(("rightward", "right"), "wanted_vx", 0.25, helped_below=False)
    s.kind = "let"
    text, _, nodes, _ = refine_source(checked, s)
    assert nodes == ["main", "left"]
    refined = check_source(text, "refined.intuit")
    assert format_source(text) == text
    assert refined.n_evidence == 2 * checked.n_evidence
    assert "(rightward, right, below): 0.5, 0.5" in text
    assert "(rightward, right, above): 0.45, 0.55" in text
    assert "(leftward, left, _): 0.45, 0.55" in text


def test_splits_of_wildcard_and_default_rows_check():
    path = ROOT / "intuitions" / "lunarlander_antiparallel.intuit"
    checked = check_source(path.read_text(), str(path))
    text, _, _, _ = refine_source(checked, _suggestion(("leftward", "hard_right", "coast"), "vy", -0.5))
    check_source(text, "refined.intuit")
    assert format_source(text) == text
    assert "(_, hard_right, _, _): 0.45, 0.45, 0.05, 0.05" in text  # still there for the rest
    assert "(leftward, hard_right, coast, above): 0.25, 0.25, 0.25, 0.25" in text
    by_default = HALF_LEFT.replace("left_half: 0.9, 0.1\n    right_half: 0.9, 0.1", "default: 0.8, 0.2")
    checked = check_source(by_default, "default.intuit")
    text, _, _, _ = refine_source(checked, _suggestion(("right_half",), "x", 0.5))
    check_source(text, "refined.intuit")
    assert "(right_half, below): 0.8, 0.2" in text and "(right_half, above): 0.5, 0.5" in text
    assert format_source(text) == text


@pytest.fixture(scope="module")
def half_left_run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("suggest")
    intuit = tmp / "half.intuit"
    intuit.write_text(HALF_LEFT)
    run = tmp / "run"
    assert main(["train", "--env", "CartPole-v1", "--intuition", str(intuit), "--steps", "4000",
                 "--seed", "0", "-q", "--out", str(run)]) == 0
    return run


@pytest.mark.slow
def test_suggest_cli_splits_the_half_wrong_row_on_the_pole(half_left_run, capsys, tmp_path):
    out = tmp_path / "refined.intuit"
    assert main(["explain", str(half_left_run), "--suggest", "--episodes", "30",
                 "--suggest-out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "row (left_half): trust" in text and "(distrusted)" in text
    row = text.split("row (left_half)")[1].split("\nrow ")[0]
    assert "suggestion: keep the row where" in row
    # the split is on the pole (its angle, its angular velocity, or the let of both),
    # and the row is kept on the side where the pole falls to the left
    split = row.split("best split: ")[1].split(" ")[0]
    assert split in ("theta", "omega", "lean")
    assert f"keep the row where {split} <" in row
    refined = check_source(out.read_text(), str(out))
    assert format_source(out.read_text()) == out.read_text()
    assert len(refined.states) == 2


def test_suggest_usage_errors(tmp_path):
    run = str(tmp_path)  # the flags are refused before the run is read: any directory will do
    assert main(["explain", run, "--suggest-out", str(tmp_path / "x")]) == 2
    assert main(["explain", run, run, "--suggest"]) == 2


def test_a_node_that_reads_only_some_of_the_rows_states_is_not_split():
    two_states = HALF_LEFT.replace(
        "  state cart {left_half, right_half} = threshold(x, 0.0)\n",
        "  state cart {left_half, right_half} = threshold(x, 0.0)\n"
        "  state spin {ccw, cw} = threshold(omega, 0.0)\n").replace(
        "    right_half: 0.9, 0.1\n  }\n",
        "    right_half: 0.9, 0.1\n  }\n\n  node other {a, b} given spin {\n    default: 0.5, 0.5\n  }\n")
    checked = check_source(two_states, "two.intuit")
    _, _, nodes, skipped = refine_source(checked, _suggestion(("left_half", "ccw"), "theta", 0.0))
    assert nodes == [] and skipped == ["push"]


def test_labels_and_values_for_box_actions_and_discrete_observations():
    """Swimmer (Box actions: the follow test is on the signs) and Taxi (one integer
    observation, decoded into digits): every sample gets a row and a contrast in [-1, 1]."""
    from shire_dsl.explain.rollout import Rollout
    from shire_dsl.explain.splits import label, values
    from shire_dsl.guide.intuition import load
    from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput

    rng = np.random.default_rng(0)
    swimmer = load(ROOT / "intuitions" / "swimmer.intuit")
    n = 64
    obs = rng.normal(size=(n, 8))
    out = GaussianOutput(torch.tensor(rng.normal(size=(n, 2))), torch.full((2,), 0.5, dtype=torch.float64))
    lab = label(swimmer, Rollout(obs, rng.normal(size=(n, 2)), rng.normal(size=n), np.zeros(n, int), out))
    assert lab.row.shape == (n,) and np.all(np.abs(lab.x) <= 1) and lab.opinion.any()
    assert {name for name, _, _ in values(swimmer, obs)}
    taxi = load(ROOT / "intuitions" / "taxi.intuit")
    obs = rng.integers(0, 500, n)
    probs = torch.full((n, 6), 1 / 6, dtype=torch.float64)
    lab = label(taxi, Rollout(obs, rng.integers(0, 6, n), rng.normal(size=n), np.zeros(n, int),
                              CategoricalOutput(probs.log(), probs)))
    assert np.all(np.abs(lab.x) <= 1)
    names = {name for name, kind, _ in values(taxi, obs) if kind == "observation"}
    assert names and all(len(v) == n for _, _, v in values(taxi, obs))


def test_suggest_json_is_a_list_of_one_object_per_run_as_explain_json_is(half_left_run, capsys):
    import json

    assert main(["explain", str(half_left_run), "--episodes", "1", "--format", "json"]) == 0
    explained = json.loads(capsys.readouterr().out)
    assert main(["explain", str(half_left_run), "--suggest", "--episodes", "2", "--format", "json"]) == 0
    suggested = json.loads(capsys.readouterr().out)
    assert isinstance(explained, list) and isinstance(suggested, list)
    assert len(suggested) == len(explained) == 1 and isinstance(suggested[0], dict)
