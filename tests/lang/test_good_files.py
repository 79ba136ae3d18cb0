from __future__ import annotations

from pathlib import Path

import pytest

from shire_dsl.cli import main
from shire_dsl.lang import check_file, check_source

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "intuitions").glob("*.intuit"))
ENVS = {"CartPole-v1", "MountainCar-v0", "LunarLander-v3", "Swimmer-v5", "Taxi-v4"}


def test_every_paper_environment_has_an_intuition():
    assert {check_file(p).env.env_id for p in SHIPPED} >= ENVS


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_intuition_checks_clean(path: Path):
    checked = check_file(path)
    assert not checked.warnings, [w.render() for w in checked.warnings]
    assert checked.action_nodes
    assert checked.n_evidence >= 2


def test_check_directory_prints_one_summary_per_file(capsys):
    assert main(["check", str(ROOT / "intuitions")]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == len(SHIPPED)
    assert all(": ok: " in line and "evidence combinations" in line for line in out)


def test_usage_errors_exit_2(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(["check"])
    assert info.value.code == 2
    assert main(["check", str(tmp_path / "missing.intuit")]) == 2
    assert "no such file" in capsys.readouterr().err


CARTPOLE = """
intuition t for "CartPole-v1" {
  observe theta = obs[2], w = obs[3]
  let a = theta + 0.5 * w
  state s {l, r} = threshold(a, 0.0) softness 0.01
  state b {x, y, z} = bins(w, [-pi / 4, pi / 4])
  node h {p, q} given s { l: 0.6, 0.4  r: 0.4, 0.6 }
  node push {left, right} given h, b {
    (p, x): 1/3, 2/3
    default: 0.5, 0.5
  }
  actions discrete { 0: push=left  1: push=right }
  loss cross_entropy weight push 2 coef 0.5 schedule until_reward 195
}
"""


def test_checked_model_resolves_everything():
    c = check_source(CARTPOLE)
    assert [s.name for s in c.states] == ["s", "b"]
    assert c.state("s").softness == 0.01
    assert c.state("b").edges[0] == pytest.approx(-0.7853981634)
    assert [n.name for n in c.nodes] == ["h", "push"]
    assert c.node("h").role == "hidden" and c.node("push").role == "action"
    push = c.node("push")
    assert push.parents == ("h", "b")
    assert push.table[0] == pytest.approx((1 / 3, 2 / 3))  # (p, x)
    assert push.table[1] == (0.5, 0.5)  # (p, y) from the default
    assert len(push.table) == 6
    assert c.action_map.assignments == ((0,), (1,))
    assert c.loss.kind == "cross_entropy" and c.loss.weights == (("push", 2.0),)
    assert (c.loss.schedule, c.loss.schedule_value, c.loss.coef) == ("until_reward", 195.0, 0.5)
    assert c.loss.schedule_window == 10  # the default window: the last 10 training episodes
    assert c.n_evidence == 6 and c.n_configs == 2


def test_unmentioned_action_nodes_rest_in_their_first_state():
    c = check_file(ROOT / "intuitions" / "lunarlander.intuit")
    assert c.action_nodes == ("main", "left", "right")
    assert c.action_map.assignments == ((0, 0, 0), (0, 1, 0), (1, 0, 0), (0, 0, 1))


def test_taxi_decode_digits():
    c = check_file(ROOT / "intuitions" / "taxi.intuit")
    digits = {o.name: (o.divisor, o.radix) for o in c.observations}
    assert digits == {"row": (100, 5), "col": (20, 5), "passenger": (4, 5), "destination": (1, 4)}


def test_until_reward_over_n_episodes_is_the_window_and_formats_back():
    from shire_dsl.lang import format_source

    text = CARTPOLE.replace("until_reward 195", "until_reward 195 over 100 episodes")
    c = check_source(text)
    assert (c.loss.schedule, c.loss.schedule_value, c.loss.schedule_window) == (
        "until_reward", 195.0, 100)
    assert "schedule until_reward 195 over 100 episodes" in format_source(text)
    assert check_source(format_source(text)).loss == c.loss
    assert check_source(CARTPOLE.replace("until_reward 195", "linear 1000")).loss.schedule_window \
        is None


def test_weights_under_cross_entropy_are_a_warning_since_they_are_ignored():
    checked = check_source(CARTPOLE, "t.intuit")
    assert [w.message for w in checked.warnings] == [
        "cross_entropy ignores the weights: they apply only to the hinge loss"]
    assert (checked.warnings[0].span.line, checked.warnings[0].span.column) == (13, 29)  # at the first weight
