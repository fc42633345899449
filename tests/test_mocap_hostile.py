"""A broken or hostile mocap system cannot grow our memory, flood the log or starve the control tick.

The hostile senders (`tools/hostile_mocap.py`, which also prints the figures) run as separate
processes on loopback, as a misbehaving Vicon bridge or VRPN server would, as fast as Python can
send.  In the test process a 100 Hz "control tick" task runs on the same event loop as the mocap
client.  What must hold is measured in CPU time, not wall
time, so the verdict does not depend on what else the machine runs: no single event-loop callback
(one read and decode of mocap input, or one turn of the sample consumer) may take more than
`MAX_CALLBACK_CPU_S` of CPU, which is what bounds how late the tick can be made; and the tick runs.
"""

from __future__ import annotations

import asyncio
import importlib.util
import logging
import sys
import time
from pathlib import Path

import pytest

from lander_hil.types import Pose, Vec3
from lander_hil.mocap import open_mocap
from lander_hil.mocap.source import MAX_ANNOUNCED_BODIES, WARNING_INTERVAL_S, WarningLimiter
from lander_hil.lab.vrpn_server import VrpnServer
from lander_hil.protocols.vrpn.connection import SenderDescribed, VrpnEndpoint

REPO = Path(__file__).resolve().parents[1]
#: How long each flood lasts (s).
FLOOD_S = 2.0
#: Longest CPU time one event-loop callback may take during a flood (s).  Measured on the 2 shared
#: cores under load: 0.3-2.9 ms per udp datagram and 1.2-4.0 ms per 4 KiB TCP read now (once 15 ms at
#: a load of 5, when cache and scheduler contention inflate CPU time too); 210-370 ms per TCP read
#: before the reads were bounded (256 KiB at once, and a list search per name).  The bound sits
#: between the two by a factor of about 8 each way.
MAX_CALLBACK_CPU_S = 0.025

#: The hostile senders and the CPU-per-callback instrument, shared with the figures' script.
_spec = importlib.util.spec_from_file_location("hostile_mocap", REPO / "tools" / "hostile_mocap.py")
hostile = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hostile)
CallbackCpu, TICK_S = hostile.CallbackCpu, hostile.TICK_S
HOSTILE = str(REPO / "tools" / "hostile_mocap.py")


def _assert_tick_kept_running(ticks: int, cpu: CallbackCpu) -> None:
    print(f"flood: {len(cpu.durations_s)} callbacks, longest {cpu.longest_s * 1e3:.2f} ms CPU ({cpu.longest[:80]}), "
          f"{ticks} ticks")
    assert len(cpu.durations_s) > 1000, len(cpu.durations_s)  # the loop was busy with the flood
    assert cpu.longest_s < MAX_CALLBACK_CPU_S, f"one callback took {cpu.longest_s * 1e3:.1f} ms of CPU: {cpu.longest}"
    assert ticks >= 0.25 * FLOOD_S / TICK_S, ticks  # wall clock, on a shared machine: 80-175 now, 2 before


def _lines(caplog: pytest.LogCaptureFixture, text: str) -> int:
    return sum(text in r.getMessage() for r in caplog.records)


def test_udp_bridge_with_a_new_name_per_frame_and_a_jump_storm(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="lander_hil.mocap")

    async def main() -> None:
        async with open_mocap("udp://127.0.0.1:0", ["cf1", "pad"]) as source:
            await asyncio.wait_for(source.bound.wait(), 5.0)
            consumer = hostile.drain(source)
            sender = await asyncio.create_subprocess_exec(
                sys.executable, HOSTILE, "udp-flood", "--port", str(source.port), "--seconds", str(FLOOD_S + 1.0))
            try:
                await asyncio.sleep(0.5)  # the flood is on
                rss_before = hostile.rss_bytes()
                with CallbackCpu() as cpu:
                    ticks = await hostile.ticks_while(FLOOD_S, cpu)
                grown = hostile.rss_bytes() - rss_before
            finally:
                assert await asyncio.wait_for(sender.wait(), 30.0) == 0
                consumer.cancel()
            stats = source.stats()["cf1"]
            assert stats.jumps > 500, stats  # the storm happened and is counted ...
            assert len(source.announced_bodies) == MAX_ANNOUNCED_BODIES and source.announced_overflow > 5000
            assert "cf1" in source.announced_bodies
            assert len(source._monitors) == 2 and len(source.warnings._last_shown) <= 4  # nothing grows per name
            print(f"udp flood: {source.announced_overflow} names past the cap, RSS grew {grown / 2**20:.1f} MiB")
            # a list of every name would cost about 70 bytes per name: allow noise, not that
            assert grown < 2 * 2**20 + 16 * source.announced_overflow, f"RSS grew {grown / 2**20:.1f} MiB"
            _assert_tick_kept_running(ticks, cpu)

    asyncio.run(main())
    # ... but said at most once per interval, with the count of those not shown
    jump_lines = _lines(caplog, "implausible jump")
    assert 1 <= jump_lines <= (FLOOD_S + 1.5) / WARNING_INTERVAL_S + 1, jump_lines
    assert any("more not shown" in r.getMessage() for r in caplog.records if "implausible jump" in r.getMessage())
    assert _lines(caplog, f"more than {MAX_ANNOUNCED_BODIES} body names announced") == 1


