"""open_mocap URIs, the udp:// bridge format, the libmotioncapture adapter and the per-body statistics."""

from __future__ import annotations

import asyncio
import math
import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lander_hil.types import Pose, Quat, Vec3
from lander_hil.mocap import MocapError, open_mocap
from lander_hil.mocap.source import BodyMonitor
from lander_hil.mocap.udp import FrameError, UdpSource, decode_frame, encode_frame
from lander_hil.mocap.vrpn_client import VrpnSource
from lander_hil.lab.vrpn_server import VrpnServer


def run(coro, timeout_s: float = 20.0):
    async def guarded():
        return await asyncio.wait_for(coro, timeout_s)
    return asyncio.run(guarded())


# --- URIs ------------------------------------------------------------------------------------
def test_vrpn_uris_pick_host_port_and_mode() -> None:
    a = open_mocap("vrpn://192.168.1.10", ["cf1", "pad"])
    b = open_mocap("vrpn+tcp://mocap.lab:3884", ["cf1"])
    assert isinstance(a, VrpnSource) and (a.host, a.port, a.tcp_only) == ("192.168.1.10", 3883, False)
    assert isinstance(b, VrpnSource) and (b.host, b.port, b.tcp_only) == ("mocap.lab", 3884, True)


@pytest.mark.parametrize("uri, words", [
    ("http://x", "unknown mocap URI"),
    ("cf1,pad", "unknown mocap URI"),
    ("vrpn://", "no host"),
    ("vrpn://host:99999", "port"),
    ("udp://0.0.0.0", "needs the port"),
])
def test_bad_uris_say_what_is_wrong(uri: str, words: str) -> None:
    with pytest.raises(MocapError, match=words):
        open_mocap(uri, ["cf1"])


def test_no_bodies_is_an_error() -> None:
    with pytest.raises(MocapError, match="no bodies"):
        open_mocap("vrpn://localhost", [" ", ""])


# --- statistics ------------------------------------------------------------------------------
def test_body_monitor_rate_age_dropouts_and_jumps() -> None:
    m = BodyMonitor("cf1")
    t = 100.0
    for i in range(100):
        m.accept(t + i * 0.01, Pose(0.0, Vec3(0.001 * i, 0.0, 1.0)))
    s = m.snapshot(t + 0.995)
    assert s.rate_hz == pytest.approx(100.0, abs=1.5) and s.dropouts == 0 and s.jumps == 0
    assert s.age_s == pytest.approx(0.005)
    m.accept(t + 1.3, Pose(0.0, Vec3(0.1, 0.0, 1.0)))  # 0.31 s gap
    assert m.snapshot(t + 1.3).dropouts == 1
    assert m.accept(t + 1.31, Pose(0.0, Vec3(1.1, 0.0, 1.0)))  # 1 m in 10 ms
    s = m.snapshot(t + 3.0)
    assert s.jumps == 1 and s.rate_hz == 0.0 and s.age_s == pytest.approx(1.69)


# --- udp:// ----------------------------------------------------------------------------------
def test_udp_frame_round_trip() -> None:
    frame = encode_frame(12.5, {"cf1": ((0.1, 0.2, 1.0), (0.0, 0.0, 0.0, 1.0)), "pad": ((1, 2, 3), (0, 0, 1, 0))})
    stamp, bodies = decode_frame(frame)
    assert stamp == 12.5
    assert bodies == [("cf1", (0.1, 0.2, 1.0), (0.0, 0.0, 0.0, 1.0)), ("pad", (1.0, 2.0, 3.0), (0.0, 0.0, 1.0, 0.0))]
    assert decode_frame(encode_frame(None, {"x": ((0, 0, 0), (0, 0, 0, 1))}))[0] is None


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_udp_decoder_rejects_garbage_with_frame_error_only(data: bytes) -> None:
    # any other exception fails the test; what does decode must be a well-formed frame
    try:
        stamp, bodies = decode_frame(data)
    except FrameError:
        return
    assert stamp is None or isinstance(stamp, float)
    assert bodies and all(isinstance(name, str) and len(pos) == 3 and len(quat) == 4
                          for name, pos, quat in bodies)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 200))
def test_truncated_udp_frame_is_refused(cut: int) -> None:
    frame = encode_frame(1.0, {"cf1": ((0.1, 0.2, 1.0), (0.0, 0.0, 0.0, 1.0)), "pad": ((1, 2, 3), (0, 0, 1, 0))})
    if cut >= len(frame):
        return
    with pytest.raises(FrameError):
        decode_frame(frame[:cut])


def test_udp_source_delivers_validates_and_keeps_to_one_sender() -> None:
    async def main() -> None:
        source = open_mocap("udp://127.0.0.1:0", ["cf1", "pad"])
        assert isinstance(source, UdpSource)
        async with source:
            await asyncio.wait_for(source.bound.wait(), 5.0)
            target = ("127.0.0.1", source.port)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as bridge, \
                    socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
                intruder.bind(("127.0.0.2", 0))
                for i in range(20):
                    bridge.sendto(encode_frame(time.time(), {"cf1": ((0.01 * i, 0.0, 1.0), (0, 0, 0, 1)),
                                                             "pad": ((0.0, 0.0, 0.0), (0, 0, 0, 2))}), target)
                    intruder.sendto(encode_frame(None, {"cf1": ((9.0, 9.0, 9.0), (0, 0, 0, 1))}), target)
                    await asyncio.sleep(0.005)
                bridge.sendto(encode_frame(None, {"cf1": ((math.inf, 0.0, 1.0), (0, 0, 0, 1))}), target)
                bridge.sendto(b"LHM1 not really", target)
                await asyncio.sleep(0.1)
            samples = []
            while not source._queue.empty():
                samples.append(await source._queue.get())
        stats = source.stats()
        assert stats["cf1"].count == 20 and stats["pad"].count == 20 and stats["cf1"].rejected == 1
        assert source.dropped_foreign >= 19 and source.bad_datagrams == 1
        assert all(s.pose.position.x < 1.0 for s in samples if s.body == "cf1")
        pad = next(s for s in samples if s.body == "pad")
        assert pad.pose.orientation == Quat(0.0, 0.0, 0.0, 1.0)  # normalised
        assert sorted(source.announced_bodies) == ["cf1", "pad"]
    run(main())


