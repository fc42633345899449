"""`lander-hil export CHECKPOINT model.pt`: turn a training checkpoint into a policy file."""

from __future__ import annotations

import argparse
import json

from lander_hil.cli import UserError

HELP = "export a stable-baselines3 checkpoint (td3/sac/ppo) to a TorchScript policy file (model.pt)"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="SB3 checkpoint zip, e.g. runs/ppo1/latest.zip")
    parser.add_argument("out", help="policy file to write, e.g. model.pt")
    parser.add_argument("--run-file", help="the run's run.json (default: found next to the checkpoint)")
    parser.add_argument("--action-scale-m", type=float,
                        help="action scale (m) if no run.json says it")
    parser.add_argument("--control-rate-hz", type=float,
                        help="policy rate (Hz) if no run.json says it")
    parser.add_argument("--notes", default="", help="free text stored in the file's training info")


def run(args: argparse.Namespace) -> int:
    from lander_hil.policy.export import export_checkpoint
    from lander_hil.policy.model_file import PolicyFileError, load_policy

    try:
        path = export_checkpoint(args.checkpoint, args.out, run_file=args.run_file,
                                 action_scale_m=args.action_scale_m, control_rate_hz=args.control_rate_hz,
                                 notes=args.notes)
        policy = load_policy(path)
    except PolicyFileError as exc:
        raise UserError(str(exc)) from None
    meta = json.loads(policy.metadata.to_json())
    t = meta["training"]
    print(f"wrote {path}: {t['algorithm']} policy, {t['steps']} steps, seed {t['seed']}, "
          f"action scale {meta['action_scale_m']} m, {meta['control_rate_hz']:g} Hz, "
          f"hidden {meta['hidden_sizes']}")
    return 0
