"""The warning that needs the compiled table: q on action configurations no env action
produces (shire_dsl.explain.diagnose, called by `shire check`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from shire_dsl.cli import main
from shire_dsl.explain.diagnose import UNREACHABLE_SHARE, unreachable_q
from shire_dsl.guide import compile_source
from shire_dsl.lang import check_file, check_source

ROOT = Path(__file__).resolve().parents[2]
LUNAR = ROOT / "intuitions" / "lunarlander.intuit"


def test_independent_engines_put_most_of_q_where_no_action_is():
    checked = check_file(LUNAR)
    (w,) = unreachable_q(checked)
    assert w.severity == "warning"
    actions = next(i for i in checked.tree.items if type(i).__name__ == "ActionsDiscrete")
    assert w.span == actions.span  # at the actions block
    assert w.message.startswith("8 of 8 evidence rows put more than 25% of q on action "
                                "configurations that no env action produces (up to 62.5%")
    assert "(accel=leftward, tilt=right): 62.5%" in w.hint  # which rows
    assert "Nodes left, right are set together by no env action" in w.hint  # which nodes


def test_the_share_is_the_table_mass_off_the_action_map():
    checked = check_file(LUNAR)
    table = compile_source(checked.source, checked.file).table
    produced = {0, 4, 2, 1}  # main, left, right: 0 all idle, 1 left, 2 main, 3 right (radix 2)
    worst = max(float(sum(row[c] for c in range(8) if c not in produced)) for row in table)
    assert f"up to {worst:.1%}" in unreachable_q(checked, table)[0].message


ONE_NODE = '''intuition one for "LunarLander-v3" {
  observe vx = obs[2]
  state drift {left, right} = threshold(vx, 0.0)
  node engine {idle, left, main, right} given drift {
    left: 0.1, 0.1, 0.1, 0.7
    right: 0.1, 0.7, 0.1, 0.1
  }
  actions discrete { 0: engine=idle  1: engine=left  2: engine=main  3: engine=right }
}
'''


@pytest.mark.parametrize("path", ["cartpole.intuit", "taxi.intuit", "swimmer.intuit",
                                  "mountaincar.intuit"])
def test_maps_that_produce_every_configuration_are_quiet(path: str):
    assert unreachable_q(check_file(ROOT / "intuitions" / path)) == []


def test_one_node_with_a_state_per_action_is_quiet():
    assert unreachable_q(check_source(ONE_NODE)) == []


def test_the_threshold_is_a_share_above_a_quarter():
    two = '''intuition two for "LunarLander-v3" {
  observe vx = obs[2]
  state drift {left, right} = threshold(vx, 0.0)
  node a {off, on} given drift { left: %s  right: 1, 0 }
  node b {off, on} given drift { left: %s  right: 1, 0 }
  actions discrete { 0: a=off, b=off  1: a=on  2: b=on  3: a=off }
}
'''
    # q(a=on, b=on) = p * p: the only configuration no action produces
    assert UNREACHABLE_SHARE == 0.25
    assert unreachable_q(check_source(two % ("0.5, 0.5", "0.5, 0.5"))) == []  # exactly 25 %
    (w,) = unreachable_q(check_source(two % ("0.4, 0.6", "0.4, 0.6")))  # 36 %
    assert "1 of 2 evidence rows" in w.message and "up to 36.0%" in w.message
    assert "(drift=left): 36.0%" in w.hint


def test_shire_check_prints_it(capsys):
    assert main(["check", str(LUNAR)]) == 0
    out, err = capsys.readouterr()
    lines = LUNAR.read_text().splitlines()
    line = next(i for i, s in enumerate(lines, 1) if s.strip() == "actions discrete {")
    assert f"{LUNAR}:{line}:3: warning: 8 of 8 evidence rows" in err
    assert out.startswith(f"{LUNAR}: ok:")
    assert main(["check", "--no-warnings", str(LUNAR)]) == 0
    assert capsys.readouterr().err == ""