def test_udp_source_with_from_filter_ignores_other_senders() -> None:
    async def main() -> None:
        async with open_mocap("udp://127.0.0.1:0?from=127.0.0.5", ["cf1"]) as source:
            await asyncio.wait_for(source.bound.wait(), 5.0)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(encode_frame(None, {"cf1": ((0, 0, 1), (0, 0, 0, 1))}), ("127.0.0.1", source.port))
            await asyncio.sleep(0.1)
            assert source.stats()["cf1"].count == 0 and source.dropped_foreign == 1
    run(main())


def test_udp_source_reports_a_port_in_use() -> None:
    async def main() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
            taken.bind(("127.0.0.1", 0))
            port = taken.getsockname()[1]
            async with open_mocap(f"udp://127.0.0.1:{port}", ["cf1"]) as source:
                with pytest.raises(MocapError, match="cannot listen"):
                    async for _ in source:
                        pass
    run(main())


# --- libmotioncapture adapter ----------------------------------------------------------------
def test_motioncapture_adapter_reads_poses_off_the_event_loop() -> None:
    """The vicon/optitrack/qualisys adapter, driven through libmotioncapture's VRPN against our server."""
    pytest.importorskip("motioncapture")
    from lander_hil.mocap.libmotioncapture import LibMotionCaptureSource

    def bodies() -> dict[str, Pose]:
        return {"cf1": Pose(0.0, Vec3(0.25, -0.5, 1.0), Quat(0.0, 0.0, 0.7071068, 0.7071068))}

    async def main() -> None:
        async with VrpnServer(bodies, port=0) as server:
            source = LibMotionCaptureSource("vrpn", "127.0.0.1", server.port, ["cf1"])
            async with source:
                ticks = 0
                first = None
                t0 = time.monotonic()
                async for sample in source:
                    first = first or sample
                    if time.monotonic() - t0 > 2.5:
                        break
                # the loop stayed free while the worker blocked: many ticks happened
                deadline = time.monotonic() + 0.2
                while time.monotonic() < deadline:
                    await asyncio.sleep(0.001)
                    ticks += 1
        assert first is not None and first.source_time is None
        assert first.pose.position == pytest.approx((0.25, -0.5, 1.0), abs=1e-6)
        assert first.pose.orientation == pytest.approx((0.0, 0.0, 0.7071068, 0.7071068), abs=1e-6)
        assert source.stats()["cf1"].rate_hz > 60.0
        assert ticks > 50
    run(main(), 30.0)


# --- sim:// ----------------------------------------------------------------------------------
def test_sim_uri_runs_the_simulated_mocap_in_real_time() -> None:
    pytest.importorskip("pybullet")

    async def main() -> None:
        async with open_mocap("sim://spl", ["cf1", "pad"]) as source:
            samples = []
            t0 = time.monotonic()
            async for s in source:
                samples.append(s)
                if time.monotonic() - t0 > 1.0:
                    break
            stats = source.stats()
        assert source.announced_bodies == ["cf1", "pad"]
        assert stats["cf1"].rate_hz > 80.0 and stats["pad"].rate_hz > 80.0
        pad = [s for s in samples if s.body == "pad"]
        assert pad[-1].pose.position.z == pytest.approx(0.5, abs=0.01)  # the top of the 0.5 m cube
        # the simulated mocap knows its latency: the pose is time-stamped before it arrived
        assert all(s.pose.t < s.received_at for s in samples)
    run(main(), 60.0)


# --- lander-hil mocap ------------------------------------------------------------------------
def _run_cli(*argv: str) -> tuple[int, str, str]:
    import subprocess
    import sys

    async def main() -> tuple[int, str, str]:
        async with VrpnServer(lambda: {"cf1": Pose(0.0, Vec3(0.1, 0.2, 0.3)), "pad": Pose(0.0, Vec3(0, 0, 0))},
                              port=0) as server:
            args = [a.replace("PORT", str(server.port)) for a in argv]
            proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "lander_hil", "mocap", *args,
                                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            out, err = await asyncio.wait_for(proc.communicate(), 30.0)
            return proc.returncode or 0, out.decode(), err.decode()
    return run(main(), 40.0)


def test_mocap_command_shows_each_body_and_succeeds() -> None:
    rc, out, err = _run_cli("vrpn://127.0.0.1:PORT", "--bodies", "cf1,pad", "--duration", "1.2")
    assert rc == 0, err
    last_cf1 = [line for line in out.splitlines() if " cf1 " in line][-1]
    assert "+0.100 +0.200 +0.300" in last_cf1


def test_mocap_command_names_a_missing_body_and_what_was_announced() -> None:
    rc, _out, err = _run_cli("vrpn+tcp://127.0.0.1:PORT", "--bodies", "cf1,cf9", "--wait", "1.0")
    assert rc == 1
    assert "no pose received for cf9" in err and "announced: cf1, pad" in err


def test_mocap_command_bad_uri_is_exit_2() -> None:
    rc, _out, err = _run_cli("tcp://127.0.0.1:PORT")
    assert rc == 2 and "unknown mocap URI" in err
