"""``shire explain`` shows what the guidance did: the guide, each mechanism's trace, the
entropy and the greedy check, and per row how often the student overruled the intuition
(guide.csv, from the logit prior); under ``trust returns`` no row is called distrusted or
trusted, and the report says what the file-level gate decided."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from shire_dsl.cli import main
from shire_dsl.guide import compile_source, load
from shire_dsl.guide.prior import LogitPrior
from shire_dsl.io import runlog
from shire_dsl.io.rundir import GUIDE_FILE

ROOT = Path(__file__).resolve().parents[2]
HALFWRONG = ROOT / "benchmarks" / "controls" / "cartpole_angvel_halfwrong.intuit"
GUIDE = "prior beta 1 floor 0.3 + rollin share 0.3 continue 0.97"
COMMON = ["train", "--env", "CartPole-v1", "--intuition", str(HALFWRONG), "--steps", "2048",
          "--seed", "3", "-q", "--set", "final_eval_episodes=0"]
ROWS = ["left, left", "left, right", "right, left", "right, right"]


@pytest.fixture(scope="module")
def prior_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "prior"
    assert main([*COMMON, "--set", f"guide={GUIDE}", "--out", str(run)]) == 0
    return run


@pytest.fixture(scope="module")
def returns_run(tmp_path_factory) -> Path:
    """The default guide (the hinge) under the default trust, returns."""
    run = tmp_path_factory.mktemp("runs") / "returns"
    assert main([*COMMON, "--out", str(run)]) == 0
    return run


def _explain(capsys, run: Path, *args: str) -> str:
    capsys.readouterr()
    assert main(["explain", str(run), "--episodes", "2", *args]) == 0
    return capsys.readouterr().out


def test_the_prior_counts_each_rows_overrules_by_index_and_by_membership():
    """A policy that always pushes right overrules exactly the rows that prefer left; soft
    evidence counts a sample in each row by its membership."""
    intuition = load(HALFWRONG)
    prior = LogitPrior(intuition, {"beta": 1.0, "floor": 0.1})
    # x (side), theta, theta_dot: one sample per row, in the table's order
    obs = torch.tensor([[-0.1, 0, -0.1, 0], [0.1, 0, -0.1, 0], [-0.1, 0, 0.1, 0],
                        [0.1, 0, 0.1, 0]] * 2, dtype=torch.float32)
    right = torch.tensor([[0.0, 5.0]] * 8)
    student = torch.tensor([True] * 7 + [False])  # the last sample was the guide's
    prior.observe(obs, right, student)
    assert prior.labels[:4] == tuple(f"prior_overruled[{intuition.ir.evidence_label(e)}]"
                                     for e in range(4))
    # rows (left,left) and (right,right) prefer left; the last one lost its second sample
    assert prior.values() == [1.0, 0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 1.0]

    soft = compile_source("""intuition soft for "CartPole-v1" {
  observe theta = obs[2]
  state lean {left, right} = threshold(theta, 0.0) softness 0.1
  node push {left, right} given lean {
    left: 0.9, 0.1
    right: 0.1, 0.9
  }
  actions discrete {
    0: push=left
    1: push=right
  }
}
""")
    prior = LogitPrior(soft, {"beta": 1.0, "floor": 0.1})
    x = torch.tensor([[0, 0, 0.0, 0], [0, 0, 0.3, 0]], dtype=torch.float32)
    m = soft.encode(x, torch.float64)
    prior.observe(x, torch.tensor([[0.0, 5.0]] * 2), None)
    share, visits = prior.values()[:2], prior.values()[2:]
    assert visits == pytest.approx(m.sum(0).tolist())
    assert share == [pytest.approx(1.0), pytest.approx(0.0)]  # right: never left's choice


def test_guide_csv_counts_every_student_sample_once(prior_run):
    with open(prior_run / GUIDE_FILE, newline="") as fh:
        guide = list(csv.DictReader(fh))
    metrics = runlog.read_metrics(prior_run / runlog.METRICS_FILE)
    assert len(guide) == len(metrics) == 8
    for g, m in zip(guide, metrics, strict=True):
        visits = sum(float(v) for k, v in g.items() if k.startswith("prior_visits["))
        # the roll-in's steps are the intuition's own: not the student's samples
        assert visits == pytest.approx(256 * (1 - float(m["rollin_share"])))
        shares = [float(v) for k, v in g.items() if k.startswith("prior_overruled[") and v]
        assert all(0.0 <= s <= 1.0 for s in shares)


def test_explain_shows_what_the_guide_did(prior_run, capsys):
    text = _explain(capsys, prior_run)
    block = text[text.index(f"guide of {prior_run}: {GUIDE} (8 updates"):].splitlines()
    assert block[1].startswith("  prior: the student overruled the prior on ")
    assert block[2].startswith("  rollin: the intuition acted ") and " late" in block[2]
    assert block[3].startswith("  entropy: ") and "middle" in block[3]
    assert block[4].startswith("  greedy check: ") and "first solve" in block[4]
    assert block[5].startswith("  per row, how often the student overruled the intuition")
    assert [ln.split("  ")[1].strip() for ln in block[7:]] == ROWS
    assert "distrusted" not in text and "trust" not in text.splitlines()[2]

    capsys.readouterr()
    (ex,) = json.loads(_explain(capsys, prior_run, "--format", "json"))
    g = ex["guide"]
    assert g["text"] == GUIDE and g["updates"] == 8 and ex["gate"] is None
    assert [m["kind"] for m in g["mechanisms"]] == ["prior", "rollin"]
    assert set(g["entropy"]) >= {"early", "middle", "late"}
    assert [", ".join(r["states"]) for r in g["rows"]] == ROWS
    # the text prints the JSON's numbers: each row's late share, of its samples
    for r, line in zip(g["rows"], block[7:], strict=True):
        late = "–" if r["late"] is None else f"{r['late']:.0%} of {r['late_samples']:,.0f}"
        assert line.rstrip().endswith(late)
    metrics = runlog.read_metrics(prior_run / runlog.METRICS_FILE)
    early_share = [float(m["rollin_share"]) for m in metrics[:2]]  # 20 % of 8 updates
    assert g["mechanisms"][1]["rollin_share"]["early"] == pytest.approx(sum(early_share) / 2)


def test_under_returns_no_row_is_called_distrusted_and_the_gate_is_explained(returns_run,
                                                                             capsys):
    """trust returns judges the whole file: trust.csv holds its gate's factor, no verdict on a
    row, so explain shows no trust column and says what the gate decided and why."""
    assert (returns_run / runlog.TRUST_FILE).exists()
    result = runlog.read_json(returns_run / runlog.RESULT_FILE)
    withdrawn = result["intuition_trust"]["withdrawn"]
    assert withdrawn["steps"] == 0  # the half-wrong file is no teacher as a whole: no pull
    text = _explain(capsys, returns_run)
    for word in ("distrusted", "trusted", "overruled the intuition here"):
        assert word not in text
    head = text.splitlines()
    assert head[0].endswith("trust returns (the whole file, judged by its return; no row is "
                            "judged)")
    assert head[1].startswith("  the gate (trust returns) judges the whole file, not its rows: "
                              f"it did not guide: {withdrawn['reason']}. The intuition as a "
                              "policy: greedy return ")
    assert "trust" not in head[3]  # the table's header: no trust column
    assert f"guide of {returns_run}: hinge" in text and "trust returns" in text

    (ex,) = json.loads(_explain(capsys, returns_run, "--format", "json"))
    assert all(c["trust"] is None for c in ex["combos"])
    assert ex["gate"] == {"kind": "returns", "guided": False, "withdrawn": None,
                          "reason": withdrawn["reason"], "halvings": 0}
    assert ex["guide"]["rows"] == []  # the hinge logs no per-row overrules

    suggest = _explain(capsys, returns_run, "--suggest")
    assert "distrusted" not in suggest and "trusted" not in suggest
