#!/usr/bin/env python3
"""Print VRPN figures: codec decode throughput, and loopback latency from the server's send to the
client's MocapSample, in both connection modes.

    .venv/bin/python tools/bench_vrpn.py [--seconds 3]

Latency = wall clock when the consumer receives the sample minus the report's VRPN header time
(stamped just before the server sends).  Server and client share one event loop and one
process here, so the figure includes both sides' Python scheduling on this host.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import time

from lander_hil.types import Pose, Quat, Vec3
from lander_hil.mocap import open_mocap
from lander_hil.lab.vrpn_server import VrpnServer
from lander_hil.protocols.vrpn import wire
from lander_hil.protocols.vrpn.connection import TrackerPose, VrpnEndpoint


def open_client() -> VrpnEndpoint:
    ep = VrpnEndpoint(tcp_only=False, udp_receive=("127.0.0.1", 50000))
    ep.start(0.0)
    data = wire.COOKIE
    for sid, name in enumerate((wire.CONTROL_SENDER, "cf1", "pad")):
        data += wire.encode_message(0.0, sid, wire.SENDER_DESCRIPTION, 0, wire.encode_name(name))
    for tid, name in enumerate(wire.STANDARD_TYPES):
        data += wire.encode_message(0.0, tid, wire.TYPE_DESCRIPTION, 0, wire.encode_name(name))
    ep.receive_tcp(data, 0.0)
    return ep


def bench_decode(seconds: float) -> tuple[float, float]:
    """Pos_Quat messages decoded per second: UDP datagrams of 16 reports, and a TCP stream."""
    msg = lambda i: wire.encode_message(1.0, 1 + i % 2, 4, i, wire.POS_QUAT.pack(0, 0, 0.1 * i, 0.2, 1.0, 0.0, 0.0, 0.0, 1.0))
    datagram = b"".join(msg(i) for i in range(16))
    ep = open_client()
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            n += sum(isinstance(e, TrackerPose) for e in ep.receive_udp(datagram, 1.0))
    udp_rate = n / (time.perf_counter() - t0)
    stream = b"".join(msg(i) for i in range(512))
    chunks = [stream[i:i + 1460] for i in range(0, len(stream), 1460)]  # TCP segments, messages split
    ep = open_client()
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for c in chunks:
            n += sum(isinstance(e, TrackerPose) for e in ep.receive_tcp(c, 1.0))
    return udp_rate, n / (time.perf_counter() - t0)


async def bench_latency(scheme: str, seconds: float) -> tuple[list[float], float]:
    t = [0.0]

    def bodies() -> dict[str, Pose]:
        t[0] += 0.01
        return {"cf1": Pose(0.0, Vec3(math.cos(t[0]), math.sin(t[0]), 1.0), Quat(0, 0, 0, 1)),
                "pad": Pose(0.0, Vec3(0.0, 0.0, 0.0))}

    latencies: list[float] = []
    async with VrpnServer(bodies, port=0, rate_hz=100.0) as server:
        async with open_mocap(f"{scheme}://127.0.0.1:{server.port}", ["cf1", "pad"]) as source:
            await asyncio.wait_for(source.connected.wait(), 10.0)  # type: ignore[attr-defined]
            await asyncio.sleep(0.3)
            t0 = time.monotonic()
            start_count = source.stats()["cf1"].count
            async for s in source:
                if s.body == "cf1" and s.source_time is not None and s.received_at >= t0:  # not warm-up backlog
                    latencies.append(time.time() - s.source_time)
                if time.monotonic() - t0 > seconds:
                    break
            rate = (source.stats()["cf1"].count - start_count) / (time.monotonic() - t0)
    return latencies, rate


def pct(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100, method="inclusive")[q - 1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="per measurement (default 3)")
    args = parser.parse_args()
    udp_rate, tcp_rate = bench_decode(min(args.seconds, 2.0))
    print(f"decode throughput, Pos_Quat in 16-report datagrams: {udp_rate:,.0f} messages/s")
    print(f"decode throughput, Pos_Quat from a TCP stream in 1460-byte segments: {tcp_rate:,.0f} messages/s")
    for scheme, label in (("vrpn", "UDP lob + TCP call-back"), ("vrpn+tcp", "direct TCP")):
        lat, rate = asyncio.run(bench_latency(scheme, args.seconds))
        print(f"loopback {label:<24} cf1 {rate:5.1f} Hz, send->sample latency p50 {pct(lat, 50) * 1e3:.3f} ms, "
              f"p99 {pct(lat, 99) * 1e3:.3f} ms, max {max(lat) * 1e3:.3f} ms (n={len(lat)})")


if __name__ == "__main__":
    main()
