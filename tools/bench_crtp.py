#!/usr/bin/env python
"""Figures of the simulated Crazyflie over loopback (prints them; asserts nothing).

  python tools/bench_crtp.py [--echoes 2000] [--setpoints 200] [--blast-s 2]

1. echo round trip (15:0, 9 bytes as cflib's latency ping) through `lander-hil sim`'s server
   while the SimRig runs in real time: p50 / p99;
2. time from sending a position setpoint datagram to the simulated controller using it
   (`ctrltarget.x` equal to the new x after a firmware update): p50 / p99;
3. setpoint + extpose packets per second: the sans-I/O decoder with the real FirmwareEmulator,
   and through UDP while the rig runs in real time (with the loss at that rate).
"""

from __future__ import annotations

import argparse
import os
import socket
import struct
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from crtp_harness import SimThread  # noqa: E402
from lander_hil.config.flight import load_flight  # noqa: E402
from lander_hil.protocols.crtp import codec as c  # noqa: E402
from lander_hil.protocols.crtp.simulated_crazyflie import SimulatedCrazyflie  # noqa: E402
from lander_hil.sim.firmware import FirmwareEmulator  # noqa: E402
from lander_hil.sim.rig import SimRig  # noqa: E402


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def bench_echo(s: SimThread, n: int) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", s.sim.crtp.port))
    sock.settimeout(1.0)
    rtts = []
    for _ in range(n):
        t0 = time.perf_counter()
        sock.send(c.encode_echo(b"\0" + struct.pack("<d", t0)))
        while True:
            reply = sock.recv(64)
            if reply[0] >> 4 == c.Port.LINK and reply[0] & 3 == c.LINK_ECHO:
                break
        rtts.append((time.perf_counter() - t0) * 1e6)
    sock.close()
    print(f"echo round trip (loopback, rig running): p50 {pct(rtts, .5):.0f} us, "
          f"p99 {pct(rtts, .99):.0f} us, max {max(rtts):.0f} us  (n={n})")


def bench_setpoint_effect(s: SimThread, n: int) -> None:
    fw = s.rig.firmware
    pending: dict[str, float] = {}
    seen: list[float] = []
    done = threading.Event()

    def hook() -> None:                                    # runs on the sim loop thread
        want = pending.get("x")
        if want is not None and abs(fw.log_value("ctrltarget.x") - want) < 1e-4:
            seen.append(time.perf_counter() - pending.pop("t0"))
            pending.pop("x")
            done.set()
    s.call(lambda: s.sim.after_advance.append(hook))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", s.sim.crtp.port))
    x0, y0, _ = s.call(lambda: s.rig.world.drone_state().position)
    lost = 0
    for i in range(n):
        x = x0 + 0.001 * (i % 50 + 1)
        done.clear()
        s.call(lambda: pending.update(x=x, t0=time.perf_counter()))
        sock.send(c.encode_position_setpoint(x, y0, 0.3, 0.0))
        if not done.wait(0.5):
            lost += 1
        time.sleep(0.007)                                  # decorrelate from the 3 ms slices
    s.call(lambda: s.sim.after_advance.remove(hook))
    sock.close()
    ms = [v * 1e3 for v in seen]
    print(f"setpoint datagram -> simulated controller target: p50 {pct(ms, .5):.1f} ms, "
          f"p99 {pct(ms, .99):.1f} ms  (n={len(ms)}, not seen {lost}; the rig advances every "
          f"{s.sim.SLICE_S * 1e3:.0f} ms, position loop at 100 Hz)")


def bench_decoder_rate() -> None:
    cf = SimulatedCrazyflie(FirmwareEmulator())
    sp = c.encode_position_setpoint(0.1, 0.2, 0.5, 0.0)
    ep = c.encode_ext_pose(0.1, 0.2, 0.5, 0.0, 0.0, 0.0, 1.0)
    n = 20000
    t0 = time.perf_counter()
    for i in range(n):
        cf.receive_datagram(sp, i * 1e-3)
        cf.receive_datagram(ep, i * 1e-3)
    dt = time.perf_counter() - t0
    print(f"sans-I/O decoder + FirmwareEmulator commands: {2 * n / dt:,.0f} packets/s "
          f"({n / dt:,.0f} setpoint+extpose pairs/s)")


def bench_udp_rate(s: SimThread, seconds: float) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", s.sim.crtp.port))
    sp = c.encode_position_setpoint(0.0, 0.0, 0.0, 0.0)
    ep = c.encode_ext_pose(0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 1.0)
    for rate_pairs in (1000, 5000, 20000):
        before = s.call(lambda: (s.sim.crazyflie.stats.setpoints, s.sim.crazyflie.stats.extposes,
                                 s.sim.behind_events))
        sent, t0 = 0, time.perf_counter()
        while (now := time.perf_counter()) - t0 < seconds:
            due = int((now - t0) * rate_pairs)
            while sent < due:
                sock.send(sp)
                sock.send(ep)
                sent += 1
            time.sleep(0.0005)
        time.sleep(0.2)
        after = s.call(lambda: (s.sim.crazyflie.stats.setpoints, s.sim.crazyflie.stats.extposes,
                                s.sim.behind_events))
        got = (after[0] - before[0] + after[1] - before[1]) / 2
        print(f"UDP, rig in real time: offered {rate_pairs:>6} pairs/s -> processed "
              f"{got / seconds:,.0f} pairs/s, loss {100 * (1 - got / max(sent, 1)):.1f} %, "
              f"fell behind real time {after[2] - before[2]} times")
    sock.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--echoes", type=int, default=2000)
    ap.add_argument("--setpoints", type=int, default=200)
    ap.add_argument("--blast-s", type=float, default=2.0)
    args = ap.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs")
    rig = SimRig(load_flight("spl"), 0, airborne_start=False)
    with SimThread(rig) as s:
        time.sleep(0.3)
        bench_echo(s, args.echoes)
        bench_setpoint_effect(s, args.setpoints)
        bench_udp_rate(s, args.blast_s)
    rig.close()
    bench_decoder_rate()


if __name__ == "__main__":
    main()
