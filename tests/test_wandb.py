"""W&B tracking (the ``wandb`` extra): ``shire train --wandb`` logs the scalars --tensorboard
writes, against the env step, with the run's config, the intuition's text and the result;
``shire bench --wandb`` makes one W&B run per grid run, grouped by row. Offline
(``WANDB_MODE=offline``): the test reads back the log W&B wrote."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from shire_dsl.cli import main
from shire_dsl.io import runlog

TINY = ["--steps", "256", "-q", "--num-envs", "2", "--set", "num_steps=64", "--set", "batch_size=64",
        "--set", "n_epochs=1", "--set", "final_eval_episodes=0"]


def records(path: Path):
    """The records of a W&B transaction log (RUN.wandb): LevelDB's log format (32 KiB blocks
    of chunks, each with a 7-byte header: CRC, length, type) after a 7-byte ``:W&B`` header,
    each record a ``wandb_internal_pb2.Record``. wandb 0.32 ships no Python reader of it."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    pos, block, pending = 7, 32768, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:  # a block's tail too short for a header is padding
            pos += left
            continue
        length, kind = int.from_bytes(data[pos + 4:pos + 6], "little"), data[pos + 6]
        pending += data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):  # a whole record, or the last chunk of one
            record = pb.Record()
            record.ParseFromString(pending)
            pending = b""
            yield record


def _items(update) -> dict:
    return {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in update}


def read_wandb_run(folder: Path) -> dict:
    """What an offline run folder holds: the run (project, group, name, config), the logged
    history rows and the final summary."""
    (log,) = folder.glob("run-*.wandb")
    out = {"history": [], "summary": {}}
    for r in records(log):
        kind = r.WhichOneof("record_type")
        if kind == "run":
            out.update(project=r.run.project, group=r.run.run_group, name=r.run.display_name,
                       config={k: v for k, v in _items(r.run.config.update).items() if k != "_wandb"})
        elif kind == "history":
            out["history"].append(_items(r.history.item))
        elif kind == "summary":
            out["summary"].update(_items(r.summary.update))
    return out


@pytest.fixture
def offline(tmp_path, monkeypatch) -> Path:
    pytest.importorskip("wandb")
    where = tmp_path / "wandb-dir"
    where.mkdir()
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(where))
    monkeypatch.setenv("WANDB_SILENT", "true")
    return where


def _runs(where: Path) -> list[Path]:
    return sorted((where / "wandb").glob("offline-run-*"))


def test_train_logs_the_tensorboard_scalars_the_config_the_intuition_and_the_result(offline, tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", "--intuition", "cartpole", *TINY, "--wandb",
                 "--wandb-project", "proj", "--out", str(out)]) == 0
    (folder,) = _runs(offline)
    got = read_wandb_run(folder)
    assert (got["project"], got["name"]) == ("proj", "run")
    rows = runlog.read_metrics(out / runlog.METRICS_FILE)
    assert len(rows) == 2 and len(got["history"]) == 2
    for row, logged in zip(rows, got["history"], strict=True):
        parsed = {k: (float(v) if v != "" else None) for k, v in row.items()}
        expected = runlog.tagged_scalars(parsed)  # what TensorBoardLog writes, tag for tag
        assert logged["global_step"] == int(row["steps"])
        scalars = {k: v for k, v in logged.items() if not k.startswith("_") and k != "global_step"}
        assert scalars.keys() == expected.keys()
        for tag, value in expected.items():
            assert math.isclose(scalars[tag], value, rel_tol=1e-9, abs_tol=1e-12), tag
    assert "rollout/ep_rew_mean" in scalars and "train/intuition_loss" in scalars
    config = got["config"]
    assert config["env_id"] == "CartPole-v1" and config["num_steps"] == 64
    assert config["intuition_text"] == Path(config["intuition"]).read_text()
    assert got["summary"]["result"] == json.loads((out / runlog.RESULT_FILE).read_text())


def test_a_resumed_run_goes_on_logging_to_the_same_wandb_run(offline, tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", *TINY, "--wandb", "--out", str(out)]) == 0
    (out / runlog.RESULT_FILE).unlink()  # as if it had been killed before its result
    assert main(["train", "--resume", str(out), "--wandb", "-q"]) == 0
    ids = {log.stem.removeprefix("run-") for p in _runs(offline) for log in p.glob("run-*.wandb")}
    assert len(_runs(offline)) == 2  # one folder per process, both of the one W&B run
    assert ids == {(out / runlog.WANDB_ID_FILE).read_text().strip()}


def test_bench_makes_one_wandb_run_per_grid_run_grouped_by_row(capsys):
    pytest.importorskip("wandb")
    assert main(["bench", "--dry-run", "--rows", "cartpole", "cartpole_angvel", "--variants",
                 "vanilla", "shire", "--seeds", "1", "--wandb", "--wandb-project", "p"]) == 0
    lines = capsys.readouterr().out.splitlines()
    groups = {line.split()[0]: line.split("--wandb-group ")[1].split()[0] for line in lines}
    assert groups == {"CartPole-v1__vanilla__s0": "cartpole",
                      "CartPole-v1__shire__cartpole__s0": "cartpole",
                      "CartPole-v1__shire__cartpole_angvel__s0": "cartpole_angvel"}
    assert all("--wandb-project p" in line for line in lines)


def test_the_grid_record_does_not_hold_the_tracking_flags(tmp_path):
    from dataclasses import replace

    from shire_dsl.bench.grid import RunSpec, record_from_result

    spec = replace(RunSpec("k", "CartPole-v1", "vanilla", None, 0, 100), tracking=("--wandb",))
    assert spec.command(tmp_path)[-1] == "--wandb"
    assert spec.command(tmp_path, resume=True)[-1] == "--wandb"
    assert "tracking" not in record_from_result(spec, tmp_path, {})


def test_without_the_package_the_error_names_the_extra(monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "wandb" else real(name, *a))
    for argv in (["train", "--env", "CartPole-v1", "--wandb", "--print-config"],
                 ["bench", "--dry-run", "--rows", "cartpole", "--wandb"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "pip install 'shire-dsl[wandb]'" in err


def test_wandb_project_without_wandb_is_refused(capsys):
    assert main(["train", "--env", "CartPole-v1", "--wandb-project", "p", "--print-config"]) == 2
    assert "--wandb-project names where W&B logs; it needs --wandb" in capsys.readouterr().err


def test_a_wandb_that_fails_to_start_leaves_no_run_behind(tmp_path, monkeypatch, capsys):
    pytest.importorskip("wandb")

    def refuse(*args, **kwargs):
        raise ValueError("--wandb: cannot start (no API key)")

    monkeypatch.setattr(runlog, "WandbLog", refuse)
    out = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", *TINY, "--wandb", "--out", str(out)]) == 2
    assert "cannot start" in capsys.readouterr().err
    assert not out.exists()  # so that the same command works once W&B does
