"""One vocabulary across the commands (shire_dsl/cli/vocab.py, docs/cli.md): -o/--out for
every writer, --format json for machine-readable output, -q quiet, an intuition by path,
shipped name or 'default', every default in --help, and the old spellings as warning
aliases."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from shire_dsl.cli import build_parser, main
from shire_dsl.cli.vocab import HelpFormatter

ROOT = Path(__file__).resolve().parents[1]
WRITERS = ("train", "compile", "new", "fit", "explain", "export", "bench")
JSON_OUTPUTS = ("check", "rollout", "explain", "eval")


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {s: a for a in parser._actions for s in a.option_strings}


@pytest.mark.parametrize("command", WRITERS)
def test_every_writer_takes_o_and_out(command: str):
    opts = _options(_commands()[command])
    assert opts["-o"] is opts["--out"]


@pytest.mark.parametrize("command", JSON_OUTPUTS)
def test_machine_readable_output_is_format_json(command: str):
    fmt = _options(_commands()[command])["--format"]
    assert set(fmt.choices) == {"text", "json"} and fmt.default == "text"


def test_quiet_is_q_wherever_it_exists_and_means_the_same():
    for name, parser in _commands().items():
        opts = _options(parser)
        if "--quiet" in opts or "-q" in opts:
            assert opts["-q"] is opts["--quiet"], name
            assert opts["-q"].help == "no progress, notes or warnings: errors and results only"


def test_help_shows_every_default():
    formatter = HelpFormatter("x")
    for name, parser in _commands().items():
        for action in parser._actions:
            if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
                continue
            shown = formatter._get_help_string(action)
            unset = action.default in (None, False) or action.default == []
            if action.option_strings and not unset:
                assert "default" in shown, (name, action.option_strings, shown)
    text = {name: " ".join(p.format_help().split()) for name, p in _commands().items()}
    for name, flag in [("train", "--seed S (default:"), ("train", "--num-envs N parallel envs "
                       "(default:"), ("train", "(default: the env's preset)"),
                       ("rollout", "episodes per policy (default: 10)"),
                       ("explain", "(default: the seed of the run's final evaluation"),
                       ("eval", "(default: the run's final_eval_episodes")]:
        assert flag in text[name], (name, flag)
    assert "shire train --set KEY=VALUE" in text["bench"]  # bench --set next to train --set
    assert "shire bench --set ENV:KEY=VALUE" in text["train"]


def test_stop_on_solve_has_an_off_switch():
    parser = build_parser()
    on = parser.parse_args(["train", "--env", "CartPole-v1", "--stop-on-solve"])
    off = parser.parse_args(["train", "--env", "CartPole-v1", "--no-stop-on-solve"])
    unset = parser.parse_args(["train", "--env", "CartPole-v1"])
    assert (on.stop_on_solve, off.stop_on_solve, unset.stop_on_solve) == (True, False, None)


def test_stop_on_solve_off_reaches_the_config(capsys):
    assert main(["train", "--env", "CartPole-v1", "--config",
                 str(ROOT / "examples" / "lunarlander_shire.toml"), "--env", "LunarLander-v3",
                 "--no-stop-on-solve", "--print-config"]) == 0
    assert "stop_on_solve = false" in capsys.readouterr().out


def test_a_shipped_name_works_wherever_an_intuition_is_read(tmp_path, capsys):
    assert main(["rollout", "cartpole", "--episodes", "1", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert Path(out["file"]).name == "cartpole.intuit" and out["episodes"] == 1
    assert main(["check", "cartpole_angvel"]) == 0
    assert "cartpole_angvel.intuit: ok" in capsys.readouterr().out
    assert main(["inspect", "taxi.intuit", "--obs=0"]) == 0
    assert main(["compile", "cartpole", "-o", str(tmp_path / "k"), "-q"]) == 0
    assert (tmp_path / "k" / "cartpole.py").is_file()
    capsys.readouterr()
    assert main(["check", "no_such_intuition"]) == 2
    err = capsys.readouterr().err
    assert "no_such_intuition: no such file or directory, and not a shipped intuition" in err
    assert "cartpole_angvel" in err  # the names that are shipped


def test_inspect_takes_a_directory(tmp_path, capsys):
    for name in ("cartpole", "taxi"):
        (tmp_path / f"{name}.intuit").write_text((ROOT / "intuitions" / f"{name}.intuit").read_text())
    assert main(["inspect", str(tmp_path), "--dot"]) == 0
    out = capsys.readouterr().out
    assert f"== {tmp_path / 'cartpole.intuit'}" in out and f"== {tmp_path / 'taxi.intuit'}" in out
    assert out.count("digraph") == 2


def test_check_q_prints_errors_only(capsys):
    lunar = ROOT / "intuitions" / "lunarlander.intuit"
    assert main(["check", str(lunar)]) == 0
    assert ": warning: " in capsys.readouterr().err  # the file has a warning ...
    assert main(["check", "-q", str(lunar)]) == 0
    assert capsys.readouterr() == ("", "")  # ... that -q keeps to itself


@pytest.mark.parametrize("argv, old, new", [
    (["compile", "cartpole", "--output", "{tmp}/k"], "--output", "-o/--out"),
    (["rollout", "cartpole", "--episodes", "1", "--json"], "--json", "--format json"),
    (["new", "--env", "CartPole-v1", "--output", "{tmp}/n.intuit"], "--output", "-o/--out"),
])
def test_old_spellings_still_work_with_a_warning(argv, old, new, tmp_path, capsys):
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 0
    out, err = capsys.readouterr()
    assert f"warning: {old} is deprecated and will be removed; use {new}" in err
    if old == "--json":
        assert json.loads(out)["episodes"] == 1
    elif argv[0] == "compile":
        assert (tmp_path / "k" / "cartpole.pt").is_file()
    else:
        assert (tmp_path / "n.intuit").is_file()


def test_export_old_flags_are_aliases_of_out():
    parser = build_parser()
    args = parser.parse_args(["export", "RUN", "-o", "p.onnx", "-o", "p.pt2", "-o", "sb3dir"])
    from shire_dsl.cli.export_cmds import _kind

    assert [_kind(p) for p in args.targets] == ["onnx", "pt2", "sb3"]
    assert _options(_commands()["export"])["--onnx"].help == argparse.SUPPRESS
    assert main(["export", "RUN", "-o", "p.zip2"]) == 2  # no such run: a usage error first


def test_docs_cli_md_lists_every_command_and_flag():
    doc = (ROOT / "docs" / "cli.md").read_text()
    for name, parser in _commands().items():
        assert f"### `shire {name}`" in doc, name
        section = doc.split(f"### `shire {name}`")[1].split("### `shire ")[0]
        for action in parser._actions:
            if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
                continue
            for flag in action.option_strings:
                assert f"`{flag}`" in section, (name, flag)
