"""``shire export``: a trained run as ONNX, a torch.export program, TorchScript or an SB3 model
(raw obs -> action)."""

from __future__ import annotations

import argparse
from pathlib import Path

from shire_dsl.cli import UsageError, env_kwargs


def register(sub: argparse._SubParsersAction) -> None:
    x = sub.add_parser(
        "export", help="export a trained run's policy (ONNX, torch.export, TorchScript, SB3)",
        description="Export the saved policy of a run directory. The exported graph takes RAW "
                    "observations (float32 [B, obs_dim], or int64 [B] for Discrete ones), "
                    "applies the run's frozen observation normaliser, and returns the "
                    "deterministic action (argmax, or the Gaussian mean clipped to the action "
                    "bounds). The batch dimension is dynamic.",
    )
    x.add_argument("run_dir", metavar="RUN_DIR")
    x.add_argument("--onnx", metavar="FILE", type=Path,
                   help="write ONNX (needs pip install 'shire-dsl[export]')")
    x.add_argument("--pt2", metavar="FILE", type=Path,
                   help="write a torch.export program (.pt2), loadable with "
                        "torch.export.load(FILE).module()")
    x.add_argument("--torchscript", metavar="FILE", type=Path,
                   help="write TorchScript (deprecated by PyTorch in favour of torch.export: "
                        "prefer --pt2; kept while torch ships TorchScript)")
    x.add_argument("--sb3", metavar="DIR", type=Path,
                   help="write an SB3 PPO model.zip (+ vecnormalize.pkl if the run normalised "
                        "observations); needs stable-baselines3")
    env_kwargs.add_flag(x, "laid over the run's own env_kwargs (the SB3 model's env)")
    x.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    if not (args.onnx or args.pt2 or args.torchscript or args.sb3):
        raise UsageError("nothing to export: give --onnx FILE, --pt2 FILE, --torchscript FILE "
                         "and/or --sb3 DIR")
    from shire_dsl.export import (
        DeployedPolicy,
        export_onnx,
        export_pt2,
        export_sb3,
        export_torchscript,
        load_agent,
    )
    from shire_dsl.ppo.config import ConfigError

    if not (Path(args.run_dir) / "config.toml").is_file():
        raise UsageError(f"{args.run_dir}: not a run directory (no config.toml)")
    try:
        agent = load_agent(args.run_dir, env_kwargs.parse(args.env_kwargs))
    except (FileNotFoundError, ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    policy = DeployedPolicy(agent)
    try:
        if args.pt2:
            print(f"wrote {export_pt2(policy, args.pt2)}")
        if args.torchscript:
            print(f"wrote {export_torchscript(policy, args.torchscript)}")
        if args.onnx:
            print(f"wrote {export_onnx(policy, args.onnx)}")
        if args.sb3:
            for path in export_sb3(agent, args.sb3):
                print(f"wrote {path}")
    except ModuleNotFoundError as exc:
        raise UsageError(str(exc)) from None
    return 0
