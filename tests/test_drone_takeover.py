"""One ground station per drone: the simulated Crazyflie refuses a second client while the first is
active, a refused cflib client fails with a clear error instead of hanging, and a link that never
flew lets go of the drone without touching its motors (a stop would cut another station's flight).

Protocol level over real UDP and unmodified cflib, against a fake firmware (no physics, fast);
the whole `lander-hil fly` against `lander-hil sim` is in test_fly_drone_state.py.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from crtp_harness import FakeFirmware, FakeRig, SimThread
from lander_hil.firmware.supervisor import FLYING_REASON, LOCKED_REASON, refusal_reasons
from lander_hil.types import Quat, Vec3
from lander_hil.link import CrazyflieLink, LinkError
from lander_hil.lab.crtp_server import CLIENT_SILENCE_S


def run(coro, timeout_s: float = 30.0):
    """Every test coroutine is bounded: cflib must never stall the suite."""
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def _motor_commands(fw: FakeFirmware) -> list[tuple]:
    return [c for c in fw.calls if c[0].startswith(("command_", "notify_", "emergency_"))]


def test_a_second_ground_station_is_refused_while_the_first_is_active():
    with SimThread(FakeRig()) as sim:
        fw = sim.rig.firmware

        async def go():
            async with CrazyflieLink(sim.uri) as first:
                async def stream() -> None:                 # as `fly` does: extpose at 100 Hz
                    while True:
                        first.send_extpose(Vec3(0.0, 0.0, 0.5), Quat(0.0, 0.0, 0.0, 1.0))
                        await asyncio.sleep(0.01)
                streaming = asyncio.create_task(stream())
                writes_before = len(fw.param_writes)
                t0 = time.monotonic()
                with pytest.raises(LinkError, match="never answered within 1 s.*another ground station.*one client at a time"):
                    await CrazyflieLink(sim.uri).connect(timeout_s=1.0)
                assert time.monotonic() - t0 < 4.0          # a clear error, not a hang
                streaming.cancel()
                assert len(fw.param_writes) == writes_before   # the second wrote nothing
                # the first is untouched: its params and telemetry still work
                await first.apply_params({"posCtlPid.xKp": 1.9})
                assert first.telemetry.supervisor_info == 0x020E and not first.link_lost
            # once the first has been silent CLIENT_SILENCE_S, the next one is accepted
            await asyncio.sleep(CLIENT_SILENCE_S + 0.3)
            async with CrazyflieLink(sim.uri) as second:
                assert await second.wait_for_supervisor(2.0) == 0x020E
        run(go())
        assert sim.sim.crtp.refused_datagrams > 0
        assert any("refused" in line and "one ground station at a time" in line for line in sim.lines)
        assert sim.sim.crtp.connections == 2


def test_letting_go_of_a_drone_never_flown_sends_nothing_to_its_motors():
    with SimThread(FakeRig()) as sim:
        fw = sim.rig.firmware

        async def go():
            link = CrazyflieLink(sim.uri)
            await link.connect(timeout_s=5.0)
            await link.close(command_motors=False)
            await asyncio.sleep(0.2)
            assert _motor_commands(fw) == []   # not even cflib's all-zero setpoint on close
            await asyncio.sleep(CLIENT_SILENCE_S + 0.3)
            link = CrazyflieLink(sim.uri)
            await link.connect(timeout_s=5.0)
            await link.close()                 # a link that flew stops the motors on close
            await asyncio.sleep(0.2)
        run(go())
        kinds = [c[0] for c in _motor_commands(fw)]
        assert "command_stop" in kinds and "command_rpyt" in kinds


def test_the_drone_state_a_link_reads_decides_the_refusal():
    flying = FakeFirmware()
    flying.values["supervisor.info"] = 0x021E           # can fly + flying (another station's)
    with SimThread(FakeRig(flying)) as sim:
        async def go():
            async with CrazyflieLink(sim.uri) as link:
                return await link.wait_for_supervisor(2.0)
        info = run(go())
    assert refusal_reasons(info) == [FLYING_REASON]
    assert refusal_reasons(info, allow_flying=True) == []
    assert refusal_reasons(0x024C) == [LOCKED_REASON]   # locked after an e-stop
    assert refusal_reasons(0x020E) == []                # a CF2.1 idle on the ground


def test_a_ground_station_that_closed_its_link_is_followed_at_once():
    # `lander-hil params apply` then `lander-hil fly` back to back: the second one's first request,
    # sent while the first was still closing, is held and answered once the first has gone (cflib
    # never resends it, so dropping it would hang the second connect)
    with SimThread(FakeRig()) as sim:
        async def go():
            async with CrazyflieLink(sim.uri) as first:
                await first.apply_params({"posCtlPid.xKp": 1.8})
            t0 = time.monotonic()
            async with CrazyflieLink(sim.uri) as second:
                await second.wait_for_supervisor(2.0)
            return time.monotonic() - t0
        # a dropped request would hang the connect until its 10 s timeout; held and answered it takes
        # 1-2 s (3.1 s seen on a loaded 2-core CI machine)
        assert run(go()) < 6.0
        assert sim.sim.crtp.connections == 2


def test_params_commands_never_touch_the_motors_and_refuse_to_change_a_flying_drone(tmp_path, capsys):
    from lander_hil.cli import main

    flying = FakeFirmware()
    flying.values["supervisor.info"] = 0x021E           # in the air under another ground station
    good = tmp_path / "set.yaml"
    good.write_text("params:\n  posCtlPid.zKp: 2.5\n")
    with SimThread(FakeRig(flying)) as sim:
        assert main(["params", "dump", "--uri", sim.uri]) == 0
        time.sleep(CLIENT_SILENCE_S + 0.2)
        assert main(["params", "apply", str(good), "--uri", sim.uri]) == 1
        time.sleep(0.2)
    assert "already flying" in capsys.readouterr().err
    assert flying.param_writes == [] and _motor_commands(flying) == []
