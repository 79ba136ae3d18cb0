"""``shire export``: a trained run as ONNX, a torch.export program, TorchScript or an SB3 model
(raw obs -> action)."""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import warnings
from collections.abc import Iterator
from pathlib import Path

from shire_dsl.cli import env_kwargs
from shire_dsl.cli.errors import UsageError
from shire_dsl.cli.runs import read_run
from shire_dsl.cli.vocab import add_force, add_quiet, alias, make_folder, writable


def register(sub: argparse._SubParsersAction) -> None:
    x = sub.add_parser(
        "export", help="export a trained run's policy (ONNX, torch.export, TorchScript, SB3)",
        description="Export the saved policy of a run directory. The exported graph takes RAW "
                    "observations (float32 [B, obs_dim], or int64 [B] for Discrete ones), "
                    "applies the run's frozen observation normaliser, and returns the "
                    "deterministic action (argmax, or the Gaussian mean clipped to the action "
                    "bounds). The batch dimension is dynamic.",
    )
    x.add_argument("run_dir", metavar="RUN_DIR",
                   help="the run directory whose policy is exported (shire train --out)")
    x.add_argument("-o", "--out", dest="targets", action="append", type=Path, default=[],
                   metavar="PATH",
                   help="write here, the format by the name (repeatable): FILE.onnx (ONNX, "
                        "needs pip install 'shire-dsl[export]'), FILE.pt2 (torch.export, load "
                        "with torch.export.load(FILE).module()), FILE.pt (TorchScript, "
                        "deprecated by PyTorch: prefer .pt2), or a directory (an SB3 PPO "
                        "model.zip, + vecnormalize.pkl if the run normalised observations; "
                        "needs stable-baselines3)")
    add_quiet(x)
    add_force(x, "a PATH (or an SB3 DIR's model.zip)")
    for kind, what in (("onnx", "FILE.onnx"), ("pt2", "FILE.pt2"), ("torchscript", "FILE.pt"),
                       ("sb3", "DIR")):
        alias(x, f"--{kind}", f"-o {what}", kind, type=Path, metavar="PATH")
    env_kwargs.add_flag(x, "laid over the run's own env_kwargs (the SB3 model's env)")
    x.set_defaults(func=run_export)


KINDS = ("onnx", "pt2", "torchscript", "sb3")
_SUFFIXES = {".onnx": "onnx", ".pt2": "pt2", ".pt": "torchscript", ".ts": "torchscript"}


def _kind(path: Path) -> str:
    """The export format a name asks for: by its suffix; no suffix (or a directory): SB3."""
    if path.suffix.lower() in _SUFFIXES:
        return _SUFFIXES[path.suffix.lower()]
    if path.suffix and not path.is_dir():
        raise UsageError(f"-o {path}: unknown export format {path.suffix!r} (name a .onnx, .pt2 "
                         "or .pt file, or a directory for an SB3 model)")
    return "sb3"


def run_export(args: argparse.Namespace) -> int:
    targets = [(_kind(p), p) for p in args.targets] + [
        (k, getattr(args, k)) for k in KINDS if getattr(args, k, None) is not None]
    if not targets:
        raise UsageError("nothing to export: give -o FILE.onnx, -o FILE.pt2, -o FILE.pt and/or "
                         "-o DIR (an SB3 model)")
    kwargs = env_kwargs.parse(args.env_kwargs)
    read_run(args.run_dir, kwargs)  # a run, its env and its checkpoint, before any folder is made
    for kind, path in targets:  # before the policy is loaded: refuse in one line, or make the folder
        _check_target(kind, path, args.force)
    from shire_dsl.export import (
        DeployedPolicy,
        export_onnx,
        export_pt2,
        export_sb3,
        export_torchscript,
        load_agent,
    )
    from shire_dsl.ppo.config import ConfigError

    try:
        agent = load_agent(args.run_dir, kwargs)
    except (FileNotFoundError, ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    policy = DeployedPolicy(agent)
    writers = {"pt2": lambda p: [export_pt2(policy, p)],
               "torchscript": lambda p: [export_torchscript(policy, p)],
               "onnx": lambda p: [export_onnx(policy, p)], "sb3": lambda p: export_sb3(agent, p)}
    try:
        for kind, path in targets:
            with _silenced(args.quiet):
                wrote = writers[kind](path)
            for p in wrote:
                if not args.quiet:
                    print(f"wrote {p}")
    except ModuleNotFoundError as exc:
        raise UsageError(str(exc)) from None
    return 0


SB3_FILES = ("model.zip", "vecnormalize.pkl")


def _check_target(kind: str, path: Path, force: bool) -> None:
    if kind != "sb3":
        writable(path, force)
        return
    if path.exists() and not path.is_dir():
        raise UsageError(f"-o {path}: is a file; an SB3 model is written into a folder")
    taken = [path / n for n in SB3_FILES if (path / n).exists()]
    if taken and not force:
        raise UsageError(f"-o {path}: {taken[0]} exists (pass --force to overwrite it)")
    make_folder(path, f"-o {path}")


@contextlib.contextmanager
def _silenced(quiet: bool) -> Iterator[None]:
    """With -q, what the exporters say (torch.onnx's progress on stdout, its logged
    warnings, SB3's and torch's Python warnings) is not shown; errors still raise."""
    if not quiet:
        yield
        return
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        logging.disable(logging.WARNING)
        try:
            yield
        finally:
            logging.disable(logging.NOTSET)
