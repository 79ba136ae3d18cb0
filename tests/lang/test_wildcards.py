"""`_` in CPT row keys: any state of that parent; the row with most named states wins."""

from __future__ import annotations

from pathlib import Path

import pytest

from shire_dsl.lang import ShireError, check_file, check_source, parse

ROOT = Path(__file__).resolve().parents[2]
TAXI = ROOT / "intuitions" / "taxi.intuit"
TAXI_EXPLICIT = Path(__file__).parent / "data" / "taxi_explicit.intuit"  # one row per case

HEAD = '''intuition w for "LunarLander-v3" {
  observe vy = obs[3], py = obs[1], vx = obs[2]
  state a {neg, pos} = threshold(vy, 0.0)
  state h {low, high} = threshold(py, 0.5)
  state s {left, still, right} = bins(vx, [-0.1, 0.1])
  node main {idle, fire} given a, h, s {
%s
  }
  actions discrete { 0: main=idle 1: main=fire 2: main=idle 3: main=idle }
}
'''


def table(rows: str) -> dict[tuple[str, str, str], tuple[float, ...]]:
    node = check_source(HEAD % rows, "w.intuit").node("main")
    combos = [(a, h, s) for a in ("neg", "pos") for h in ("low", "high")
              for s in ("left", "still", "right")]
    return dict(zip(combos, node.table, strict=True))


def test_a_wildcard_covers_every_state_of_its_parent():
    t = table("(neg, _, _): 0.2, 0.8\n default: 0.5, 0.5")
    assert all(t[("neg", h, s)] == (0.2, 0.8) for h in ("low", "high")
               for s in ("left", "still", "right"))
    assert all(t[("pos", h, s)] == (0.5, 0.5) for h in ("low", "high")
               for s in ("left", "still", "right"))


def test_the_row_with_more_named_states_wins_whatever_the_order():
    rows = ["(neg, _, _): 0.2, 0.8", "(neg, low, _): 0.3, 0.7", "(neg, low, still): 0.4, 0.6",
            "default: 0.5, 0.5"]
    for order in (rows, rows[::-1], [rows[1], rows[3], rows[0], rows[2]]):
        t = table("\n".join(order))
        assert t[("neg", "low", "still")] == (0.4, 0.6)
        assert t[("neg", "low", "left")] == (0.3, 0.7)
        assert t[("neg", "high", "left")] == (0.2, 0.8)
        assert t[("pos", "low", "still")] == (0.5, 0.5)


def test_a_full_wildcard_row_is_below_every_named_row_and_above_default():
    t = table("(_, _, _): 0.1, 0.9\n (pos, high, right): 0.6, 0.4")
    assert t[("pos", "high", "right")] == (0.6, 0.4)
    assert t[("neg", "low", "left")] == (0.1, 0.9)


def test_equal_specificity_overlap_names_both_rows():
    with pytest.raises(ShireError) as info:
        table("(neg, _, _): 0.2, 0.8\n    (_, low, _): 0.3, 0.7\n    default: 0.5, 0.5")
    (err,) = info.value.errors
    assert err.span.line == 8 and err.span.column == 5  # the later row
    assert "rows (neg, _, _) at 7:1 and (_, low, _) at 8:5" in err.message
    assert "both match (neg, low, left) with 1 named state" in err.message


def test_an_overlap_resolved_by_a_more_specific_row_is_fine():
    t = table("(neg, _, _): 0.2, 0.8\n (_, low, _): 0.3, 0.7\n (neg, low, _): 0.4, 0.6\n"
              " default: 0.5, 0.5")
    assert t[("neg", "low", "right")] == (0.4, 0.6)
    assert t[("pos", "low", "right")] == (0.3, 0.7)


def test_same_key_with_wildcards_twice_is_a_duplicate_row():
    with pytest.raises(ShireError, match=r"duplicate row \(neg, _, _\)"):
        table("(neg, _, _): 0.2, 0.8\n (neg, _, _): 0.3, 0.7\n default: 0.5, 0.5")


def test_wildcard_rows_leave_no_gap_unreported():
    with pytest.raises(ShireError, match=r"no row for parent states \(pos, low, left\)"):
        table("(neg, _, _): 0.2, 0.8\n (pos, high, _): 0.3, 0.7")


def test_a_default_behind_full_coverage_by_wildcards_is_never_used():
    checked = check_source(HEAD % "(neg, _, _): 0.2, 0.8\n (pos, _, _): 0.3, 0.7\n"
                           " default: 0.5, 0.5", "w.intuit")
    assert [w.message for w in checked.warnings] == [
        "the default row of node 'main' is never used"]


@pytest.mark.parametrize("decl", ["let _ = vy", "state _ {x, y} = threshold(vy, 0.0)",
                                  "node _ {x, y} { default: 0.5, 0.5 }"])
def test_underscore_names_nothing(decl: str):
    text = HEAD % "default: 0.5, 0.5"
    text = text.replace("  actions", f"  {decl}\n  actions")
    with pytest.raises(ShireError, match="'_' is the wildcard of CPT row keys"):
        check_source(text, "w.intuit")


def test_underscore_is_no_state_name():
    text = (HEAD % "default: 0.5, 0.5").replace("{neg, pos}", "{neg, _}")
    with pytest.raises(ShireError, match="'_' cannot name a state of state 'a'"):
        check_source(text, "w.intuit")


def _cpt_rows(path: Path):
    (node,) = [i for i in parse(path.read_text()).items if type(i).__name__ == "NodeDecl"]
    return node.rows


def test_taxi_with_wildcards_has_half_the_rows_and_the_same_table():
    explicit, short = check_file(TAXI_EXPLICIT), check_file(TAXI)
    assert len(_cpt_rows(TAXI_EXPLICIT)) == 18
    keyed = [r for r in _cpt_rows(TAXI) if r.key is not None]
    assert len(keyed) <= 9  # plus one default: ten distinct rows, the fewest possible
    assert short.node("move").table == explicit.node("move").table
    assert short.states == explicit.states
    assert short.action_map.assignments == explicit.action_map.assignments


def test_taxi_compiles_to_the_identical_table():
    from shire_dsl.guide import compile_source

    a = compile_source(TAXI_EXPLICIT.read_text(), "taxi_explicit.intuit").table
    b = compile_source(TAXI.read_text(), "taxi.intuit").table
    assert a.shape == (18, 6) and (a == b).all()
