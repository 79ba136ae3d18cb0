"""examples/sb3_zoo: the Zoo's own ``--gym-packages shire_dsl.sb3`` in place of a wrapper script,
checked the way the Zoo reads the file (without rl_zoo3 installed), and the same file read by
``shire train --hyperparams``."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from shire_dsl.ppo.zoo import parse_literal, read_entries

ROOT = Path(__file__).resolve().parents[2]
ZOO = ROOT / "examples" / "sb3_zoo"
COMMAND = ("python -m rl_zoo3.train --algo ppo --env CartPole-v1 --conf-file examples/sb3_zoo/ppo.yml "
           "--gym-packages shire_dsl.sb3")


def _entries():
    return read_entries((ZOO / "ppo.yml").read_text(), str(ZOO / "ppo.yml"))


def test_no_wrapper_script_and_the_command_is_documented():
    assert sorted(p.name for p in ZOO.iterdir()) == ["ppo.yml"]
    header = " ".join(line.lstrip("# ").rstrip("\\ ") for line in (ZOO / "ppo.yml").read_text().splitlines()
                      if line.startswith("#"))
    assert " ".join(COMMAND.split()) in " ".join(header.split())
    docs = " ".join((ROOT / "docs" / "sb3.md").read_text().split())
    assert "--gym-packages shire_dsl.sb3" in docs and "sb3_zoo/train.py" not in docs


def test_what_the_zoo_resolves_exists_once_gym_packages_imported_shire_dsl_sb3():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import A2C, PPO

    module = importlib.import_module("shire_dsl.sb3")  # what --gym-packages shire_dsl.sb3 does
    for key, entry in _entries().items():
        params = entry.values
        assert PPO.policy_aliases[params["policy"]] is module.IntuitionPolicy, key
        assert A2C.policy_aliases[params["policy"]] is module.IntuitionPolicy
        for name in params["callback"]:  # the Zoo's get_class_by_name: module path, then class
            mod, _, cls = name.rpartition(".")
            assert getattr(importlib.import_module(mod), cls) is module.IntuitionCallback
        intuition = parse_literal(params["policy_kwargs"])["intuition"]
        assert (ROOT / intuition).is_file()


def test_without_shire_dsl_sb3_the_alias_is_unknown():
    pytest.importorskip("stable_baselines3")
    code = "from stable_baselines3 import PPO; print('IntuitionPolicy' in PPO.policy_aliases)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"  # hence --gym-packages


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCar-v0"])
def test_shire_train_reads_the_same_file(env_id, capsys):
    from shire_dsl.cli import main

    assert main(["train", "--hyperparams", str(ZOO / "ppo.yml"), "--env", env_id, "--print-config"]) == 0
    out = capsys.readouterr().out
    stem = {"CartPole-v1": "cartpole_angvel", "MountainCar-v0": "mountaincar"}[env_id]
    assert f"{stem}.intuit" in out.split("intuition = ")[1].splitlines()[0]


@pytest.mark.slow
def test_the_zoo_runs_it_when_installed(tmp_path):
    pytest.importorskip("rl_zoo3")
    argv = [*COMMAND.split()[1:], "-n", "256", "--eval-freq", "-1", "-f", str(tmp_path), "--seed", "0"]
    done = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