def test_vrpn_server_redescribing_one_sender_endlessly(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="lander_hil.mocap")

    async def main() -> None:
        server = await asyncio.create_subprocess_exec(
            sys.executable, HOSTILE, "vrpn-flood", "--seconds", str(FLOOD_S + 0.5), stdout=asyncio.subprocess.PIPE)
        try:
            assert server.stdout is not None
            port = int(await asyncio.wait_for(server.stdout.readline(), 30.0))
            async with open_mocap(f"vrpn+tcp://127.0.0.1:{port}", ["cf1", "pad"]) as source:
                consumer = hostile.drain(source)
                await asyncio.wait_for(source.connected.wait(), 10.0)
                await asyncio.sleep(0.3)
                with CallbackCpu() as cpu:
                    ticks = await hostile.ticks_while(FLOOD_S, cpu)
                consumer.cancel()
                endpoint = source._endpoint
                assert endpoint is not None and len(endpoint.peer_senders) <= 3  # one id re-described
                assert endpoint.counters["messages"] > 20_000  # it was a flood
                assert source.stats()["cf1"].jumps > 1000
                assert len(source.announced_bodies) == MAX_ANNOUNCED_BODIES and source.announced_overflow > 1000
                _assert_tick_kept_running(ticks, cpu)
        finally:
            if server.returncode is None:
                server.kill()
            await server.wait()

    asyncio.run(main())
    assert 1 <= _lines(caplog, "implausible jump") <= (FLOOD_S + 1.5) / WARNING_INTERVAL_S + 1
    assert _lines(caplog, f"more than {MAX_ANNOUNCED_BODIES} body names announced") == 1


def test_warning_limiter_counts_what_it_does_not_show() -> None:
    limiter = WarningLimiter(interval_s=1.0)
    shown = [(t / 100, limiter.due("jump", t / 100)) for t in range(250)]  # 2.5 s at 100 Hz
    reports = [(t, n) for t, n in shown if n is not None]
    assert reports == [(0.0, 0), (1.0, 99), (2.0, 99)]
    assert limiter.due("other", 2.5) == 0  # per key


