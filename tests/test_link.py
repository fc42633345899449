"""CrazyflieLink (cflib) against the simulated Crazyflie on loopback.

Protocol-level behaviour uses a fake firmware (no physics, fast); the flight through the link
with the real FirmwareEmulator is in test_crtp_sim.py.
"""

from __future__ import annotations

import asyncio
import socket
import time

import pytest

from crtp_harness import FakeFirmware, FakeRig, SimThread
from lander_hil.types import Quat, Vec3
from lander_hil.firmware.params import ParamError
from lander_hil.link import CrazyflieLink, LinkError


def run(coro, timeout_s: float = 20.0):
    """Every test coroutine is bounded: cflib must never stall the suite."""
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


@pytest.fixture
def sim():
    with SimThread(FakeRig()) as s:
        yield s


def test_connect_times_out_on_a_silent_port():
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    uri = f"udp://127.0.0.1:{silent.getsockname()[1]}"

    async def go():
        t0 = time.monotonic()
        with pytest.raises(LinkError, match="never answered within 0.5 s.*lander-hil sim.*another ground station"):
            await CrazyflieLink(uri).connect(timeout_s=0.5)
        return time.monotonic() - t0
    try:
        assert run(go()) < 3.0                   # 0.5 s + cflib's ~1 s close
    finally:
        silent.close()


def test_connect_fails_fast_when_nothing_listens():
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()

    async def go():
        with pytest.raises(LinkError):
            await CrazyflieLink(f"udp://127.0.0.1:{port}").connect(timeout_s=5.0)
    run(go())


def test_bad_uri_is_refused_with_examples():
    with pytest.raises(LinkError, match="radio://0/80/2M"):
        CrazyflieLink("tcp://1.2.3.4")


def test_params_are_validated_before_anything_is_written(sim):
    fw = sim.rig.firmware

    async def go():
        async with CrazyflieLink(sim.uri) as link:
            with pytest.raises(ParamError, match="did you mean stabilizer.estimator"):
                await link.apply_params({"stabilizer.controller": 1, "stabilizer.estimatr": 2})
            with pytest.raises(ParamError, match=r"outside its range"):
                await link.apply_params({"stabilizer.controller": 1, "stabilizer.estimator": 9})
            with pytest.raises(ParamError, match="whole number"):
                await link.apply_params({"stabilizer.estimator": 1.5})
            assert fw.param_writes == []
            await link.apply_params({"stabilizer.estimator": 2, "posCtlPid.xKp": 1.7,
                                     "locSrv.extQuatStdDev": 0.008})
            assert link.param_values()["stabilizer.estimator"] == "2"
    run(go())
    assert fw.params["stabilizer.estimator"] == 2
    assert fw.params["posCtlPid.xKp"] == pytest.approx(1.7)


class StubbornFirmware(FakeFirmware):
    """A drone that silently keeps its own xKp (as a firmware with a clamp would)."""

    def set_param(self, name, value):
        if name == "posCtlPid.xKp":
            return self.params[name]
        return super().set_param(name, value)


def test_read_back_catches_a_value_the_drone_did_not_keep():
    with SimThread(FakeRig(StubbornFirmware())) as s:
        async def go():
            async with CrazyflieLink(s.uri) as link:
                with pytest.raises(ParamError, match="posCtlPid.xKp: wrote 3.0, the drone kept 2.0"):
                    await link.apply_params({"posCtlPid.xKp": 3.0})
        run(go())


