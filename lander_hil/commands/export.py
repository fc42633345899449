"""`lander-hil export CHECKPOINT model.pt`: turn a training checkpoint into a policy file; or
`lander-hil export POLICY.pt OUT.pt --pad-feedforward GAIN`: the same policy with a pad feedforward."""

from __future__ import annotations

import argparse
import json
import sys

from lander_hil.cli import UserError
from lander_hil.core.feedforward import DEFAULT_MAX_ACCEL_MPS2, DEFAULT_WINDOW_S

HELP = ("export a stable-baselines3 checkpoint (td3/sac/ppo) to a TorchScript policy file (model.pt), "
        "or give a policy file a pad-acceleration feedforward")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="SB3 checkpoint zip, e.g. runs/ppo1/latest.zip (or a policy file "
                                           "with --pad-feedforward)")
    parser.add_argument("out", help="policy file to write, e.g. model.pt")
    parser.add_argument("--run-file", help="the run's run.json (default: found next to the checkpoint)")
    parser.add_argument("--action-scale-m", type=float,
                        help="action scale (m) if no run.json says it")
    parser.add_argument("--control-rate-hz", type=float,
                        help="policy rate (Hz) if no run.json says it")
    parser.add_argument("--notes", default="", help="free text stored in the file's training info")
    ff = parser.add_argument_group("pad-acceleration feedforward (policy file format 5; core/feedforward.py)")
    ff.add_argument("--pad-feedforward", type=float, metavar="GAIN_S2",
                    help="setpoint lead on the pad's fitted acceleration (s^2; 0 removes it); the checkpoint "
                         "may then be a policy file, whose network is kept as it is")
    ff.add_argument("--pad-feedforward-window-s", type=float, default=None, metavar="S",
                    help=f"seconds of pad poses the acceleration is fitted over (default {DEFAULT_WINDOW_S:g})")
    ff.add_argument("--pad-feedforward-max-accel", type=float, default=None, metavar="MPS2",
                    help=f"largest acceleration fed forward, m/s^2 (default {DEFAULT_MAX_ACCEL_MPS2:g})")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from lander_hil.core.feedforward import PadFeedforward
    from lander_hil.policy.export import export_checkpoint
    from lander_hil.policy.model_file import PolicyFileError, load_policy, with_pad_feedforward

    feedforward = None
    if args.pad_feedforward is None:
        if args.pad_feedforward_window_s is not None or args.pad_feedforward_max_accel is not None:
            raise UserError("--pad-feedforward-window-s / --pad-feedforward-max-accel need --pad-feedforward GAIN")
    else:
        try:
            feedforward = PadFeedforward.from_settings(args.pad_feedforward, args.pad_feedforward_window_s,
                                                       args.pad_feedforward_max_accel)
        except ValueError as exc:
            raise UserError(f"--pad-feedforward: {exc}") from None
    try:
        if Path(args.checkpoint).suffix == ".pt":
            if args.pad_feedforward is None:
                raise UserError(f"{args.checkpoint} is a policy file already: give --pad-feedforward GAIN to "
                                "write it with a pad feedforward, or export a training checkpoint (.zip)")
            note = (f"pad feedforward {feedforward.gain_s2:g} s^2 over {feedforward.window_s:g} s, clamped at "
                    f"{feedforward.max_accel_mps2:g} m/s^2, added by lander-hil export" if feedforward
                    else "pad feedforward removed by lander-hil export")
            path = with_pad_feedforward(args.checkpoint, args.out, feedforward, note=note)
        else:
            override = {"pad_feedforward": feedforward} if args.pad_feedforward is not None else {}
            path = export_checkpoint(args.checkpoint, args.out, run_file=args.run_file,
                                     action_scale_m=args.action_scale_m, control_rate_hz=args.control_rate_hz,
                                     notes=args.notes, **override)
        policy = load_policy(path)
    except PolicyFileError as exc:
        raise UserError(str(exc)) from None
    if policy.metadata.pad_feedforward is not None and policy.metadata.action_filter_tau_s == 0.0:
        print(f"warning: {path} leads the pad but has no action filter: the lead was chosen for the robust "
              "policy with its 0.15 s filter, and on the default policy it flipped a nominal drone once in 100 "
              "LMPL landings (docs/robustness/feedforward.md); evaluate it (lander-hil eval, and --grid) "
              "before it flies", file=sys.stderr)
    meta = json.loads(policy.metadata.to_json())
    t = meta["training"]
    print(f"wrote {path}: {t['algorithm']} policy, {t['steps']} steps, seed {t['seed']}, "
          f"action scale {meta['action_scale_m']} m, {meta['control_rate_hz']:g} Hz, "
          f"hidden {meta['hidden_sizes']}"
          + (f", pad feedforward {policy.metadata.pad_feedforward.gain_s2:g} s^2" if policy.metadata.pad_feedforward else ""))
    return 0