async def _echoing_server(published: dict[str, Pose]) -> tuple[asyncio.Server, int]:
    """A TCP VRPN server that, like a stock vrpn_server, describes back every sender the client
    describes, and publishes poses only for `published`."""
    async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        endpoint = VrpnEndpoint(tcp_only=True, senders=published)
        endpoint.start(time.time())
        writer.write(endpoint.data_to_send())
        try:
            while not reader.at_eof():
                try:
                    data = await asyncio.wait_for(reader.read(65536), 0.01)
                except asyncio.TimeoutError:
                    data = b""
                now = time.time()
                for ev in endpoint.receive_tcp(data, now) if data else []:
                    if isinstance(ev, SenderDescribed):
                        endpoint.register_sender(ev.name, now)  # the echo
                for name, pose in published.items():
                    endpoint.send_tracker_pose(now, name, 0, tuple(pose.position), tuple(pose.orientation))
                writer.write(endpoint.data_to_send())
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    server = await asyncio.start_server(client, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


def test_announced_names_are_those_with_poses_not_the_echoed_descriptions() -> None:
    async def main() -> None:
        server, port = await _echoing_server({"cf1": Pose(0.0, Vec3(0, 0, 1)), "pad": Pose(0.0, Vec3(1, 0, 0))})
        async with server:
            async with open_mocap(f"vrpn+tcp://127.0.0.1:{port}", ["cf1", "cf9", "pad"]) as source:
                consumer = hostile.drain(source)
                await asyncio.wait_for(source.connected.wait(), 10.0)
                await asyncio.sleep(0.5)
                consumer.cancel()
                echoed = set(source._endpoint.peer_senders.values())
                assert "cf9" in echoed  # the server did echo the client's own description ...
                assert sorted(source.announced_bodies) == ["cf1", "pad"]  # ... and it is not listed
                assert "cf9" not in source.announced_summary()

    asyncio.run(main())


def test_failed_dns_lookup_during_a_reconnect_keeps_retrying(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="lander_hil.mocap")

    def bodies() -> dict[str, Pose]:
        return {"cf1": Pose(0.0, Vec3(0.0, 0.0, 1.0))}

    async def main() -> None:
        async with VrpnServer(bodies, port=0, rate_hz=100.0) as server:
            async with open_mocap(f"vrpn+tcp://localhost:{server.port}", ["cf1"]) as source:
                consumer = hostile.drain(source)
                await asyncio.wait_for(source.connected.wait(), 10.0)
                source.host = "no-such-host.invalid"  # the lab's DNS stops answering for this name
                for client in list(server._clients):
                    client.close()  # ... just as the connection drops
                deadline = time.monotonic() + 10.0
                while _lines(caplog, "cannot resolve VRPN host") < 2 and time.monotonic() < deadline:
                    await asyncio.sleep(0.05)
                assert _lines(caplog, "cannot resolve VRPN host") >= 2  # tried, and tried again
                assert not consumer.done()
                source.host = "localhost"  # DNS is back
                before = source.stats()["cf1"].count
                deadline = time.monotonic() + 15.0
                while time.monotonic() < deadline and not (
                        source.connections == 2 and source.stats()["cf1"].count > before + 50):
                    await asyncio.sleep(0.1)
                assert source.connections == 2 and source.stats()["cf1"].count > before + 50
                consumer.cancel()

    asyncio.run(main())


def test_a_host_that_never_resolves_is_a_clear_error() -> None:
    async def main() -> None:
        from lander_hil.mocap import MocapError

        async with open_mocap("vrpn://no-such-host.invalid", ["cf1"]) as source:
            with pytest.raises(MocapError, match="cannot resolve VRPN host 'no-such-host.invalid'"):
                async for _ in source:
                    pass

    asyncio.run(asyncio.wait_for(main(), 30.0))


def test_bursts_of_samples_let_the_loop_run() -> None:
    """A consumer fed a full queue gives the event loop a turn every few samples."""
    from lander_hil.mocap.source import MAX_SAMPLES_PER_TURN, MocapSource

    class Burst(MocapSource):
        async def _run(self) -> None:
            for i in range(1000):
                self._deliver("cf1", (0.0, 0.0, 1.0 + i * 1e-4), (0.0, 0.0, 0.0, 1.0), received_at=time.monotonic())
            await asyncio.Event().wait()

    async def main() -> None:
        turns = 0

        async def other_task() -> None:
            nonlocal turns
            while True:
                turns += 1
                await asyncio.sleep(0)

        async with Burst(["cf1"]) as source:
            await asyncio.sleep(0.01)  # the burst is queued
            spinner = asyncio.create_task(other_task())
            await asyncio.sleep(0)
            start = turns
            got = 0
            async for _ in source:
                got += 1
                if got == 1000:
                    break
            spinner.cancel()
        assert turns - start >= 1000 // MAX_SAMPLES_PER_TURN - 2

    asyncio.run(main())


def test_fly_says_which_names_the_mocap_has_when_a_body_never_comes(tmp_path: Path) -> None:
    """The drone's rigid body is called 'cf2' in the lab, the flight file says 'cf1'."""
    from lander_hil.config.flight import load_flight
    from lander_hil.core.controllers import TrackerController
    from lander_hil.service.flight import FlightPlan, FlightService

    flight = load_flight("spl")

    def bodies() -> dict[str, Pose]:
        return {"cf2": Pose(0.0, Vec3(0.0, 0.0, 1.0)), "pad": Pose(0.0, Vec3(1.0, 0.0, 0.5))}

    async def main() -> str:
        async with VrpnServer(bodies, port=0, rate_hz=100.0) as server:
            plan = FlightPlan(flight=flight, controller=TrackerController(flight.controller.tracker),
                              controller_label="tracker", uri="udp://127.0.0.1:9", params={},
                              mocap_uri=f"vrpn://127.0.0.1:{server.port}", log_dir=tmp_path / "log",
                              mocap_wait_s=1.5, use_viewer=False)
            report = await FlightService(plan, say=lambda line: None).run()
            return report.outcome

    outcome = asyncio.run(main())
    assert "no pose of 'cf1'" in outcome and "the mocap system has: cf2, pad" in outcome, outcome
