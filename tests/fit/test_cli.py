"""`shire new`, `shire fit` from each source, `shire eval --record`, and bad input: one
clear line, exit 2, no traceback."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from shire_dsl.cli import main
from shire_dsl.explain import rollout_intuition
from shire_dsl.guide import compile_source
from shire_dsl.lang import check_file, format_source

ROOT = Path(__file__).resolve().parents[2]
CARTPOLE = str(ROOT / "intuitions" / "cartpole.intuit")


@pytest.mark.parametrize("env", ["Acrobot-v1", "Pendulum-v1", "Taxi-v4",
                                 "gymnasium.envs.classic_control:MountainCar-v0"])
def test_new_writes_a_skeleton_that_checks_formats_and_rolls_out(env, tmp_path, capsys):
    out = tmp_path / "a.intuit"
    assert main(["new", "--env", env, "-o", str(out)]) == 0
    text = out.read_text()
    assert format_source(text) == text
    checked = check_file(out)
    assert checked.env.env_id == env
    assert main(["check", str(out)]) == 0
    res = rollout_intuition(compile_source(text), episodes=1, seed=0, max_steps=30)
    assert len(res.intuition_returns) == 1
    assert ("decode(obs, [500])" in text) == (env == "Taxi-v4")
    assert "actions box" in text if env == "Pendulum-v1" else "actions discrete" in text


def test_new_with_env_kwargs_and_refusals(tmp_path, capsys):
    out = tmp_path / "c.intuit"
    assert main(["new", "--env", "CartPole-v1", "--env-kwargs", '{"sutton_barto_reward": true}',
                 "-o", str(out)]) == 0
    assert "sutton_barto_reward" in out.read_text()
    capsys.readouterr()
    assert main(["new", "--env", "CartPole-v1", "-o", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["new", "--env", "NoSuchEnv-v0"]) == 2
    assert main(["new", "--env", "CartPole-v1", "--env-kwargs", "[1"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 2


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "cp"
    assert main(["train", "--env", "CartPole-v1", "--steps", "2048", "--seed", "0", "-q",
                 "--set", "final_eval_episodes=0", "--out", str(out)]) == 0
    return out


def test_fit_from_a_run_writes_a_file_that_checks(run_dir, tmp_path, capsys):
    out = tmp_path / "fitted.intuit"
    assert main(["fit", CARTPOLE, "--run", str(run_dir), "--episodes", "2", "-o", str(out),
                 "--diff"]) == 0
    assert main(["check", str(out)]) == 0
    err = capsys.readouterr().err
    assert "->" in err and "samples" in out.read_text()


def test_fit_from_npz_and_the_default_output_is_stdout(tmp_path, capsys):
    rng = np.random.default_rng(0)
    obs = rng.normal(0, 0.1, size=(100, 4)).astype(np.float32)
    npz = tmp_path / "d.npz"
    np.savez(npz, obs=obs, actions=(obs[:, 2] > 0).astype(np.int64))
    assert main(["fit", CARTPOLE, "--npz", str(npz), "--prior-strength", "0"]) == 0
    text = capsys.readouterr().out
    assert compile_source(text).checked.node("push").table[1] == (0.0, 1.0)


def test_minari_both_ways(run_dir, tmp_path, monkeypatch, capsys):
    pytest.importorskip("minari")
    pytest.importorskip("jax")  # minari.DataCollector's
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert main(["eval", str(run_dir), "--episodes", "3", "--record", "cartpole/test-v0"]) == 0
    assert "recorded as Minari dataset 'cartpole/test-v0'" in capsys.readouterr().out
    out = tmp_path / "fitted.intuit"
    assert main(["fit", CARTPOLE, "--dataset", "cartpole/test-v0", "-o", str(out)]) == 0
    assert main(["check", str(out)]) == 0
    import minari

    steps = minari.load_dataset("cartpole/test-v0").total_steps
    counts = [int(line.split("# fit: ")[1].split()[0].replace(",", ""))
              for line in out.read_text().splitlines() if "# fit: " in line]
    assert sum(counts) == steps
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", "1", "--record", "cartpole/test-v0"]) == 2
    assert "exists" in capsys.readouterr().err


def _bad(tmp_path: Path, name: str, obs, actions) -> str:
    path = tmp_path / f"{name}.npz"
    np.savez(path, obs=obs, actions=actions)
    return str(path)


def test_bad_input_is_one_line_without_traceback(run_dir, tmp_path, capsys):
    nan = np.zeros((5, 4))
    nan[3, 1] = np.nan
    no_ckpt = tmp_path / "nockpt"
    no_ckpt.mkdir()
    shutil.copy(run_dir / "config.toml", no_ckpt / "config.toml")
    cases = {
        "shape": (["--npz", _bad(tmp_path, "shape", np.zeros((5, 6)), np.zeros(5, int))],
                  "expected [N, 4]"),
        "nan": (["--npz", _bad(tmp_path, "nan", nan, np.zeros(5, int))], "observation 3 holds NaN"),
        "empty": (["--npz", _bad(tmp_path, "empty", np.zeros((0, 4)), np.zeros(0, int))],
                  "empty dataset"),
        "action": (["--npz", _bad(tmp_path, "act", np.zeros((5, 4)), np.full(5, 7))],
                   "action 0 is 7"),
        "checkpoint": (["--run", str(no_ckpt)], "no checkpoint.pt"),
        "not a run": (["--run", str(tmp_path)], "not a run directory"),
        "minari": (["--dataset", "none/here-v0"], "cannot load it"
                   if importlib.util.find_spec("minari") else "Minari is not installed"),
    }
    for what, (flags, message) in cases.items():
        assert main(["fit", CARTPOLE, *flags]) == 2, what
        err = capsys.readouterr().err
        assert message in err, (what, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, (what, err)


def test_eval_record_plays_the_episodes_eval_plays(run_dir, tmp_path, monkeypatch, capsys):
    pytest.importorskip("minari")
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    for n in (12, 3):  # 12: more episodes than eval's 10 envs, so some env plays two
        assert main(["eval", str(run_dir), "--episodes", str(n), "--seed", "7", "--format", "json"]) == 0
        plain = json.loads(capsys.readouterr().out)
        name = f"cartpole/same-{n}-v0"
        assert main(["eval", str(run_dir), "--episodes", str(n), "--seed", "7", "--record", name,
                     "--format", "json"]) == 0
        recorded = json.loads(capsys.readouterr().out)  # --format json is honoured
        assert recorded["mean"] == plain["mean"] and recorded["returns"] == plain["returns"]
        assert recorded["recorded"] == name
        episodes = list(minari.load_dataset(name).iterate_episodes())
        assert [float(np.sum(ep.rewards)) for ep in episodes] == plain["returns"]
        assert all(len(ep.observations) == len(ep.actions) + 1 for ep in episodes)
    assert main(["eval", str(run_dir), "--episodes", "2", "--record", "cartpole/text-v0"]) == 0
    text = capsys.readouterr().out
    assert main(["eval", str(run_dir), "--episodes", "2"]) == 0
    assert text.split(";")[0] == capsys.readouterr().out.strip()
