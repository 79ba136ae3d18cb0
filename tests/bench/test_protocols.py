"""The greedy check in the grid: records carry it, --guide arms name their runs, Table I and
benchmarks/trust.py read it as the protocol of record (the trigger beside it, and alone on
old records). Hand-made records and a stand-in executor: no training."""

from __future__ import annotations

import importlib.util
import io
from pathlib import Path

import pytest

from shire_dsl.bench.executors import Outcome
from shire_dsl.bench.grid import (
    RunSpec,
    append_record,
    canonical_guide,
    guide_slug,
    plan_grid,
    read_records,
    record_from_result,
    row_by_key,
)
from shire_dsl.bench.runner import run_grid
from shire_dsl.bench.tables import (
    GREEDY,
    TRIGGER,
    bootstrap_gain,
    paired_values,
    protocol_of,
    records_for,
    steps_values,
    summarize,
    table1,
)
from shire_dsl.cli import main

ROOT = Path(__file__).resolve().parents[2]
CARTPOLE = row_by_key("cartpole")
PRIOR = canonical_guide("prior floor 0.3")  # every setting spelled out


def _rec(variant: str, seed: int, trigger: int | None, greedy: int | None = None, *,
         greedy_check: bool = True, held: float | None = None, budget: int = 50_000,
         intuition: str | None = None, arm: str | None = None) -> dict:
    """A runs.jsonl line: ``trigger``/``greedy`` the steps to solve (None: not solved);
    ``greedy_check=False``: a record from before the greedy check (no greedy fields)."""
    intuition = intuition or (None if variant == "vanilla" else "intuitions/cartpole.intuit")
    total = max([s for s in (trigger, greedy) if s is not None] or [budget])
    rec = {"key": f"{variant}-{intuition}-{arm}-{seed}", "env_id": "CartPole-v1",
           "variant": variant, "seed": seed, "intuition": intuition, "steps": budget,
           "solved": trigger is not None, "steps_to_solve": trigger,
           "seconds_to_solve": trigger and trigger / 1000, "total_steps": total,
           "wall_s": total / 1000, "solved_reward": 500.0}
    if arm is not None:
        rec["guide_arm"] = arm
    if greedy_check:
        rec.update(greedy_solved=greedy is not None, greedy_steps_to_solve=greedy,
                   greedy_seconds_to_solve=greedy and greedy / 1000, greedy_held=held,
                   greedy_checks=10, greedy_eval_steps=5000, greedy_interval=1024)
    return rec


