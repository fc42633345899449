#!/usr/bin/env python3
"""Hostile mocap senders, and the figures of how lander-hil's mocap client holds up against them.

    .venv/bin/python tools/hostile_mocap.py bench [--seconds 2]      # print the figures
    .venv/bin/python tools/hostile_mocap.py udp-flood --port P [--seconds S]
    .venv/bin/python tools/hostile_mocap.py vrpn-flood [--seconds S]  # prints its TCP port first

udp-flood: a udp:// (LHM1) bridge that sends, as fast as it can, frames of 15 bodies with new
names every frame plus a `cf1` that jumps 1 m on every frame.  vrpn-flood: a VRPN server for
`vrpn+tcp://` that re-describes sender 1 with a new name before every pose it sends from it,
and sends a `cf1` (sender 2) that jumps 1 m on every report, as fast as TCP takes it.  Point a
lander-hil (or any other) mocap client at them to see what a broken system does to it.

bench runs each flood against lander-hil's client in this process, with a 100 Hz stand-in
control tick on the same event loop, and prints: how many event-loop callbacks ran, the longest
and the 99th-percentile CPU time of one callback (this thread's CPU, so the figure does not
depend on what else the machine runs: it bounds how late the mocap can make a tick), the ticks
that ran, the names kept and counted past the cap, the growth of resident memory and the
warning lines logged.  tests/test_mocap_hostile.py asserts the same with margins.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import logging
import os
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: Tick period of the stand-in control loop (s).
TICK_S = 0.01


def udp_flood(port: int, seconds: float) -> None:
    from lander_hil.mocap.udp import encode_frame

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    end, i = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        i += 1
        bodies = {f"g{i}_{k}": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) for k in range(15)}
        bodies["cf1"] = ((float(i % 2), 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
        try:
            s.sendto(encode_frame(time.time(), bodies), ("127.0.0.1", port))
        except OSError:  # the receiver's buffer is full: that is the flood
            pass


def vrpn_flood(seconds: float) -> None:
    from lander_hil.protocols.vrpn import wire

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    print(listener.getsockname()[1], flush=True)
    conn, _ = listener.accept()

    def drain() -> None:  # the client's own descriptions and pings
        try:
            while conn.recv(65536):
                pass
        except OSError:
            pass

    threading.Thread(target=drain, daemon=True).start()
    now = time.time()
    conn.sendall(wire.COOKIE
                 + wire.encode_message(now, 0, wire.TYPE_DESCRIPTION, 0, wire.encode_name(wire.TYPE_POS_QUAT))
                 + wire.encode_message(now, 2, wire.SENDER_DESCRIPTION, 1, wire.encode_name("cf1")))
    end, i = time.monotonic() + seconds, 0
    try:
        while time.monotonic() < end:
            batch = []
            for _ in range(200):
                i += 1
                batch.append(wire.encode_message(now, 1, wire.SENDER_DESCRIPTION, i, wire.encode_name(f"ghost{i}")))
                batch.append(wire.encode_message(now, 1, 0, i, wire.POS_QUAT.pack(0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 1)))
                batch.append(wire.encode_message(now, 2, 0, i,
                                                 wire.POS_QUAT.pack(0, 0, float(i % 2), 0.0, 1.0, 0, 0, 0, 1)))
            conn.sendall(b"".join(batch))
    except OSError:
        pass


class CallbackCpu:
    """Records the CPU time (this thread's) of every event-loop callback while `measuring`."""

    def __init__(self) -> None:
        self.measuring = False
        self.durations_s: list[float] = []
        self.longest_s = 0.0
        self.longest = ""
        self._original = asyncio.events.Handle._run

    def percentile_s(self, q: float) -> float:
        ordered = sorted(self.durations_s)
        return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else 0.0

    def __enter__(self) -> "CallbackCpu":
        original, timer = self._original, self

        def timed_run(handle: asyncio.Handle) -> None:
            start = time.thread_time()
            try:
                original(handle)
            finally:
                if timer.measuring:
                    took = time.thread_time() - start
                    if took > timer.longest_s:
                        timer.longest_s, timer.longest = took, repr(handle)[:120]
                    timer.durations_s.append(took)

        asyncio.events.Handle._run = timed_run  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.events.Handle._run = self._original  # type: ignore[method-assign]


async def ticks_while(duration_s: float, cpu: CallbackCpu) -> int:
    """Ticks run by a TICK_S-period task on this loop in `duration_s`, with callbacks measured.
    A full garbage collection is done and the heap frozen first, as the flight service does
    before takeoff: a collection is no mocap work."""
    loop = asyncio.get_running_loop()
    gc.collect()
    gc.freeze()
    cpu.measuring = True
    ticks = 0
    end = loop.time() + duration_s
    try:
        while loop.time() < end:
            await asyncio.sleep(TICK_S)
            ticks += 1
    finally:
        cpu.measuring = False
        gc.unfreeze()
    return ticks


def rss_bytes() -> int:
    """Resident memory of this process now (Linux)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def drain(source: Any) -> asyncio.Task:
    async def consume() -> None:
        async for _ in source:
            pass
    return asyncio.create_task(consume())


class _Count(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.jump_lines = 0
        self.lines = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.lines += 1
        self.jump_lines += "implausible jump" in record.getMessage()


async def _bench_one(kind: str, seconds: float) -> dict[str, Any]:
    from lander_hil.mocap import open_mocap

    here = str(Path(__file__).resolve())
    counter = _Count()
    logging.getLogger("lander_hil.mocap").addHandler(counter)
    logging.getLogger("lander_hil.mocap").propagate = False
    try:
        if kind == "udp":
            source = open_mocap("udp://127.0.0.1:0", ["cf1", "pad"])
            await source.__aenter__()
            await asyncio.wait_for(source.bound.wait(), 5.0)
            sender = await asyncio.create_subprocess_exec(sys.executable, here, "udp-flood", "--port",
                                                          str(source.port), "--seconds", str(seconds + 1.0))
        else:
            sender = await asyncio.create_subprocess_exec(sys.executable, here, "vrpn-flood", "--seconds",
                                                          str(seconds + 1.0), stdout=asyncio.subprocess.PIPE)
            assert sender.stdout is not None
            port = int(await asyncio.wait_for(sender.stdout.readline(), 30.0))
            source = open_mocap(f"vrpn+tcp://127.0.0.1:{port}", ["cf1", "pad"])
            await source.__aenter__()
            await asyncio.wait_for(source.connected.wait(), 10.0)
        consumer = drain(source)
        await asyncio.sleep(0.5)
        before = rss_bytes()
        with CallbackCpu() as cpu:
            ticks = await ticks_while(seconds, cpu)
        grown = rss_bytes() - before
        consumer.cancel()
        stats = source.stats()["cf1"]
        result = {"callbacks": len(cpu.durations_s), "longest_ms": cpu.longest_s * 1e3,
                  "p99_ms": cpu.percentile_s(0.99) * 1e3, "longest": cpu.longest, "ticks": ticks,
                  "kept": len(source.announced_bodies), "past_cap": source.announced_overflow,
                  "jumps": stats.jumps, "jump_lines": counter.jump_lines, "warning_lines": counter.lines,
                  "rss_mib": grown / 2**20}
        await source.close()
        if sender.returncode is None:
            sender.kill()
        await sender.wait()
        return result
    finally:
        logging.getLogger("lander_hil.mocap").removeHandler(counter)
        logging.getLogger("lander_hil.mocap").propagate = True


def bench(seconds: float) -> None:
    print(f"{seconds:g} s of each flood; a {1 / TICK_S:.0f} Hz tick on the client's event loop")
    for kind, label in (("udp", "udp:// bridge, 16 bodies per datagram, 15 new names each"),
                        ("vrpn", "vrpn+tcp:// server re-describing one sender per pose")):
        r = asyncio.run(_bench_one(kind, seconds))
        print(f"  {label}:")
        print(f"    {r['callbacks']} event-loop callbacks; CPU per callback: longest {r['longest_ms']:.2f} ms "
              f"({r['longest']}), p99 {r['p99_ms']:.2f} ms")
        print(f"    {r['ticks']} of {seconds / TICK_S:.0f} ticks ran (wall clock: includes what else the machine runs)")
        print(f"    names kept {r['kept']}, counted past the cap {r['past_cap']}; resident memory "
              f"{r['rss_mib']:+.1f} MiB")
        print(f"    cf1 jumps {r['jumps']}, 'implausible jump' lines {r['jump_lines']} "
              f"(warning lines in all: {r['warning_lines']})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    b = sub.add_parser("bench", help="print the figures")
    b.add_argument("--seconds", type=float, default=2.0)
    u = sub.add_parser("udp-flood", help="flood a udp:// mocap listener")
    u.add_argument("--port", type=int, required=True)
    u.add_argument("--seconds", type=float, default=10.0)
    v = sub.add_parser("vrpn-flood", help="serve a flooding VRPN server (vrpn+tcp://); prints its port")
    v.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    if args.what == "bench":
        bench(args.seconds)
    elif args.what == "udp-flood":
        udp_flood(args.port, args.seconds)
    else:
        vrpn_flood(args.seconds)


if __name__ == "__main__":
    main()
