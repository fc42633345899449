"""`lander-hil sim`: the simulated world in real time, served as a Crazyflie (CRTP over UDP) and a
VRPN motion-capture server, so unmodified cflib scripts and `lander-hil fly` run against it.

A thin wrapper over the simulated lab (`lander_hil.lab.serve`), which the dry run also starts.

example: lander-hil sim --flight flights/lmpl.yaml --port 19850 --vrpn-port 3883
"""

from __future__ import annotations

import argparse

from lander_hil.lab.serve import add_lab_arguments

HELP = "run the simulated Crazyflie (udp://) and simulated VRPN mocap in real time"


def configure(parser: argparse.ArgumentParser) -> None:
    add_lab_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from lander_hil.cli import UserError
    from lander_hil.lab.serve import LabSettings, LabSetupError, run_lab

    try:
        run_lab(LabSettings.from_args(args))
    except LabSetupError as exc:
        raise UserError(str(exc)) from None
    return 0
