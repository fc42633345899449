"""`--firmware emulator|cffirmware`, shared by `sim`, `eval` and `fly --dry-run`.

`cffirmware` flies the Crazyflie firmware's own C controller (built by tools/build_cffirmware.sh)
in place of the emulation's; where the bindings are not importable the command stops before
anything starts, with exit 2 and how to build them.
"""

from __future__ import annotations

import argparse

from lander_hil.sim.onboard import FIRMWARE_ARG_HELP, FIRMWARE_CONTROLLERS


def add_firmware_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--firmware", default="emulator", choices=FIRMWARE_CONTROLLERS, help=FIRMWARE_ARG_HELP)


def check_firmware_argument(name: str) -> None:
    """UserError (exit 2) when `name` cannot fly here."""
    from lander_hil.cli import UserError

    if name == "cffirmware":
        from lander_hil.sim.onboard.cffirmware_controller import CffirmwareUnavailable, load_cffirmware

        try:
            load_cffirmware()
        except CffirmwareUnavailable as exc:
            raise UserError(str(exc)) from None
