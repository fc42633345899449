"""`lander-hil mocap URI --bodies cf1,pad`: is the motion capture seeing what we need, fast enough?

The first command to run in the lab: a live view per body of rate, latency, age, dropouts, jumps
and the last pose.  Exits 1 if a body never arrives (within --wait, or by the end) or has gone
stale, listing the names the mocap system announced, so a misspelt rigid body is obvious.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time

HELP = "live view of motion-capture bodies: rate, latency, age, dropouts, last pose"

#: Said before a sim:// view: its drone starts in the air with nothing flying it.
SIM_NOTE = ("sim:// is the simulated world alone: no controller flies its drone, so it starts at the "
            "scenario's airborne start and falls to the floor within seconds, while the pad follows its "
            "path.  To see it flown: `lander-hil sim` plus `lander-hil fly`, or `lander-hil fly --dry-run`.")

#: A body whose last sample is older than this at the end counts as missing (s).
STALE_AFTER_S = 1.0
REFRESH_S = 0.5


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("uri", help="mocap URI: vrpn://host[:port], vrpn+tcp://host[:port], udp://bind:port, "
                                    "vicon://host, optitrack://host, qualisys://host, sim://spl")
    parser.add_argument("--bodies", default="cf1,pad", help="comma-separated rigid-body names (default cf1,pad)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: run until Ctrl-C)")
    parser.add_argument("--wait", type=float, default=5.0, metavar="S",
                        help="give up if a body has not appeared after S seconds (default 5)")


def _fmt_ms(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value * 1000:.1f}"


def render(stats: dict, now_label: str) -> list[str]:
    """Table lines of per-body statistics (pure, for the live view and the tests)."""
    from lander_hil.types import euler_from_quat
    lines = [f"{now_label}  {'body':<12} {'rate Hz':>8} {'lat ms':>7} {'age ms':>8} {'drops':>6} {'jumps':>6} "
             f"{'bad':>5}  last pose x y z (m), yaw (deg)"]
    for body, s in stats.items():
        pose = s.last_pose
        where = "(none yet)" if pose is None else (
            f"{pose.position.x:+.3f} {pose.position.y:+.3f} {pose.position.z:+.3f}  "
            f"{math.degrees(euler_from_quat(pose.orientation).z):+6.1f}")
        lines.append(f"{'':{len(now_label)}}  {body:<12} {s.rate_hz:8.1f} {_fmt_ms(s.latency_s):>7} "
                     f"{_fmt_ms(s.age_s):>8} {s.dropouts:6d} {s.jumps:6d} {s.rejected:5d}  {where}")
    return lines


async def _watch(args: argparse.Namespace, bodies: list[str]) -> int:
    from lander_hil.mocap import MocapError, open_mocap
    from lander_hil.cli import UserError
    try:
        source = open_mocap(args.uri, bodies)
    except MocapError as exc:
        raise UserError(str(exc)) from None
    tty = sys.stdout.isatty()
    if args.uri.startswith("sim://"):
        print(SIM_NOTE, flush=True)
    start = time.monotonic()
    drawn = 0
    async with source:
        async def drain() -> None:
            async for _ in source:
                pass
        consumer = asyncio.create_task(drain())
        try:
            while True:
                left = REFRESH_S if args.duration is None else args.duration - (time.monotonic() - start)
                await asyncio.wait([consumer], timeout=max(0.01, min(REFRESH_S, left)))
                if consumer.done():
                    consumer.result()  # raises the source's error
                elapsed = time.monotonic() - start
                stats = source.stats()
                lines = render(stats, f"{elapsed:6.1f}s")
                if tty and drawn:
                    sys.stdout.write(f"\x1b[{drawn}F\x1b[J")
                sys.stdout.write("\n".join(lines) + "\n")
                sys.stdout.flush()
                drawn = len(lines)
                never = [b for b, s in stats.items() if s.count == 0]
                if never and elapsed >= args.wait:
                    break
                if args.duration is not None and elapsed >= args.duration:
                    break
        except MocapError as exc:
            print(f"lander-hil mocap: {exc}", file=sys.stderr)
            return 1
        finally:
            consumer.cancel()
        stats = source.stats()
        names = source.announced_summary()
    missing = [b for b, s in stats.items() if s.count == 0]
    stale = [b for b, s in stats.items() if s.count and s.age_s > STALE_AFTER_S]
    if missing or stale:
        if missing:
            print(f"lander-hil mocap: no pose received for {', '.join(missing)}; "
                  f"the mocap system announced: {names}", file=sys.stderr)
        if stale:
            print(f"lander-hil mocap: {', '.join(stale)} stopped arriving (last pose over {STALE_AFTER_S:.0f} s old)",
                  file=sys.stderr)
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    from lander_hil.cli import UserError
    bodies = [b.strip() for b in args.bodies.split(",") if b.strip()]
    if not bodies:
        raise UserError("--bodies needs at least one name, e.g. --bodies cf1,pad")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration}")
    if not (math.isfinite(args.wait) and args.wait > 0):
        raise UserError(f"--wait must be a positive number of seconds, got {args.wait}")
    return asyncio.run(_watch(args, bodies))
