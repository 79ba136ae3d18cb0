"""The grid machinery on tiny real grids: planning, recording, resuming, tables, Ray."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shire_dsl.bench.grid import (
    PAPER_ROWS,
    append_record,
    plan_grid,
    read_records,
    row_by_key,
)
from shire_dsl.bench.tables import (
    bootstrap_gain,
    iqm,
    probability_of_improvement,
    summarize,
    table1,
    table2,
)
from shire_dsl.cli import main

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--rows", "cartpole", "--variants", "vanilla", "--steps", "CartPole-v1=2048",
        "--set", "CartPole-v1:n_epochs=2", "--set", "CartPole-v1:checkpoint_every=1"]


def test_plan_shares_vanilla_between_rows_of_one_env(tmp_path: Path):
    rows = [row_by_key("lunarlander"), row_by_key("lunarlander_antiparallel")]
    plan = plan_grid(tmp_path, rows, ["vanilla", "shire"], [0, 1], {}, ROOT / "intuitions")
    keys = [r.key for r in plan.runs]
    assert len(keys) == len(set(keys)) == 2 + 4
    vanilla = [r for r in plan.runs if r.variant == "vanilla"]
    assert all(len(r.rows) == 2 for r in vanilla)
    assert all(r.steps == 500_000 for r in plan.runs)  # twice the paper's vanilla figure would cut ours
    cmd = next(r for r in plan.runs if r.variant == "shire").command(tmp_path / "x")
    assert "--intuition" in cmd and "--stop-on-solve" in cmd


def test_records_survive_a_torn_last_line(tmp_path: Path):
    path = tmp_path / "runs.jsonl"
    append_record(path, {"key": "a", "v": 1})
    with open(path, "a") as fh:
        fh.write('{"key": "b", "v"')  # a writer killed mid-line
    append_record(path, {"key": "c", "v": 3})
    assert sorted(read_records(path)) == ["a", "c"]


def _rec(variant, seed, steps, solved=True, seconds=60.0, budget=10_000, intuition=None):
    return {"env_id": "CartPole-v1", "variant": variant, "seed": seed, "solved": solved,
            "steps_to_solve": steps if solved else None, "seconds_to_solve": seconds if solved else None,
            "total_steps": steps if solved else budget, "steps": budget, "wall_s": seconds,
            "intuition": intuition, "solved_reward": 500.0, "key": f"{variant}{seed}"}


def test_table1_medians_gain_and_censoring():
    recs = [_rec("vanilla", s, v) for s, v in enumerate([8000, 9000, 10000])]
    recs += [_rec("shire", s, v, intuition="/x/cartpole.intuit") for s, v in enumerate([4000, 5000, 6000])]
    recs += [_rec("shire-detached", 0, 0, solved=False, intuition="/x/cartpole.intuit")]
    text = table1(recs, [PAPER_ROWS[0]])
    assert "| CartPole | 500.0 | trigger | 9000 / 9000 |" in text  # records of the trigger only
    assert "| 5000 / 5000 | +44.4 [" in text
    assert "| 1.00 |" in text  # every SHIRE seed beats every vanilla seed
    assert "≥10k" in text  # the detached seed never solved: its budget
    assert "3/3 · 3/3 · – · 0/1" in text
    assert "8192 → 5120" in text
    s = summarize([_rec("shire", 0, 0, solved=False)], "steps_to_solve")
    assert s.censored and s.median == 10_000


def test_iqm_and_probability_of_improvement():
    assert iqm([1, 2, 3, 4, 100, 6, 7, 8]) == pytest.approx(5.0)  # the middle half: 3, 4, 6, 7
    assert probability_of_improvement([10, 20], [5, 20]) == pytest.approx((1 + 1 + 0 + 0.5) / 4)


def test_control_rows_plan_against_the_shared_vanilla(tmp_path: Path):
    rows = [row_by_key("cartpole_angvel"), row_by_key("control_cartpole")]
    controls = tmp_path / "controls"
    plan = plan_grid(tmp_path, rows, ["vanilla", "shire", "shire-notrust"], [0], {},
                     tmp_path / "intuitions", controls_dir=controls)
    keys = {r.key: r for r in plan.runs}
    vanilla = keys["CartPole-v1__vanilla__s0"]
    assert set(vanilla.rows) == {r.label for r in rows}  # one vanilla run for both rows
    control = keys["CartPole-v1__shire__cartpole_angvel_swapped__s0"]
    assert control.intuition == str((controls / "cartpole_angvel_swapped.intuit").resolve())
    notrust = keys["CartPole-v1__shire-notrust__cartpole_angvel__s0"].command(tmp_path / "r")
    assert "intuition_trust=off" in notrust
    with pytest.raises(ValueError, match="control"):
        plan_grid(tmp_path, rows, ["shire"], [0], {}, tmp_path)


def test_bootstrap_interval_brackets_the_gain():
    lo, hi = bootstrap_gain([100, 110, 120, 130, 140], [50, 55, 60, 65, 70])
    assert lo <= 50 <= hi and lo > 30


def test_table2_ratio():
    text = table2({"cartpole.intuit": 0.25}, [PAPER_ROWS[0]])
    assert "| CartPole | 2 | 0.250 | 223 | 892× |" in text


# The fast tier's grid: one seed, one 256-step rollout (the slow tier runs TINY's two seeds).
ONE_ROLLOUT = ["--rows", "cartpole", "--variants", "vanilla", "--steps", "CartPole-v1=256",
               "--set", "CartPole-v1:num_envs=1", "--set", "CartPole-v1:num_steps=256",
               "--set", "CartPole-v1:batch_size=64", "--set", "CartPole-v1:n_epochs=1",
               "--set", "CartPole-v1:final_eval_episodes=1"]


def test_a_one_seed_grid_runs_records_writes_its_tables_and_skips(tmp_path: Path, capsys):
    out = tmp_path / "grid"
    args = ["bench", *ONE_ROLLOUT, "--seeds", "1", "--out", str(out),
            "--overhead", str(tmp_path / "none.json")]
    assert main(args) == 0
    recs = read_records(out / "runs.jsonl")
    assert list(recs) == ["CartPole-v1__vanilla__s0"]
    assert recs["CartPole-v1__vanilla__s0"]["total_steps"] == 256
    assert "greedy_steps_to_solve" in recs["CartPole-v1__vanilla__s0"]  # the greedy check's
    assert (out / "runs" / "CartPole-v1__vanilla__s0" / "result.json").exists()
    assert (out / "table1.md").exists() and (out / "learning_curves.png").exists()
    capsys.readouterr()
    assert main(args) == 0  # recorded: nothing runs again
    assert "0 run(s) finished now, 1 skipped" in capsys.readouterr().out


@pytest.mark.slow
def test_tiny_grid_runs_records_and_skips(tmp_path: Path, capsys):
    out = tmp_path / "grid"
    args = ["bench", *TINY, "--seeds", "2", "--out", str(out), "--workers", "2",
            "--overhead", str(tmp_path / "none.json")]
    assert main(args) == 0
    recs = read_records(out / "runs.jsonl")
    assert sorted(recs) == ["CartPole-v1__vanilla__s0", "CartPole-v1__vanilla__s1"]
    assert all(r["total_steps"] >= 2048 for r in recs.values())
    assert (out / "table1.md").exists() and (out / "learning_curves.png").exists()
    before = (out / "runs.jsonl").read_text()
    capsys.readouterr()
    assert main(args) == 0  # everything recorded: nothing runs again
    assert "0 run(s) finished now, 2 skipped" in capsys.readouterr().out
    assert (out / "runs.jsonl").read_text() == before

    # packed for committing: compressed metrics, no checkpoints; the tables and the plot
    # rebuild from what is left
    run = out / "runs" / "CartPole-v1__vanilla__s0"
    plain = (run / "metrics.csv").read_bytes()
    (out / "learning_curves.png").unlink()
    assert main(["bench", *TINY, "--seeds", "2", "--out", str(out), "--tables-only", "--pack",
                 "--overhead", str(tmp_path / "none.json")]) == 0
    assert not (run / "metrics.csv").exists() and not (run / "checkpoint.pt").exists()
    assert not (run.parent / f"{run.name}.log").exists()  # the console log goes too
    assert (run / "result.json").exists() and (run / "config.toml").exists()
    import gzip

    from shire_dsl.bench.runner import _round_csv

    assert gzip.decompress((run / "metrics.csv.gz").read_bytes()).decode() == _round_csv(plain.decode())
    (out / "learning_curves.png").unlink()
    assert main(["bench", *TINY, "--seeds", "2", "--out", str(out), "--tables-only",
                 "--overhead", str(tmp_path / "none.json")]) == 0
    assert (out / "learning_curves.png").exists()
    # a record whose run directory is gone makes the plot fail loudly
    import shutil

    shutil.rmtree(run)
    capsys.readouterr()
    assert main(["bench", *TINY, "--seeds", "2", "--out", str(out), "--tables-only",
                 "--overhead", str(tmp_path / "none.json")]) == 1
    assert "CartPole-v1__vanilla__s0/metrics.csv does not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_killed_grid_resumes_without_losing_finished_runs(tmp_path: Path):
    out = tmp_path / "grid"
    cmd = [sys.executable, "-m", "shire_dsl", "bench", "--rows", "cartpole", "--variants",
           "vanilla", "--steps", "CartPole-v1=20000", "--set", "CartPole-v1:checkpoint_every=1",
           "--seed-list", "0", "1", "--out", str(out), "--workers", "1",
           "--overhead", str(tmp_path / "none.json")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "runs" / "CartPole-v1__vanilla__s0"
    deadline = time.time() + 120
    while not (first / "checkpoint.pt").exists() and time.time() < deadline:
        time.sleep(0.2)
    assert (first / "checkpoint.pt").exists()
    os.kill(proc.pid, signal.SIGKILL)  # the grid dies; its child dies with it
    proc.wait()
    assert not read_records(out / "runs.jsonl")
    time.sleep(0.5)
    rows_before = (first / "metrics.csv").read_text().count("\n")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    recs = read_records(out / "runs.jsonl")
    assert sorted(recs) == ["CartPole-v1__vanilla__s0", "CartPole-v1__vanilla__s1"]
    # The killed run continued from its checkpoint: no update lost or duplicated.
    with open(first / "metrics.csv") as fh:
        ups = [int(r["update"]) for r in csv.DictReader(fh)]
    assert ups == list(range(ups[0], ups[0] + len(ups)))
    assert len(ups) >= rows_before - 1


def test_bad_bench_flags_exit_2(tmp_path: Path):
    assert main(["bench", "--rows", "cartpole", "--steps", "CartPole-v1=abc",
                 "--out", str(tmp_path)]) == 2
    assert main(["bench", "--rows", "cartpole", "--steps", "Taxi-v4=100",
                 "--out", str(tmp_path)]) == 2
    assert main(["bench", "--rows", "cartpole", "--set", "n_epochs=3", "--out", str(tmp_path)]) == 2


@pytest.mark.parametrize("item", ["CartPole-v1:solved_reward=nan", "CartPole-v1:n_epoch=3",
                                  "CartPole-v1:learning_rate=inf"])
def test_a_bad_set_value_stops_the_grid_before_any_run(tmp_path: Path, item, capsys):
    assert main(["bench", "--rows", "cartpole", "--set", item, "--out", str(tmp_path)]) == 2
    assert item in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # nothing was started


@pytest.mark.slow
def test_ray_executor_on_a_local_instance(tmp_path: Path):
    pytest.importorskip("ray")
    out = tmp_path / "grid"
    assert main(["bench", *TINY, "--seeds", "1", "--out", str(out), "--executor", "ray",
                 "--workers", "2", "--overhead", str(tmp_path / "none.json")]) == 0
    recs = read_records(out / "runs.jsonl")
    assert list(recs) == ["CartPole-v1__vanilla__s0"]
    assert recs["CartPole-v1__vanilla__s0"]["run_dir"] == "runs/CartPole-v1__vanilla__s0"
    assert (out / "runs" / "CartPole-v1__vanilla__s0" / "result.json").exists()


def test_tables_only_without_a_grid_is_a_usage_error(tmp_path: Path):
    assert main(["bench", "--rows", "cartpole", "--out", str(tmp_path / "none"), "--tables-only"]) == 2


def test_no_gain_between_two_variants_that_never_solved():
    recs = [_rec("vanilla", 0, 0, solved=False), _rec("shire", 0, 0, solved=False,
                                                      intuition="/x/cartpole.intuit")]
    row = next(line for line in table1(recs, [PAPER_ROWS[0]]).splitlines()
               if line.startswith("| CartPole |"))
    assert "| – |" in row and "+0.0" not in row


def test_partly_wrong_controls_are_control_rows_in_two_environments():
    """Issue 15: at least two partly wrong controls, in two environments, each with a right
    and a wrong row, run as control rows next to the all-wrong ones."""
    from shire_dsl.guide.intuition import load
    from shire_dsl.registry import CONTROL_ROWS

    controls = Path(__file__).resolve().parents[2] / "benchmarks" / "controls"
    partly = {"control_cartpole_halfwrong": "cartpole_angvel_halfwrong.intuit",
              "control_mountaincar_halfwrong": "mountaincar_halfwrong.intuit"}
    envs = set()
    for key, file in partly.items():
        row = row_by_key(key)
        assert row in CONTROL_ROWS and row.control and "control" in row.label
        assert row.intuition == file
        envs.add(row.env_id)
        load(controls / file)  # it checks and compiles
    assert len(envs) == 2
    # the all-wrong controls are still there
    assert {"cartpole_angvel_swapped.intuit", "mountaincar_against.intuit"} <= {
        r.intuition for r in CONTROL_ROWS}


def test_a_missing_run_of_an_archived_grid_says_to_untar(tmp_path: Path):
    """A committed grid keeps its runs as runs.tar.gz; rebuilding its plot without untarring
    names the archive and the command, instead of a bare missing file."""
    from shire_dsl.bench import plots

    run = tmp_path / "runs" / "CartPole-v1__vanilla__s0"
    with pytest.raises(plots.MissingRunError, match="restore the run directory"):
        plots._curve(run)
    (tmp_path / plots.RUNS_ARCHIVE).write_bytes(b"")
    with pytest.raises(plots.MissingRunError, match=r"tar -xzf runs\.tar\.gz"):
        plots._curve(run)


def test_committed_records_and_packed_runs_name_no_machine_folder(tmp_path: Path, monkeypatch):
    """A grid run from a checkout records its intuition relative to it, and packing
    rewrites the checkout's absolute paths in each run's config.toml and result.json."""
    import json

    from shire_dsl.bench.grid import RunSpec, checkout_relative, record_from_result
    from shire_dsl.bench.runner import pack_grid

    monkeypatch.chdir(tmp_path)
    here = str(tmp_path.resolve())
    intuition = f"{here}/intuitions/cartpole.intuit"
    out = tmp_path / "grid"
    run = out / "runs" / "k"
    run.mkdir(parents=True)
    (run / "config.toml").write_text(f'intuition = "{intuition}"\nseed = 0\n')
    (run / "result.json").write_text(json.dumps({"intuition": intuition, "solved": True}))
    spec = RunSpec("k", "CartPole-v1", "shire", intuition, 0, 2048, (), ("CartPole",))
    rec = record_from_result(spec, run, {"solved": True}, out)
    assert rec["intuition"] == "intuitions/cartpole.intuit" and rec["run_dir"] == "runs/k"
    assert checkout_relative("/elsewhere/x.intuit") == "/elsewhere/x.intuit"  # outside: kept
    assert checkout_relative(None) is None
    append_record(out / "runs.jsonl", rec)
    assert pack_grid(out)[0] == 1
    assert 'intuition = "intuitions/cartpole.intuit"' in (run / "config.toml").read_text()
    assert json.loads((run / "result.json").read_text())["intuition"] == "intuitions/cartpole.intuit"


def test_packing_again_thins_a_run_packed_with_more_rows(tmp_path: Path):
    """A run packed when PACKED_ROWS was larger is thinned to it; packing once more changes
    nothing (the same bytes)."""
    import gzip

    from shire_dsl.bench.runner import PACKED_ROWS, _round_csv, pack_grid

    out = tmp_path / "grid"
    run = out / "runs" / "k"
    run.mkdir(parents=True)
    text = "update,steps,ep_return_mean\n" + "".join(f"{i},{64 * i},{i / 3}\n" for i in range(500))
    (run / "metrics.csv.gz").write_bytes(gzip.compress(text.encode(), mtime=0))
    append_record(out / "runs.jsonl", {"key": "k", "run_dir": "runs/k"})
    pack_grid(out)
    thinned = gzip.decompress((run / "metrics.csv.gz").read_bytes()).decode()
    assert thinned == _round_csv(text)
    rows = thinned.splitlines()[1:]
    assert len(rows) <= PACKED_ROWS + 1 and rows[-1].startswith("499,")
    before = (run / "metrics.csv.gz").read_bytes()
    pack_grid(out)
    assert (run / "metrics.csv.gz").read_bytes() == before
