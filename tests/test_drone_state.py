"""The refusal reasons for the states the simulated firmware really reaches (FirmwareEmulator)."""

from __future__ import annotations

from lander_hil.firmware.supervisor import (CRASHED_REASON, FLYING_REASON, LOCKED_REASON, TUMBLED_REASON,
                                         refusal_reasons)
from lander_hil.types import Quat, Vec3
from lander_hil.sim.firmware import FirmwareEmulator
from lander_hil.sim.world import RigidState

LEVEL, UPSIDE_DOWN = Quat(0.0, 0.0, 0.0, 1.0), Quat(1.0, 0.0, 0.0, 0.0)


def _rest(fw: FirmwareEmulator, orientation: Quat, seconds: float, t0: float = 0.0) -> float:
    """Run the firmware on a drone at rest on the floor; returns the end time."""
    truth = RigidState(Vec3(0.0, 0.0, 0.01), orientation, Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0))
    t = t0
    while t < t0 + seconds:
        fw.update(t, truth)
        t += 0.002
    return t


def test_an_idle_drone_may_fly_and_a_hovering_one_is_already_flying():
    fw = FirmwareEmulator()
    _rest(fw, LEVEL, 0.2)
    assert refusal_reasons(fw.supervisor_info()) == []
    hovering = FirmwareEmulator()
    hovering.initialise_hovering(0.0, RigidState(Vec3(0, 0, 0.6), LEVEL, Vec3(0, 0, 0), Vec3(0, 0, 0)))
    assert refusal_reasons(hovering.supervisor_info()) == [FLYING_REASON]


def test_emergency_stop_and_stabilizer_stop_lock_the_drone():
    fw = FirmwareEmulator()
    fw.emergency_stop(0.0)
    _rest(fw, LEVEL, 0.2)
    assert refusal_reasons(fw.supervisor_info()) == [LOCKED_REASON]
    fw = FirmwareEmulator()
    fw.set_param("stabilizer.stop", 1)
    _rest(fw, LEVEL, 0.2)
    reasons = refusal_reasons(fw.supervisor_info(), stabilizer_stop=fw.get_param("stabilizer.stop"))
    assert reasons[0].startswith("stabilizer.stop is 1") and LOCKED_REASON in reasons


def test_a_drone_put_down_upside_down_is_tumbled():
    fw = FirmwareEmulator()
    _rest(fw, UPSIDE_DOWN, 0.5)                    # upside down for > 0.1 s
    assert TUMBLED_REASON in refusal_reasons(fw.supervisor_info())
    assert CRASHED_REASON not in refusal_reasons(fw.supervisor_info())   # it never flew
