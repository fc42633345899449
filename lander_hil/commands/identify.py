"""`lander-hil identify LOG_DIR --out drones/mine.yaml [--base NAME]`: fit a drone model to a flight log.

From the drone's mocap poses and its logged motor commands (motors.csv: the link's motor block)
it estimates the thrust scale (or, with --fit-mass, the mass), the motor time constant and the
horizontal rotor drag, prints the fit quality and residuals, and writes the base model with those
values (and their sources) as a new drone file.

example: lander-hil identify flight_logs/20261214-231500-identify --out drones/mine.yaml --base cf21_mocap
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lander_hil.cli import UserError

HELP = "fit a drone model (thrust or mass, motor time constant, drag) to a flight log"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log_dir", metavar="LOG_DIR", help="flight log folder (with mocap.csv and motors.csv)")
    parser.add_argument("--out", required=True, metavar="FILE", help="drone file to write (e.g. drones/mine.yaml)")
    parser.add_argument("--base", default=None, metavar="NAME|FILE",
                        help="drone model to start from: its thrust map says how a command becomes rotor "
                             "speed (default: the model the log was simulated with, else cf2)")
    parser.add_argument("--name", default=None, help="name of the new model (default: the --out file's stem)")
    parser.add_argument("--mass-kg", type=float, default=None,
                        help="the drone's weighed take-off mass (kg); default the base model's")
    parser.add_argument("--fit-mass", action="store_true",
                        help="fit the mass and keep the base model's thrust curve (instead of fitting the thrust scale)")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args: argparse.Namespace) -> int:
    from lander_hil.config.drone import DroneConfigError, dump_drone, load_drone
    from lander_hil.identification.fit import IdentificationError, fit_drone
    from lander_hil.identification.flight_data import base_drone_of, flight_data_from_log, identified_drone
    from lander_hil.recording.flight_log import FlightLogError
    from lander_hil.sim.crazyflie_model import model_from_config

    out = Path(args.out)
    if out.suffix not in (".yaml", ".yml"):
        raise UserError(f"--out {out}: give a .yaml file name")
    if out.exists() and not args.force:
        raise UserError(f"--out {out} exists; pass --force to overwrite it")
    if args.mass_kg is not None and not (0.005 < args.mass_kg <= 2.0):
        raise UserError(f"--mass-kg must be between 0.005 and 2 kg, got {args.mass_kg}")
    if args.mass_kg is not None and args.fit_mass:
        raise UserError("--mass-kg and --fit-mass exclude each other: give the mass, or fit it")
    if not Path(args.log_dir).is_dir():
        raise UserError(f"{args.log_dir}: no such flight log folder")
    try:
        data, log = flight_data_from_log(args.log_dir)
    except (FlightLogError, IdentificationError) as exc:
        raise UserError(str(exc)) from None
    base_ref = args.base or base_drone_of(log) or "cf2"
    try:
        base_cfg = load_drone(base_ref)
        base = model_from_config(base_cfg)
    except DroneConfigError as exc:
        raise UserError(f"--base: {exc}") from None
    say = (lambda _line: None) if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    say(f"identify: {args.log_dir} against base {base.name} ({base.thrust_map} map)")
    try:
        fit = fit_drone(data, base, mass_kg=args.mass_kg, solve_for="mass" if args.fit_mass else "thrust",
                        progress=say)
    except IdentificationError as exc:
        print(f"lander-hil identify: {args.log_dir}: {exc}", file=sys.stderr)
        return 1
    for line in fit.summary_lines(base):
        print(line)
    try:
        drone = identified_drone(base_cfg, fit, name=args.name or out.stem, log_folder=args.log_dir)
        model_from_config(drone)                       # it must fly
    except (ValueError, DroneConfigError) as exc:
        print(f"lander-hil identify: the fitted values do not make a usable drone model: {exc}", file=sys.stderr)
        return 1
    path = dump_drone(drone, out, header=f"Identified by lander-hil identify from {args.log_dir}\n"
                                         f"base model: {base_ref}\n" + "\n".join(fit.summary_lines(base)))
    print(f"wrote {path} (use it with --drone {path})")
    return 0
