"""`lander-hil mocap URI --bodies cf1,pad`: is the motion capture seeing what we need, fast enough?

The first command to run in the lab: a live view per body of rate, latency, age, dropouts, jumps
and the last pose (`lander_hil.mocap.monitor`).  Exits 1 if a body never arrives (within --wait, or
by the end) or has gone stale, listing the names the mocap system announced, so a misspelt rigid
body is obvious.
"""

from __future__ import annotations

import argparse
import asyncio
import math

HELP = "live view of motion-capture bodies: rate, latency, age, dropouts, last pose"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("uri", help="mocap URI: vrpn://host[:port], vrpn+tcp://host[:port], udp://bind:port, "
                                    "vicon://host, optitrack://host, qualisys://host, sim://spl")
    parser.add_argument("--bodies", default="cf1,pad", help="comma-separated rigid-body names (default cf1,pad)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: run until Ctrl-C)")
    parser.add_argument("--wait", type=float, default=5.0, metavar="S",
                        help="give up if a body has not appeared after S seconds (default 5)")


def run(args: argparse.Namespace) -> int:
    from lander_hil.cli import UserError
    bodies = [b.strip() for b in args.bodies.split(",") if b.strip()]
    if not bodies:
        raise UserError("--bodies needs at least one name, e.g. --bodies cf1,pad")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration}")
    if not (math.isfinite(args.wait) and args.wait > 0):
        raise UserError(f"--wait must be a positive number of seconds, got {args.wait}")
    from lander_hil.mocap import MocapError, open_mocap
    from lander_hil.mocap.monitor import watch

    async def open_and_watch() -> int:
        try:
            source = open_mocap(args.uri, bodies)    # on the loop its sockets and tasks will run on
        except MocapError as exc:
            raise UserError(str(exc)) from None
        return await watch(source, duration_s=args.duration, wait_s=args.wait,
                           simulated=args.uri.startswith("sim://"))

    return asyncio.run(open_and_watch())
