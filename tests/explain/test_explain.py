"""Intuitions checked as policies (shire rollout) and trained policies explained against
them (shire explain)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import shire_dsl
from shire_dsl import registry
from shire_dsl.cli import main
from shire_dsl.explain import ComboStats, Explanation, evidence_names, rollout_intuition
from shire_dsl.explain import render_explanations as render

ROOT = Path(__file__).resolve().parents[2]
INTUITIONS = ROOT / "intuitions"

# file -> (episodes, check on (intuition returns, random returns))
ROLLOUTS = {
    "cartpole.intuit": (10, lambda r: r.intuition_mean > 1.3 * r.random_mean),
    "cartpole_angvel.intuit": (5, lambda r: min(r.intuition_returns) == 500.0),
    # MountainCar: reaching the flag ends the episode before the 200-step limit.
    "mountaincar.intuit": (10, lambda r: sum(x > -200 for x in r.intuition_returns) >= 8
                           and r.random_mean == -200.0),
    "mountaincar_swing.intuit": (10, lambda r: sum(x > -200 for x in r.intuition_returns) >= 9
                                 and r.intuition_mean > -125),
    "lunarlander.intuit": (10, lambda r: r.intuition_mean > r.random_mean + 50),
    "lunarlander_refined.intuit": (10, lambda r: r.intuition_mean > r.random_mean + 50),
    "lunarlander_antiparallel.intuit": (10, lambda r: r.intuition_mean > r.random_mean + 100),
    # The landing net flies the lander down as a policy of its own (the SSR is 200).
    "lunarlander_lander.intuit": (10, lambda r: r.intuition_mean > 200),
    "swimmer.intuit": (3, lambda r: r.intuition_mean > r.random_mean + 100),
    "taxi.intuit": (20, lambda r: r.intuition_mean > r.random_mean + 300),
}


def test_every_shipped_intuition_has_a_rollout_check():
    assert {p.name for p in INTUITIONS.glob("*.intuit")} == set(ROLLOUTS)


@pytest.mark.parametrize("name", sorted(ROLLOUTS))
def test_intuition_policy_beats_random(name: str):
    episodes, ok = ROLLOUTS[name]
    res = rollout_intuition(shire_dsl.load(INTUITIONS / name), episodes=episodes, seed=0)
    assert ok(res), res.as_dict()


def test_rollout_cli_json(capsys):
    assert main(["rollout", str(INTUITIONS / "cartpole_angvel.intuit"), "--episodes", "2",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["intuition_mean"] == 500.0 and out["episodes"] == 2
    assert out["would_guide"] and out["competence_bar"] == 500.0 and out["solved_reward"] == 500.0


def test_rollout_says_whether_the_default_trust_would_guide(capsys):
    assert main(["rollout", str(INTUITIONS / "cartpole_angvel.intuit"), "--episodes", "2"]) == 0
    assert "trust returns would guide: the bar is 500.0" in capsys.readouterr().out
    # the paper's velocity LunarLander net: better than random, far from solving
    assert main(["rollout", str(INTUITIONS / "lunarlander.intuit"), "--episodes", "5"]) == 0
    out = capsys.readouterr().out
    assert "trust returns would not guide: the bar is 200.0" in out and "below it" in out
    swapped = ROOT / "benchmarks" / "controls" / "cartpole_angvel_swapped.intuit"
    assert main(["rollout", str(swapped), "--episodes", "3"]) == 0
    assert "not clearly better than random" in capsys.readouterr().out


def test_rollout_bad_flags_exit_2(tmp_path):
    assert main(["rollout", str(INTUITIONS / "cartpole.intuit"), "--episodes", "0"]) == 2
    assert main(["rollout", str(tmp_path / "nope.intuit")]) == 2


# explain reads whatever a run holds, so the runs it reads are short ones.
COMMON = ["--env", "CartPole-v1", "--steps", "2048", "--seed", "3", "-q",
          "--set", "final_eval_episodes=0"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("runs")
    vanilla, shire = base / "vanilla", base / "shire"
    assert main(["train", *COMMON, "--out", str(vanilla)]) == 0
    assert main(["train", *COMMON, "--intuition", "default", "--intuition-coef", "1.0",
                 "--out", str(shire)]) == 0
    return vanilla, shire


@pytest.fixture(scope="module")
def angle_run(tmp_path_factory) -> Path:
    """A SHIRE run on cartpole.intuit: not the shipped default (cartpole_angvel.intuit)."""
    run = tmp_path_factory.mktemp("runs") / "angle"
    assert main(["train", *COMMON, "--steps", "1024", "--intuition", "cartpole",
                 "--out", str(run)]) == 0
    return run


def _explain_json(capsys, *args: str) -> list[dict]:
    capsys.readouterr()
    assert main(["explain", *args, "--episodes", "2", "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _figures(ex: dict) -> tuple:
    return (ex["run_dir"], ex["intuition"], ex["scored_against"], ex["steps"],
            ex["mean_return"], ex["agreement"], [c["visits"] for c in ex["combos"]])


def test_explain_scores_each_run_against_its_own_intuition(two_runs, angle_run, capsys):
    vanilla, _ = two_runs
    angle = str(INTUITIONS / "cartpole.intuit")
    pair = _explain_json(capsys, str(vanilla), str(angle_run))
    swapped = _explain_json(capsys, str(angle_run), str(vanilla))
    # the order of the arguments changes nothing of either run's figures
    assert sorted(map(_figures, pair)) == sorted(map(_figures, swapped))
    v, s = pair
    assert Path(s["intuition"]).name == "cartpole.intuit" and s["scored_against"] == "its own"
    assert Path(v["intuition"]).name == "cartpole.intuit"
    assert v["scored_against"] == f"the one {angle_run} trained with (this run is vanilla)"
    # each figure is the one that run gets alone, against the same intuition
    (s_alone,) = _explain_json(capsys, str(angle_run))
    (v_alone,) = _explain_json(capsys, str(vanilla), "--intuition", angle)
    assert _figures(s_alone) == _figures(s)
    assert _figures(v_alone)[3:] == _figures(v)[3:] and v_alone["scored_against"] == "--intuition"
    # a vanilla run alone is scored against the env's shipped default, and says so
    (v_default,) = _explain_json(capsys, str(vanilla))
    assert Path(v_default["intuition"]).name == "cartpole_angvel.intuit"
    assert v_default["scored_against"] == "the shipped default for CartPole-v1 (vanilla run)"
    assert v_default["combos"] != v["combos"]  # a different table: the header must tell


def test_explain_header_names_the_intuition_of_each_run(two_runs, angle_run, capsys):
    vanilla, _ = two_runs
    capsys.readouterr()
    assert main(["explain", str(vanilla), str(angle_run), "--episodes", "1"]) == 0
    head = capsys.readouterr().out.splitlines()[:3]
    angle = registry.intuition_path("cartpole.intuit").resolve()
    assert head[0].startswith(f"{vanilla}: ") and head[0].endswith(
        f"scored against {angle}: the one {angle_run} trained with (this run is vanilla)")
    assert head[1].startswith(f"{angle_run}: ") and head[1].endswith(f"scored against {angle}: its own")
    assert head[2].startswith(f"intuition {angle};")


def test_explain_two_runs_on_different_intuitions_is_an_error_naming_both(two_runs, angle_run,
                                                                            capsys):
    _, shire = two_runs
    capsys.readouterr()
    assert main(["explain", str(shire), str(angle_run), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "different intuitions" in err and "--intuition" in err
    assert "cartpole.intuit" in err and "cartpole_angvel.intuit" in err
    assert str(shire) in err and str(angle_run) in err
    # with --intuition both are scored against it; 'default' and shipped names work
    both = _explain_json(capsys, str(shire), str(angle_run), "--intuition", "default")
    assert [Path(ex["intuition"]).name for ex in both] == ["cartpole_angvel.intuit"] * 2
    assert [ex["scored_against"] for ex in both] == ["its own", "--intuition"]
    (own,) = _explain_json(capsys, str(shire))
    assert _figures(both[0]) == _figures(own)


def _synthetic(run: str, trust: list[float | None]) -> Explanation:
    combos = [ComboStats((f"s{k}",), visits=1, intuition=np.array([0.5, 0.5]),
                         policy=np.array([0.5, 0.5]), trust=t) for k, t in enumerate(trust)]
    return Explanation(run, "CartPole-v1", "x.intuit", 1, 0.0, ("0:a", "1:b"), combos,
                       steps=len(combos))


@pytest.mark.parametrize("order", ["trust second", "trust first"])
def test_render_trust_column_header_matches_its_rows(order):
    with_trust, without = _synthetic("a", [0.9, 0.2]), _synthetic("b", [None, None])
    exs = [without, with_trust] if order == "trust second" else [with_trust, without]
    tag = "[2]" if order == "trust second" else "[1]"
    lines = render(exs).splitlines()
    head, rows = lines[3], lines[4:]
    assert f"{tag} trust" in head and head.count("trust") == 1
    # every row has exactly one trust cell, in the column the header puts it
    col = head.index(f"{tag} trust") + len(f"{tag} trust")
    assert [r[col - 4:col] for r in rows] == ["0.90", "0.20"]


def test_explain_and_suggest_distrust_the_same_rows():
    """One threshold: the rows explain says the policy overruled are those --suggest calls
    distrusted."""
    from shire_dsl.explain import DISTRUSTED
    from shire_dsl.explain.splits import RowSuggestion

    trust = [DISTRUSTED - 0.01, DISTRUSTED, 0.9]
    rows = render([_synthetic("a", trust)]).splitlines()[3:]  # after the run, intuition and header
    overruled = ["overruled" in r for r in rows]
    assert overruled == [RowSuggestion(k, ("s",), t, 0, 0.0).distrusted for k, t in enumerate(trust)]
    assert overruled == [True, False, False]


def test_render_names_the_trust_kind_of_a_per_sample_run():
    """trust.csv has one number per row for every kind; explain says what it means."""
    ex = _synthetic("a", [0.9, 0.2])
    ex.trust_kind = "critic"
    first = render([ex]).splitlines()[0]
    assert "trust critic (per sample, the row's mean over the last rollout)" in first
    assert ex.as_dict()["trust_kind"] == "critic"


def test_explain_side_by_side(two_runs, capsys, tmp_path):
    vanilla, shire = two_runs
    png = tmp_path / "explain.png"
    assert main(["explain", str(vanilla), str(shire), "--episodes", "3", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "[1] visits" in out and "[2] visits" in out and "agreement on confident rows" in out
    assert png.stat().st_size > 1000


def test_explain_json_accounts_for_every_step(two_runs, capsys):
    _, shire = two_runs
    assert main(["explain", str(shire), "--episodes", "3", "--json"]) == 0
    (ex,) = json.loads(capsys.readouterr().out)
    names = evidence_names(shire_dsl.load(INTUITIONS / "cartpole_angvel.intuit").checked)
    assert [tuple(c["states"]) for c in ex["combos"]] == names
    assert sum(c["visits"] for c in ex["combos"]) == ex["steps"] > 0
    for c in ex["combos"]:
        if c["visits"]:
            assert abs(sum(c["policy"]) - 1) < 1e-6 and abs(sum(c["intuition"]) - 1) < 1e-6
    assert 0.0 <= ex["agreement"] <= 1.0


@pytest.mark.slow
def test_a_strong_intuition_coefficient_makes_the_policy_follow_it(tmp_path, capsys):
    run = tmp_path / "follow"
    assert main(["train", "--env", "CartPole-v1", "--steps", "3000", "--seed", "0", "-q",
                 "--intuition", str(INTUITIONS / "cartpole_angvel.intuit"),
                 "--intuition-coef", "20", "--set", "final_eval_episodes=0",
                 "--set", "intuition_trust=off",  # a constant pull: only the coefficient acts
                 "--out", str(run)]) == 0
    capsys.readouterr()
    assert main(["explain", str(run), "--episodes", "2", "--json"]) == 0
    (ex,) = json.loads(capsys.readouterr().out)
    assert ex["agreement"] > 0.9


def test_explain_usage_errors(tmp_path):
    assert main(["explain", str(tmp_path)]) == 2


def test_final_trust_reads_a_packed_grid_run(tmp_path):
    """A committed grid keeps trust.csv gzipped; explain reads the same last row from it."""
    import gzip

    from shire_dsl.io.runlog import final_trust

    text = "update,steps,t0,t1\n1,2048,0.5,0.5\n2,4096,0.25,0.875\n"
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    plain.mkdir()
    packed.mkdir()
    (plain / "trust.csv").write_text(text)
    (packed / "trust.csv.gz").write_bytes(gzip.compress(text.encode()))
    assert final_trust(plain, 2) == final_trust(packed, 2) == [0.25, 0.875]
    assert final_trust(tmp_path, 2) is None  # no trust log at all
    assert final_trust(plain, 3) is None  # a log of another intuition's rows


def test_explain_agreement_counts_tied_top_actions_as_the_kernel_does():
    """Where two actions tie at the top of the intuition's row, a policy choosing either one
    agrees, in explain's per-sample flags and in the kernel's agreement alike."""
    import torch

    from shire_dsl.explain.report import _distributions
    from shire_dsl.guide import compile_source

    text = """intuition tie for "MountainCar-v0" {
  observe velocity = obs[1]
  state motion {leftward, rightward} = threshold(velocity, 0.0)
  node push {left, coast, right} given motion {
    leftward: 0.45, 0.45, 0.1
    rightward: 0.1, 0.1, 0.8
  }
  actions discrete {
    0: push=left
    1: push=coast
    2: push=right
  }
}
"""
    intuition = compile_source(text)
    obs = torch.tensor([[-0.5, -0.01], [-0.5, -0.01], [-0.5, 0.01]])
    probs = torch.tensor([[0.2, 0.7, 0.1], [0.1, 0.1, 0.8], [0.1, 0.1, 0.8]])
    dist = torch.distributions.Categorical(probs=probs)
    _, _, greedy, agree, confident = _distributions(intuition, obs, dist)
    assert greedy.tolist() == [[0, 1, 0], [0, 0, 1], [0, 0, 1]]
    assert agree.tolist() == [True, False, True]  # coast ties with left in the first row
    assert confident.tolist() == [True, True, True]
    rows = intuition.prepare(obs, torch.float64)
    assert float(intuition.agreement(rows, dist)) == pytest.approx(2 / 3)


def test_a_box_policy_shows_what_the_greedy_rollout_did_beside_its_probabilities(tmp_path, capsys):
    """A Box policy whose means are all negative while sigma is wide: P(dim0 > 0) = Phi(mu/sigma)
    stays near 1/2, but the greedy rollout acts negative every step, and explain says both."""
    import torch

    from shire_dsl.io import runlog

    run = tmp_path / "pendulum"
    path = tmp_path / "p.intuit"
    assert main(["new", "--env", "Pendulum-v1", "-o", str(path), "-q"]) == 0
    assert main(["train", "--env", "Pendulum-v1", "--intuition", str(path), "--steps", "256", "-q",
                 "--num-envs", "1", "--set", "num_steps=256", "--set", "batch_size=64",
                 "--set", "n_epochs=1", "--set", "final_eval_episodes=0", "--set", "log_std_init=1.0",
                 "--out", str(run)]) == 0
    ckpt = runlog.load_checkpoint(run / runlog.CHECKPOINT_FILE)
    last = max(k for k in ckpt["policy"] if k.startswith("actor.") and k.endswith(".bias"))
    ckpt["policy"][last.replace("bias", "weight")] *= 0.0
    ckpt["policy"][last] = torch.full_like(ckpt["policy"][last], -0.2)  # every mean -0.2, sigma e
    runlog.save_checkpoint(run / runlog.CHECKPOINT_FILE, ckpt)
    capsys.readouterr()
    assert main(["explain", str(run), "--episodes", "1", "--format", "json"]) == 0
    (ex,) = json.loads(capsys.readouterr().out)
    for combo in (c for c in ex["combos"] if c["visits"]):
        assert 0.45 < combo["policy"][0] < 0.5  # Phi(-0.2 / e)
        assert combo["greedy"] == [0.0]  # the greedy policy acted negative at every step
    assert main(["explain", str(run), "--episodes", "1"]) == 0
    text = capsys.readouterr().out
    assert "greedy" in text and "what the greedy rollout did" in text
