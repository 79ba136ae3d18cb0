"""benchmarks/trust.py's summary line on a small synthetic grid, with and without --seeds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _trust_script():
    spec = importlib.util.spec_from_file_location("trust_summary", ROOT / "benchmarks" / "trust.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rec(variant: str, seed: int, steps: int, intuition: str | None = None) -> dict:
    return {"env_id": "CartPole-v1", "variant": variant, "seed": seed, "solved": True,
            "steps_to_solve": steps, "total_steps": steps, "steps": 50_000,
            "intuition": intuition, "key": f"{variant}-{intuition}-{seed}"}


def test_the_summary_line_reads_only_the_seeds_asked_for(tmp_path: Path, capsys):
    trust = _trust_script()
    recs = []
    for seed in range(20):  # the right file gains on seeds 0-9 only; the control costs 10 %
        recs.append(_rec("vanilla", seed, 20_000 + 100 * seed))
        right = 10_000 if seed < 10 else 30_000
        recs.append(_rec("shire", seed, right + 100 * seed, "intuitions/cartpole_angvel.intuit"))
        recs.append(_rec("shire", seed, 22_000 + 110 * seed,
                         "benchmarks/controls/cartpole_angvel_halfwrong.intuit"))
    (tmp_path / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))

    assert trust.main(["--grid", str(tmp_path), "--seeds", "0-9"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "seeds: 0 1 2 3 4 5 6 7 8 9"
    last = out.strip().splitlines()[-1]
    assert last.startswith("worst_wrong_cost_pct=10.0 rows_gain_positive=1/")
    assert "rows_ci_excludes_zero=1/" in last
    assert "10/10 · 10/10" in out

    assert trust.main(["--grid", str(tmp_path)]) == 0  # all 20: the right file now loses
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "rows_gain_positive=0/" in last and "rows_ci_excludes_zero=0/" in last


@pytest.mark.parametrize("bad", ["x", "9-0", "1-y"])
def test_a_bad_seed_range_is_a_usage_error_naming_the_flag(tmp_path: Path, bad, capsys):
    with pytest.raises(SystemExit) as e:
        _trust_script().main(["--grid", str(tmp_path), "--seeds", bad])
    assert e.value.code == 2
    assert "--seeds" in capsys.readouterr().err
