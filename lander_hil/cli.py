"""`lander-hil` command line: one subcommand per module in `lander_hil.commands`.

Each command module defines `HELP` (one line), `configure(parser)` and `run(args) -> int`, and
keeps heavy imports (torch, pybullet, cflib) inside `run` so that `lander-hil --help` stays fast.
Exit codes: 0 success, 1 the flight/eval ran but failed its goal, 2 bad input (flags, files).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import math
import sys

#: Subcommands in the order `--help` lists them: name -> module under lander_hil.commands.
COMMANDS: dict[str, str] = {
    "fly": "fly",
    "sim": "sim",
    "mocap": "mocap",
    "params": "params",
    "eval": "eval",
    "train": "train",
    "sweep": "sweep",
    "export": "export",
    "replay": "replay",
    "identify": "identify",
}

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class UserError(Exception):
    """A problem with what the user gave us (flags, files): printed plainly, exit code 2."""


def check_positive_seconds(value: float, flag: str) -> float:
    """`value` if it is a positive, finite duration (s); else UserError naming `flag` (nan and inf too)."""
    if not (math.isfinite(value) and value > 0):
        raise UserError(f"{flag} must be a positive, finite number of seconds, got {value}")
    return value


def version_line() -> str:
    """'lander-hil 0.1.0 (Python 3.11.7)': what `lander-hil --version` prints."""
    from lander_hil import __version__

    return f"lander-hil {__version__} (Python {sys.version.split()[0]})"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lander-hil",
        description="Land a Crazyflie 2.x on a moving pad from a motion-capture ground station.")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="debug logging (also cflib's own messages, hidden otherwise)")
    parser.add_argument("--version", action="version", version=version_line())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(f"lander_hil.commands.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"lander_hil.commands.{module_name}":
                raise
            continue  # command not built yet
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s", datefmt="%H:%M:%S")
    if not args.verbose:
        # cflib logs every connection step at INFO and a failed connect as a WARNING with its
        # traceback pasted in; each command says what went wrong in one line of its own.
        logging.getLogger("cflib").setLevel(logging.ERROR)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return int(args._run(args) or 0)
    except UserError as exc:
        print(f"lander-hil {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"lander-hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
