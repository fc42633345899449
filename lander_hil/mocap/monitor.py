"""A live view of a mocap source: per body rate, latency, age, dropouts, jumps and the last pose.

What `lander-hil mocap` shows (commands/mocap.py parses the flags and opens the source): the table
is redrawn every `REFRESH_S`; the view ends after `duration_s`, or once `wait_s` has passed with a
body never seen, and says which bodies never arrived or went stale, listing the names the mocap
system announced, so a misspelt rigid body is obvious.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time

from lander_hil.mocap.source import MocapError, MocapSource
from lander_hil.types import euler_from_quat

#: Said before a sim:// view: its drone starts in the air with nothing flying it.
SIM_NOTE = ("sim:// is the simulated world alone: no controller flies its drone, so it starts at the "
            "scenario's airborne start and falls to the floor within seconds, while the pad follows its "
            "path.  To see it flown: `lander-hil sim` plus `lander-hil fly`, or `lander-hil fly --dry-run`.")

#: A body whose last sample is older than this at the end counts as missing (s).
STALE_AFTER_S = 1.0
REFRESH_S = 0.5


def _fmt_ms(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value * 1000:.1f}"


def render(stats: dict, now_label: str) -> list[str]:
    """Table lines of per-body statistics (pure, for the live view and the tests)."""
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


async def watch(source: MocapSource, *, duration_s: float | None, wait_s: float, simulated: bool = False) -> int:
    """Show `source`'s bodies until `duration_s` (None: until cancelled or Ctrl-C), or until a body has
    not appeared within `wait_s` (s); 0 when every body arrived and is fresh at the end, else 1."""
    tty = sys.stdout.isatty()
    if simulated:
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
                left = REFRESH_S if duration_s is None else duration_s - (time.monotonic() - start)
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
                if never and elapsed >= wait_s:
                    break
                if duration_s is not None and elapsed >= duration_s:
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