async def _until(condition, timeout_s: float, what: str) -> None:
    """Wait until `condition()` holds, polling every 10 ms; fail naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what} did not come within {timeout_s} s"
        await asyncio.sleep(0.01)


def test_telemetry_streams_and_setpoints_reach_the_firmware(sim):
    fw = sim.rig.firmware

    async def go():
        async with CrazyflieLink(sim.uri, state_period_ms=20, status_period_ms=50) as link:
            tel = link.telemetry
            # both log blocks arrive (polled, not a fixed sleep: a loaded CI machine may be slow) ...
            await _until(lambda: tel.battery_v is not None and tel.supervisor_info is not None
                         and tel.position is not None, 5.0, "the first state and status log packets")
            assert tel.battery_v == pytest.approx(4.1) and tel.pm_state == 0
            assert tel.supervisor_info == 0x020E and tel.armed and tel.can_fly and not tel.locked
            assert tel.position.x == pytest.approx(1.5) and tel.position.z == pytest.approx(0.25)
            # ... and keep streaming: the estimate's time stamp moves on
            first_t = tel.estimate_t
            await _until(lambda: tel.estimate_t > first_t, 2.0, "a newer state log packet")
            link.send_extpose(Vec3(0.1, 0.2, 0.3), Quat(0, 0, 0, 1))
            link.send_position_setpoint(0.5, 0.0, 1.0, 45.0)
            await asyncio.sleep(0.1)
    run(go())
    # the closing packets may still be in the simulated drone's queue on a loaded machine
    deadline = time.monotonic() + 2.0
    while [c[0] for c in fw.calls][-1:] != ["command_rpyt"] and time.monotonic() < deadline:
        time.sleep(0.01)
    names = [c[0] for c in fw.calls]
    assert names[:2] == ["external_pose", "command_position"]
    assert fw.calls[1][2:] == (0.5, 0.0, 1.0, 45.0)
    # a clean stop: stop setpoint, then notify-setpoint-stop, then cflib's own zero RPYT
    assert names[-3:] == ["command_stop", "notify_setpoint_stop", "command_rpyt"]


def _mute(s: SimThread) -> None:
    """Make the simulated drone go silent without closing its socket (a radio out of range)."""
    def mute():
        s.sim.crtp.datagram_received = lambda data, addr: None
        s.sim.crtp.flush_logs = lambda: None
    s.call(mute)


def test_a_silent_drone_is_reported_lost_within_half_a_second(sim):
    async def go():
        reasons = []
        link = CrazyflieLink(sim.uri, on_link_lost=reasons.append)
        await link.connect(5.0)
        await asyncio.sleep(0.3)
        assert not link.link_lost
        _mute(sim)
        t0 = time.monotonic()
        while not link.link_lost and time.monotonic() - t0 < 2.0:
            await asyncio.sleep(0.01)
        detected = time.monotonic() - t0
        assert link.link_lost and reasons and "nothing from the drone" in reasons[0]
        assert detected < 0.5
        with pytest.raises(LinkError, match="lost"):
            await link.apply_params({"stabilizer.estimator": 2})
        link.send_position_setpoint(0, 0, 1, 0)          # dropped, never raises mid-flight
        assert link.dropped_sends == 1
        await link.close()
    run(go())


def test_a_vanished_simulator_is_reported_lost():
    s = SimThread(FakeRig()).__enter__()

    async def go():
        link = CrazyflieLink(s.uri)
        await link.connect(5.0)
        s.stop()                                          # socket closed: ICMP unreachable
        t0 = time.monotonic()
        while not link.link_lost and time.monotonic() - t0 < 2.0:
            await asyncio.sleep(0.01)
        assert link.link_lost and time.monotonic() - t0 < 0.5
        await link.close()
    run(go())


def test_link_flies_the_simulator_on_its_own_extpose():
    """The service's path: params from firmware_params/, extpose only (as on a real drone),
    estimator reset, take off, two points and land on position setpoints at 100 Hz."""
    from pathlib import Path

    from lander_hil.config.flight import load_flight
    from lander_hil.firmware.params import load_param_file
    from lander_hil.sim.rig import SimRig

    params = load_param_file(str(Path(__file__).parents[1] / "firmware_params/mocap_pid_kalman.yaml"))
    rig = SimRig(load_flight("spl"), 1, airborne_start=False, estimator_source="extpose")
    with SimThread(rig) as s:
        def truth():
            st = rig.world.drone_state()
            return st.position, st.orientation

        async def stream_for(link, seconds, target=None):
            end = asyncio.get_running_loop().time() + seconds
            while asyncio.get_running_loop().time() < end:
                p, q = s.call(truth)
                link.send_extpose(p, q)
                if target is not None:
                    link.send_position_setpoint(*target, 0.0)
                await asyncio.sleep(0.01)

        async def go():
            async with CrazyflieLink(s.uri) as link:
                await link.apply_params(params)
                streamer = asyncio.ensure_future(stream_for(link, 3.0))
                await link.reset_estimator(timeout_s=3.0)
                await streamer
                x0, y0, _ = link.telemetry.position
                assert link.telemetry.battery_v > 3.7 and not link.telemetry.flying
                path = [(x0, y0, 0.5), (x0 + 0.4, y0, 0.6), (x0 + 0.4, y0 - 0.4, 0.6)]
                for target in path:
                    await stream_for(link, 2.2, target)
                    assert all(abs(a - b) < 0.1 for a, b in zip(link.telemetry.position, target)), \
                        (target, link.telemetry.position)
                assert link.telemetry.flying
                for z in (0.3, 0.15, 0.04):
                    await stream_for(link, 0.8, (*path[-1][:2], z))
                link.send_stop()
                link.send_notify_setpoint_stop()
                await stream_for(link, 0.5)
                assert link.telemetry.position.z < 0.06 and not link.link_lost
                return path[-1]
        x, y, _ = run(go(), 40.0)
        p, _ = s.call(truth)
        assert abs(p.x - x) < 0.1 and abs(p.y - y) < 0.1 and p.z < 0.05
        assert s.call(lambda: rig.firmware.get_param("stabilizer.estimator")) == 2
    rig.close()


def test_reset_estimator_reports_a_drone_that_gets_no_pose():
    from lander_hil.config.flight import load_flight
    from lander_hil.sim.rig import SimRig

    rig = SimRig(load_flight("spl"), 1, airborne_start=False, estimator_source="extpose")
    with SimThread(rig) as s:
        async def go():
            async with CrazyflieLink(s.uri) as link:
                with pytest.raises(LinkError, match="did not converge .* is the pose reaching"):
                    await link.reset_estimator(timeout_s=1.0)
        run(go())
    rig.close()


def test_params_command_applies_a_file_and_dumps(sim, tmp_path, capsys):
    from lander_hil.cli import main

    good = tmp_path / "set.yaml"
    good.write_text("params:\n  stabilizer.estimator: 2\n  posCtlPid.zKp: 2.5\n")
    assert main(["params", "apply", str(good), "--uri", sim.uri]) == 0
    out = capsys.readouterr().out
    assert "posCtlPid.zKp = 2.5  (verified)" in out and "applied 2 parameters" in out
    assert sim.rig.firmware.params["posCtlPid.zKp"] == 2.5

    bad = tmp_path / "bad.yaml"
    bad.write_text("params:\n  posCtlPid.zkp: 2.5\n")
    assert main(["params", "apply", str(bad), "--uri", sim.uri]) == 2
    assert "did you mean posCtlPid.zKp" in capsys.readouterr().err

    assert main(["params", "dump", "--uri", sim.uri]) == 0
    dump = capsys.readouterr().out
    assert "stabilizer.estimator: 2\n" in dump and "posCtlPid.zKp: 2.5\n" in dump


def test_params_command_reports_an_unreachable_drone(capsys):
    from lander_hil.cli import main

    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    try:
        rc = main(["params", "dump", "--uri", f"udp://127.0.0.1:{silent.getsockname()[1]}",
                   "--timeout", "0.5"])
    finally:
        silent.close()
    assert rc == 1 and "never answered" in capsys.readouterr().err


def test_the_motor_block_streams_commands_and_battery_with_the_drones_clock(sim):
    """`lander-hil identify` needs the four motor commands and the battery voltage at 100 Hz with
    the drone's own timestamps: the link's motor block delivers them in order, full-scale values
    (65535) intact through the uint16 fetch."""
    async def go():
        async with CrazyflieLink(sim.uri) as link:
            await asyncio.sleep(0.5)
            return link.drain_motor_samples(), link.drain_motor_samples()
    samples, again = run(go())
    assert len(samples) >= 20 and len(again) < 5
    s = samples[-1]
    assert (s.m1, s.m2, s.m3, s.m4) == (40001, 40002, 40003, 65535) and s.vbat == pytest.approx(4.1)
    stamps = [x.drone_time_ms for x in samples]
    assert stamps == sorted(stamps) and 5 <= (stamps[-1] - stamps[0]) / (len(stamps) - 1) <= 20
