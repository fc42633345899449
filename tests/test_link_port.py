"""The control loop's drone over cflib (service/link_port.py), against the simulated Crazyflie on loopback:
what the Pilot decides reaches the firmware as it should, and nothing is sent once the link is lost."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from crtp_harness import FakeRig, SimThread
from lander_hil.link import CrazyflieLink
from lander_hil.service.link_port import CflibDronePort
from lander_hil.types import PositionSetpoint


def test_setpoints_stops_and_the_emergency_stop_reach_the_firmware_and_telemetry_comes_back() -> None:
    with SimThread(FakeRig()) as sim:
        fw = sim.rig.firmware

        async def go():  # noqa: ANN202
            async with CrazyflieLink(sim.uri, state_period_ms=20, status_period_ms=50) as link:
                port = CflibDronePort(link)
                await asyncio.sleep(0.4)
                tel = port.telemetry(time.monotonic())
                port.send_setpoint(0.0, PositionSetpoint(0.5, 0.0, 1.0, math.pi / 4))
                assert port.sent_setpoint
                port.send_stop(0.01)
                port.send_emergency_stop(0.02)
                await asyncio.sleep(0.1)
                return tel, port
        tel, port = asyncio.run(asyncio.wait_for(go(), 20.0))
    assert tel.link_ok and tel.battery_v == pytest.approx(4.1) and tel.supervisor_info == 0x020E
    # the onboard estimate goes to the Pilot only whole: this firmware logs no stateEstimate.vx..vz
    assert tel.onboard is None
    names = [c[0] for c in fw.calls]
    assert names[:4] == ["command_position", "command_stop", "emergency_stop", "command_stop"]
    assert fw.calls[0][2:] == pytest.approx((0.5, 0.0, 1.0, 45.0))     # yaw: rad in, degrees on the radio
    assert port.emergency_stops_sent == 1 and not port.sent_setpoint


def test_nothing_is_sent_once_the_link_is_lost_and_telemetry_says_so() -> None:
    with SimThread(FakeRig()) as sim:
        async def go():  # noqa: ANN202
            link = CrazyflieLink(sim.uri)
            await link.connect(5.0)
            port = CflibDronePort(link)
            await asyncio.sleep(0.3)

            def mute() -> None:   # the drone goes silent, its socket open: a radio out of range
                sim.sim.crtp.datagram_received = lambda data, addr: None
                sim.sim.crtp.flush_logs = lambda: None
            sim.call(mute)
            t0 = time.monotonic()
            while port.link_ok and time.monotonic() - t0 < 2.0:
                await asyncio.sleep(0.01)
            tel = port.telemetry(time.monotonic())
            port.send_setpoint(0.0, PositionSetpoint(0.0, 0.0, 1.0))
            port.send_emergency_stop(0.0)
            sent = (port.sent_setpoint, port.emergency_stops_sent, link.dropped_sends)
            await link.close()
            return tel, sent
        tel, (sent_setpoint, estops, dropped) = asyncio.run(asyncio.wait_for(go(), 20.0))
    assert not tel.link_ok
    # the port itself holds back (not even a send for the link to drop)
    assert not sent_setpoint and estops == 0 and dropped == 0
