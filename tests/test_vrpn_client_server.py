"""Our VRPN client against our VRPN server on loopback, in both setups (UDP lob + call-back, direct TCP)."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from typing import Awaitable, TypeVar

import pytest

from lander_hil.types import Pose, Quat, Vec3
from lander_hil.mocap import open_mocap
from lander_hil.mocap.vrpn_client import VrpnSource
from lander_hil.lab.vrpn_server import VrpnServer
from lander_hil.protocols.vrpn import wire

T = TypeVar("T")


def run(coro: Awaitable[T], timeout_s: float = 30.0) -> T:
    async def guarded() -> T:
        return await asyncio.wait_for(coro, timeout_s)
    return asyncio.run(guarded())


class Bodies:
    """A drone on a circle and a static pad, plus knobs for faults."""

    def __init__(self) -> None:
        self.extra: dict[str, Pose] = {}
        self.override: dict[str, Pose] = {}

    def __call__(self) -> dict[str, Pose]:
        t = time.monotonic()
        poses = {"cf1": Pose(t, Vec3(0.5 * math.cos(t), 0.5 * math.sin(t), 1.0), Quat(0.0, 0.0, 0.3826834, 0.9238795)),
                 "pad": Pose(t, Vec3(0.1, 0.2, 0.3))}
        poses.update(self.extra)
        poses.update(self.override)
        return poses


async def collect(source: VrpnSource, duration_s: float) -> list:
    samples = []
    async def gather() -> None:
        async for s in source:
            samples.append(s)
    task = asyncio.create_task(gather())
    await asyncio.sleep(duration_s)
    task.cancel()
    return samples


async def wait_connected(source: VrpnSource, timeout_s: float = 10.0) -> None:
    await asyncio.wait_for(source.connected.wait(), timeout_s)


@pytest.mark.parametrize("scheme", ["vrpn", "vrpn+tcp"])
def test_client_reads_both_trackers_at_100_hz(scheme: str) -> None:
    async def main() -> None:
        async with VrpnServer(Bodies(), port=0, rate_hz=100.0) as server:
            async with open_mocap(f"{scheme}://127.0.0.1:{server.port}", ["cf1", "pad"]) as source:
                assert isinstance(source, VrpnSource)
                await wait_connected(source)
                await asyncio.sleep(0.3)  # let the first TCP-borne reports pass, then measure
                start_count = {b: st.count for b, st in source.stats().items()}
                t0 = time.monotonic()
                samples = await collect(source, 2.0)
                elapsed = time.monotonic() - t0
                stats = source.stats()
                endpoint = source._endpoint
                assert endpoint is not None
                if scheme == "vrpn":
                    assert endpoint.udp_target is not None  # reports switched to UDP
                else:
                    assert endpoint.udp_target is None
                assert endpoint.unanswered_pings == []  # our server pongs
        assert sorted(source.announced_bodies) == ["cf1", "pad"]
        for body in ("cf1", "pad"):
            rate = (stats[body].count - start_count[body]) / elapsed
            assert 80.0 <= rate <= 115.0, f"{body}: {rate:.1f} Hz"
            assert stats[body].rejected == 0 and stats[body].jumps == 0
        cf1 = [s for s in samples if s.body == "cf1"]
        assert cf1, "no cf1 samples"
        for s in cf1:
            assert math.hypot(s.pose.position.x, s.pose.position.y) == pytest.approx(0.5, abs=1e-9)
            assert s.pose.orientation == pytest.approx((0.0, 0.0, 0.3826834, 0.9238795), abs=1e-6)
            assert s.source_time is not None and abs(s.source_time - time.time()) < 10.0
            assert s.pose.t == s.received_at
    run(main())


def test_client_reconnects_after_the_server_restarts() -> None:
    async def main() -> None:
        bodies = Bodies()
        server = VrpnServer(bodies, port=0)
        await server.start()
        port = server.port
        async with open_mocap(f"vrpn://127.0.0.1:{port}", ["cf1"]) as source:
            await wait_connected(source)
            await asyncio.sleep(0.2)
            await server.close()
            await asyncio.sleep(0.5)
            before = source.stats()["cf1"].count
            assert source.stats()["cf1"].age_s >= 0.4
            server = VrpnServer(bodies, port=port)
            await server.start()
            deadline = time.monotonic() + 12.0
            while source.stats()["cf1"].count < before + 50 and time.monotonic() < deadline:
                await asyncio.sleep(0.1)
            await server.close()
        assert source.connections >= 2
        assert source.stats()["cf1"].count >= before + 50
        assert source.stats()["cf1"].dropouts >= 1
    run(main(), 40.0)


def test_non_finite_poses_are_rejected_and_jumps_flagged() -> None:
    async def main() -> None:
        bodies = Bodies()
        async with VrpnServer(bodies, port=0) as server:
            async with open_mocap(f"vrpn+tcp://127.0.0.1:{server.port}", ["cf1", "pad"]) as source:
                await wait_connected(source)
                await asyncio.sleep(0.3)
                bodies.override["pad"] = Pose(0.0, Vec3(math.nan, 0.0, 0.0))
                bodies.override["cf1"] = Pose(0.0, Vec3(0.0, 0.0, 1.0), Quat(0.0, 0.0, 0.0, 0.0))
                await asyncio.sleep(0.2)
                bodies.override.clear()
                bodies.override["pad"] = Pose(0.0, Vec3(5.0, 5.0, 0.3))  # 7 m away within 10 ms
                samples = await collect(source, 0.3)
                stats = source.stats()
        assert stats["pad"].rejected >= 5 and stats["cf1"].rejected >= 5
        assert stats["pad"].jumps >= 1
        assert all(math.isfinite(v) for s in samples for v in (*s.pose.position, *s.pose.orientation))
    run(main())


def test_late_body_is_announced_and_unwanted_bodies_are_not_delivered() -> None:
    async def main() -> None:
        bodies = Bodies()
        async with VrpnServer(bodies, port=0) as server:
            async with open_mocap(f"vrpn://127.0.0.1:{server.port}", ["cf2"]) as source:
                await wait_connected(source)
                await asyncio.sleep(0.3)
                assert source.stats()["cf2"].count == 0
                assert "cf2" not in source.announced_bodies
                bodies.extra["cf2"] = Pose(0.0, Vec3(1.0, 1.0, 1.0))
                samples = await collect(source, 0.5)
        assert "cf2" in source.announced_bodies and {"cf1", "pad"} <= set(source.announced_bodies)
        assert samples and all(s.body == "cf2" for s in samples)
    run(main())


def test_foreign_datagrams_and_call_back_requests_are_refused() -> None:
    async def main() -> None:
        async with VrpnServer(Bodies(), port=0) as server:
            async with open_mocap(f"vrpn://127.0.0.1:{server.port}", ["cf1"]) as source:
                await wait_connected(source)
                await asyncio.sleep(0.2)
                endpoint = source._endpoint
                assert endpoint is not None and endpoint.udp_receive is not None
                forged = wire.encode_message(time.time(), 1, 4, 0,
                                             wire.POS_QUAT.pack(0, 0, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 1.0))
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
                    intruder.bind(("127.0.0.2", 0))
                    intruder.sendto(forged, endpoint.udp_receive)
                    # a lob asking the server to call a third party
                    intruder.sendto(wire.encode_lob("127.0.0.3", 40000), ("127.0.0.1", server.port))
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
                    junk.sendto(b"GET / HTTP/1.0\r\n", ("127.0.0.1", server.port))
                samples = await collect(source, 0.3)
                assert server.refused_lobs == 2
        assert source.dropped_foreign >= 1
        assert all(s.pose.position.x != 9.0 for s in samples)
    run(main())


def test_server_survives_a_garbage_client_and_keeps_serving_others() -> None:
    async def main() -> None:
        async with VrpnServer(Bodies(), port=0) as server:
            async with open_mocap(f"vrpn+tcp://127.0.0.1:{server.port}", ["cf1"]) as source:
                await wait_connected(source)
                reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
                writer.write(b"SSH-2.0-OpenSSH_9.6\r\n" + b"\0" * 64)
                await writer.drain()
                data = await asyncio.wait_for(reader.read(), 5.0)  # the server closes on us
                writer.close()
                assert data.startswith(wire.COOKIE)
                before = source.stats()["cf1"].count
                await asyncio.sleep(0.3)
                assert source.stats()["cf1"].count > before + 15
                assert server.client_count == 1
    run(main())


def test_unreachable_server_keeps_retrying_without_raising() -> None:
    async def main() -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        source = open_mocap(f"vrpn+tcp://127.0.0.1:{port}", ["cf1"])
        async with source:
            await asyncio.sleep(1.0)
            assert not source.connected.is_set()
            assert source.stats()["cf1"].age_s == math.inf
    run(main())


def test_externally_driven_server_sends_each_publish_at_once_and_has_no_timer() -> None:
    """rate_hz=None: no cycles of its own; each publish() reaches the client straight away."""
    async def main() -> None:
        bodies = Bodies()
        async with VrpnServer(bodies, port=0, rate_hz=None) as server:
            assert server._task is None
            async with open_mocap(f"vrpn://127.0.0.1:{server.port}", ["cf1", "pad"]) as source:
                await wait_connected(source)
                await asyncio.sleep(0.1)
                assert server.cycles == 0               # nothing is sent unless published
                it = source.__aiter__()
                gaps = []
                for _ in range(20):
                    sent = time.monotonic()
                    server.publish({"cf1": bodies()["cf1"]})
                    sample = await asyncio.wait_for(it.__anext__(), 2.0)
                    assert sample.body == "cf1"
                    gaps.append(time.monotonic() - sent)
                    await asyncio.sleep(0.01)
                assert server.cycles == 20
                assert sorted(gaps)[10] < 0.005         # sent on the call, not on a later timer
                server.publish()                        # default: bodies() -> both trackers
                got = {(await asyncio.wait_for(it.__anext__(), 2.0)).body for _ in range(2)}
                assert got == {"cf1", "pad"}
    run(main())


def test_externally_driven_server_rejects_bad_rates_but_accepts_none() -> None:
    VrpnServer(Bodies(), rate_hz=None)
    for bad in (0.0, -1.0, float("nan"), 5000.0):
        with pytest.raises(ValueError):
            VrpnServer(Bodies(), rate_hz=bad)