def _line(text: str, label: str) -> list[str]:
    line = next(x for x in text.splitlines() if x.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")]


# ------------------------------------------------------------------ records


def test_a_record_carries_the_greedy_check_beside_the_trigger(tmp_path: Path):
    spec = RunSpec("k", "CartPole-v1", "shire", None, 0, 50_000, (), ("CartPole",), PRIOR)
    result = {"solved": True, "steps_to_solve": 20_000, "total_steps": 20_000,
              "greedy_solved": True, "greedy_steps_to_solve": 6144,
              "greedy_seconds_to_solve": 1.5, "greedy_held": 0.75, "greedy_eval_steps": 12_000,
              "greedy_checks": 19, "greedy_interval": 1024, "guide": PRIOR,
              "greedy_history": [[1024, 20.0, None]]}
    rec = record_from_result(spec, tmp_path, result)
    assert rec["steps_to_solve"] == 20_000 and rec["greedy_steps_to_solve"] == 6144
    assert (rec["greedy_solved"], rec["greedy_held"], rec["greedy_eval_steps"],
            rec["greedy_checks"]) == (True, 0.75, 12_000, 19)
    assert rec["guide"] == PRIOR and rec["guide_arm"] == PRIOR
    assert "greedy_history" not in rec  # the curve stays in the run's result.json
    # a run from before the greedy check: its record says nothing of it, and reads as trigger
    old = record_from_result(RunSpec("k", "CartPole-v1", "vanilla", None, 0, 50_000), tmp_path,
                             {"solved": True, "steps_to_solve": 100, "total_steps": 100})
    assert old["greedy_solved"] is None and old["guide_arm"] is None
    assert protocol_of([old]) is TRIGGER


def test_old_records_without_greedy_fields_read_under_the_trigger():
    old = [_rec("vanilla", s, 10_000 + s, greedy_check=False) for s in range(3)]
    new = [_rec("vanilla", s, 10_000 + s, 5000 + s) for s in range(3)]
    assert protocol_of(old) is TRIGGER and protocol_of(new) is GREEDY
    assert protocol_of(new, old) is TRIGGER  # one record without it: the common protocol
    assert steps_values(old) == [10_000, 10_001, 10_002]
    assert steps_values(new, GREEDY) == [5000, 5001, 5002]
    unsolved = [_rec("vanilla", 0, 9000, None, budget=50_000)]  # greedy never passed
    assert steps_values(unsolved, GREEDY) == [9000.0]  # the steps it ran: a lower bound
    s = summarize(unsolved, "steps_to_solve", GREEDY)
    assert s.solved == 0 and s.censored


# ------------------------------------------------------------------ --guide arms


def test_guide_arms_are_part_of_the_run_key_and_share_vanilla(tmp_path: Path):
    rows = [CARTPOLE, row_by_key("control_cartpole_halfwrong")]
    arms = [canonical_guide("prior floor 0.3"), canonical_guide("rollin")]
    plan = plan_grid(tmp_path, rows, ["vanilla", "shire", "shire-notrust"], [0, 1], {},
                     ROOT / "intuitions", controls_dir=ROOT / "benchmarks" / "controls",
                     guides=arms)
    keys = [r.key for r in plan.runs]
    assert len(keys) == len(set(keys)) == 2 + 2 * 2 * 2 + 2 * 2  # vanilla, shire arms, no-trust
    shire = [r for r in plan.runs if r.variant == "shire"]
    assert {r.guide_arm for r in shire} == set(arms)
    assert all(r.guide_arm is None for r in plan.runs if r.variant != "shire")
    one = next(r for r in shire if r.seed == 0 and r.guide_arm == arms[0]
               and "halfwrong" not in r.key)
    assert one.key == f"CartPole-v1__shire__cartpole__{guide_slug(arms[0])}__s0"
    # the canonical text, every setting spelled out
    assert guide_slug(arms[0]).startswith("prior-beta-1-floor-0.3") and " " not in one.key
    assert guide_slug("prior beta 1 + rollin share 0.3") == "prior-beta-1+rollin-share-0.3"
    cmd = one.command(tmp_path / one.key)
    assert cmd[cmd.index(f"guide={arms[0]}") - 1] == "--set"
    # without --guide the keys are today's, so a grid started before continues
    plain = plan_grid(tmp_path, [CARTPOLE], ["shire"], [0], {}, ROOT / "intuitions")
    assert [r.key for r in plain.runs] == ["CartPole-v1__shire__cartpole__s0"]
    assert "guide=" not in " ".join(plain.runs[0].command(tmp_path))


def test_two_spellings_of_one_guide_are_one_arm():
    assert canonical_guide("rollin  +  prior beta 1.0") == canonical_guide("prior + rollin")
    assert canonical_guide("prior beta 2") != canonical_guide("prior")
    with pytest.raises(ValueError, match="column"):
        canonical_guide("prior beta -1")


class _Executor:
    """Stands in for the local pool: every run 'solves' at once; records which ran."""

    workers = 1

    def __init__(self):
        self.ran: list[str] = []

    def run(self, todo):
        for spec, run_dir in todo:
            self.ran.append(spec.key)
            yield Outcome(spec, run_dir, True, {"solved": True, "steps_to_solve": 1000,
                                                "total_steps": 1000, "guide": spec.guide_arm,
                                                "greedy_solved": True,
                                                "greedy_steps_to_solve": 512}, None, 0.0)


def test_a_grid_under_a_new_guide_skips_nothing_of_another_and_resumes(tmp_path: Path):
    def plan(*guides):
        return plan_grid(tmp_path, [CARTPOLE], ["vanilla", "shire"], [0, 1], {},
                         ROOT / "intuitions", guides=[canonical_guide(g) for g in guides])

    first = _Executor()
    run_grid(plan("prior"), first, stream=io.StringIO())
    assert len(first.ran) == 4
    again = _Executor()
    counts = run_grid(plan("prior", "rollin"), again, stream=io.StringIO())
    assert counts["skipped"] == 4 and len(again.ran) == 2
    assert all("rollin" in k for k in again.ran)  # only the new arm's runs, not "done"
    recs = read_records(tmp_path / "runs.jsonl")
    arms = {r["guide_arm"] for r in recs.values() if r["variant"] == "shire"}
    assert arms == {canonical_guide("prior"), canonical_guide("rollin")}
    assert all(r["greedy_steps_to_solve"] == 512 for r in recs.values())


def test_bench_guide_flag_plans_checks_and_refuses(tmp_path: Path, capsys):
    out = str(tmp_path / "g")
    base = ["bench", "--dry-run", "--rows", "cartpole", "--seeds", "1", "--out", out]
    assert main([*base, "--variants", "vanilla", "shire", "--guide", "prior floor 0.3",
                 "--guide", "prior  floor 0.3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2  # one arm: the same guide twice
    assert lines[1].split()[0].startswith("CartPole-v1__shire__cartpole__prior-beta-1-floor-0.3")
    assert "--set guide=prior beta 1 floor 0.3" in lines[1]
    for bad in (["--variants", "vanilla", "shire", "--guide", "prior beta -1"],
                ["--variants", "vanilla", "--guide", "prior"],  # no shire run to guide
                ["--variants", "shire", "--set", "CartPole-v1:guide=prior"]):
        assert main([*base, *bad]) == 2
        err = capsys.readouterr().err
        assert "--guide" in err and err.count("\n") == 1


# ------------------------------------------------------------------ Table I


def _grid(greedy_check: bool = True) -> list[dict]:
    """Vanilla and SHIRE on 8 seeds: by the greedy check SHIRE solves in a quarter of
    vanilla's steps, by the trigger in about the same."""
    recs = []
    for s in range(8):
        recs.append(_rec("vanilla", s, 20_000 + 500 * s, 16_000 + 400 * s,
                         greedy_check=greedy_check, held=1.0))
        recs.append(_rec("shire", s, 21_000 + 500 * s, 4000 + 100 * s,
                         greedy_check=greedy_check, held=0.5))
    return recs


def test_table1_reads_the_greedy_check_as_the_protocol_of_record():
    cells = _line(table1(_grid(), [CARTPOLE]), "CartPole")
    assert cells[2] == "greedy"
    assert cells[3].startswith("17.4k") and cells[4].startswith("4350")  # greedy medians
    assert cells[5].startswith("+75.0 [")
    assert cells[6].startswith("[+") and "n=" not in cells[6]  # paired, every seed shared
    assert cells[8] == "1.00 · 0.50"  # held: SHIRE's greedy competence erodes
    assert cells[9] == "21.8k → 22.8k (-4.6)"  # the trigger, as the second column
    assert cells[14].startswith("8/8 · 8/8")


def test_table1_shows_old_records_as_before_labelled_as_the_trigger():
    cells = _line(table1(_grid(greedy_check=False), [CARTPOLE]), "CartPole")
    assert cells[2] == "trigger"
    assert cells[3].startswith("21.8k") and cells[4].startswith("22.8k")
    assert cells[5].startswith("-4.6 [")
    assert cells[8] == "–" and cells[9] == "–"  # no held share, no second column


def test_table1_marks_a_column_read_under_another_protocol():
    recs = _grid() + [_rec("shire-notrust", s, 15_000, greedy_check=False) for s in range(8)]
    cells = _line(table1(recs, [CARTPOLE]), "CartPole")
    assert cells[2] == "greedy"
    assert cells[10].endswith("(trigger)") and cells[11].endswith("(trigger)")
    assert cells[14].startswith("8/8 · 8/8 · 8/8 (trigger)")


def test_table1_has_one_line_per_guide_arm():
    recs = [r for r in _grid() if r["variant"] == "vanilla"]
    recs += [_rec("shire", s, 21_000, 8000, arm=PRIOR) for s in range(8)]
    recs += [_rec("shire", s, 21_000, 12_000, arm="rollin share 0.3 continue 0.97")
             for s in range(4)]
    text = table1(recs, [CARTPOLE])
    assert "| CartPole |" not in text  # no runs under the file's own guide
    prior = _line(text, f"CartPole · guide {PRIOR}")
    assert prior[4].startswith("8000")
    rollin = _line(text, "CartPole · guide rollin share 0.3 continue 0.97")
    assert rollin[4].startswith("12k") and rollin[6].endswith("(n=4)")  # 4 of 8 seeds paired
    assert records_for(recs, CARTPOLE, "shire") == []  # the file's own guide: none here
    assert len(records_for(recs, CARTPOLE, "shire", PRIOR)) == 8


def test_the_paired_interval_resamples_seeds_together():
    # each seed's SHIRE run saves 10 % of that seed's vanilla steps; seeds differ widely
    base = [10_000.0 * (1 + s) for s in range(10)]
    new = [0.9 * b for b in base]
    lo, hi = bootstrap_gain(base, new, paired=True)
    slo, shi = bootstrap_gain(base, new)
    assert lo == pytest.approx(10.0) and hi == pytest.approx(10.0)
    assert slo < 0 < shi  # stratified: the spread between seeds hides the gain
    van = [_rec("vanilla", s, 1000 + s) for s in range(4)]
    shire = [_rec("shire", s, 500 + s) for s in (2, 3, 4)]
    assert paired_values(van, shire) == ([1002.0, 1003.0], [502.0, 503.0])
    assert bootstrap_gain([1.0, 2.0], [1.0], paired=True) == pytest.approx((float("nan"),) * 2,
                                                                           nan_ok=True)


# ------------------------------------------------------------------ benchmarks/trust.py


def _trust():
    spec = importlib.util.spec_from_file_location("trust_protocols", ROOT / "benchmarks" / "trust.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write(tmp_path: Path, recs: list[dict]) -> str:
    for r in recs:
        append_record(tmp_path / "runs.jsonl", r)
    return str(tmp_path)


def _halfwrong_grid(greedy_check: bool = True) -> list[dict]:
    """CartPole: the right file gains by both protocols; the half-wrong control gains 30 %
    by the greedy check and costs 10 % by the trigger. MountainCar's half-wrong control
    gains 20 % by the greedy check."""
    hw = "benchmarks/controls/cartpole_angvel_halfwrong.intuit"
    recs = []
    for s in range(6):
        recs.append(_rec("vanilla", s, 20_000 + 100 * s, 10_000 + 100 * s, greedy_check=greedy_check))
        recs.append(_rec("shire", s, 10_000 + 100 * s, 5000 + 50 * s, greedy_check=greedy_check,
                         intuition="intuitions/cartpole_angvel.intuit", held=0.8))
        recs.append(_rec("shire", s, 22_000 + 110 * s, 7000 + 70 * s, greedy_check=greedy_check,
                         intuition=hw))
        mc = {"env_id": "MountainCar-v0"}
        for variant, (t, g) in {"vanilla": (400_000, 300_000), "shire": (400_000, 240_000)}.items():
            r = _rec(variant, s, t + s, g + s, greedy_check=greedy_check,
                     intuition=None if variant == "vanilla"
                     else "benchmarks/controls/mountaincar_halfwrong.intuit")
            r.update(mc, key=f"mc-{variant}-{s}")
            recs.append(r)
    return recs


def test_trust_summary_reads_the_greedy_check_and_the_half_wrong_controls(tmp_path: Path, capsys):
    grid = _write(tmp_path, _halfwrong_grid())
    trust = _trust()
    assert trust.main(["--grid", grid]) == 0
    out = capsys.readouterr().out
    last = out.strip().splitlines()[-1]
    assert "halfwrong_gain_pct=30.0,20.0" in last and last.endswith("protocol=greedy")
    assert "rows_gain_positive=1/9" in last and "worst_wrong_cost_pct=-20.0" in last
    angvel = next(x for x in out.splitlines() if x.startswith("CartPole (w angular"))
    assert angvel.split()[-2:] == ["0.80", "greedy"]  # held, protocol
    assert trust.main(["--grid", grid, "--protocol", "trigger"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "halfwrong_gain_pct=-10.0,0.0" in last and last.endswith("protocol=trigger")
    assert "worst_wrong_cost_pct=10.0" in last


def test_trust_summary_on_old_records_is_the_trigger_and_greedy_says_missing(tmp_path: Path,
                                                                             capsys):
    grid = _write(tmp_path, _halfwrong_grid(greedy_check=False))
    trust = _trust()
    assert trust.main(["--grid", grid]) == 0
    assert capsys.readouterr().out.strip().endswith("halfwrong_gain_pct=-10.0,0.0 protocol=trigger")
    assert trust.main(["--grid", grid, "--protocol", "greedy"]) == 0
    out = capsys.readouterr().out
    assert "missing (records without the greedy check)" in out
    assert out.strip().endswith("halfwrong_gain_pct=nan protocol=greedy")


def test_trust_summary_reads_one_guide_arm(tmp_path: Path, capsys):
    recs = [r for r in _halfwrong_grid() if r["variant"] == "vanilla"]
    recs += [{**_rec("shire", s, 30_000, 2000, intuition="intuitions/cartpole_angvel.intuit",
                     arm=PRIOR), "key": f"arm{s}"} for s in range(6)]
    grid = _write(tmp_path, recs)
    trust = _trust()
    assert trust.main(["--grid", grid, "--guide", "prior floor 0.3"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == f"guide: {PRIOR}"
    assert next(x for x in out.splitlines() if x.startswith("CartPole (w angular")).split()[4:7] \
        == ["10.2k", "2000", "+80.5"]
    assert trust.main(["--grid", grid]) == 0  # the file's own guide: no such runs
    assert f"{'CartPole (w angular velocity)':55s} missing\n" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        trust.main(["--grid", grid, "--guide", "priro"])
    assert "--guide 'priro'" in capsys.readouterr().err


def test_trust_summary_under_the_trigger_is_the_previous_report(capsys):
    """benchmarks/results/grid_trust (records from before the greedy check) prints, under
    --protocol trigger, what the script printed then, line for line; the last line adds
    the half-wrong controls' gains and the protocol."""
    grid = ROOT / "benchmarks" / "results" / "grid_trust"
    expected = (Path(__file__).parent / "data" / "trust_grid_trust.txt").read_text()
    assert _trust().main(["--grid", str(grid), "--protocol", "trigger"]) == 0
    got = capsys.readouterr().out
    *rows, last = expected.strip().splitlines()
    assert got.strip().splitlines()[:-1] == rows
    assert got.strip().splitlines()[-1] == f"{last} halfwrong_gain_pct=1.4,-0.1 protocol=trigger"
