"""The emulator's fused hot path (`FirmwareEmulator.update_raw`) against its per-module reference
(`update_reference`: `ControllerPid.update`, `Lpf2p3`, the mixer), bit for bit.

The reference path is what tests/test_firmware_vectors.py holds against the firmware's C code; the
fused path writes the same arithmetic out in one function for speed.  Both emulators get the same
seed, commands and true states (a synthetic drone that rolls, pitches, yaws across ±180° and
climbs), and every motor command, log value and controller output must be equal, not close.
"""

from __future__ import annotations

import math

import pytest

from lander_hil.types import Vec3, quat_from_euler
from lander_hil.sim.firmware import FirmwareEmulator
from lander_hil.sim.world import RigidState

LOGGED = ("stabilizer.roll", "stabilizer.pitch", "stabilizer.yaw", "stabilizer.thrust", "stateEstimate.x",
          "stateEstimate.vz", "ctrltarget.z", "ctrltarget.yaw", "motor.m1", "motor.m4", "pm.vbat", "supervisor.info",
          "gyro.x", "gyro.y", "gyro.z", "controller.roll", "controller.yaw", "controller.rollRate",
          "controller.yawRate", "controller.cmd_pitch", "posCtl.targetVX", "posCtl.targetVZ")


def truth_at(t: float) -> tuple[tuple, tuple, tuple, tuple]:
    """A drone wobbling in roll/pitch, yawing through ±180° and drifting: (pos, orn, vel, avel)."""
    roll, pitch = 0.2 * math.sin(7.0 * t), 0.15 * math.cos(5.0 * t)
    yaw = math.remainder(2.5 * t + 3.0, 2.0 * math.pi)
    pos = (0.3 * math.sin(t), 0.2 * t, 0.6 + 0.1 * math.sin(2.0 * t))
    vel = (0.3 * math.cos(t), 0.2, 0.2 * math.cos(2.0 * t))
    avel = (1.4 * math.cos(7.0 * t), -0.75 * math.sin(5.0 * t), 2.5)
    return pos, tuple(quat_from_euler(roll, pitch, yaw)), vel, avel


def script(fw: FirmwareEmulator, step: int, now: float) -> None:
    """The commands of one scripted flight, at 100 Hz: every setpoint type, a gain change, a stop."""
    if step % 5:
        return
    s = step // 5  # 100 Hz command index
    if s < 150:
        fw.command_position(now, 0.5, -0.2, 0.8, 170.0 + 0.2 * s)  # the yaw setpoint crosses 180°
    elif s < 200:
        fw.command_velocity_world(now, 0.3, -0.1, 0.05, 40.0)
    elif s < 250:
        fw.command_hover(now, 0.2, 0.1, -30.0, 0.7)
    elif s < 300:
        fw.command_rpyt(now, 5.0, -3.0, 10.0, 0 if s < 252 else 38000)
    elif s < 400:
        if s == 300:
            fw.set_param("pid_rate.roll_kp", 300.0)
            fw.set_param("pid_attitude.yaw_kd", 0.5)
        fw.command_position(now, -0.4, 0.6, 2.0, -120.0)  # far: saturated motors
    elif s < 420:
        fw.command_stop(now)  # thrust 0: outputs zeroed, the PIDs reset
    else:
        fw.command_position(now, 0.0, 0.0, 1.0, 10.0)


@pytest.mark.parametrize("physics_hz", [500.0, 350.0, 1000.0])
def test_fused_path_flies_bit_identical_to_the_reference(physics_hz):
    fused, reference = FirmwareEmulator(seed=5), FirmwareEmulator(seed=5, fused=False)
    pos, orn, vel, avel = truth_at(0.0)
    start = RigidState(Vec3(*pos), orn, Vec3(*vel), Vec3(*avel))
    for fw in (fused, reference):
        fw.initialise_hovering(0.0, start)
    calls = {"n": 0}
    update = fused.controller.update

    def counted_update(*args):
        calls["n"] += 1
        return update(*args)

    fused.controller.update = counted_update  # type: ignore[method-assign]
    steps_per_cmd = physics_hz / 100.0
    n_steps = int(4.5 * physics_hz)
    next_cmd, step_cmd = 0.0, 0
    seen_saturated = seen_stopped = False
    for k in range(1, n_steps + 1):
        now = k / physics_hz
        if k >= next_cmd:
            for fw in (fused, reference):
                script(fw, step_cmd * 5, now)
            step_cmd += 1
            next_cmd += steps_per_cmd
        truth = truth_at(now)
        m_fused, m_ref = fused.update_raw(now, *truth), reference.update_raw(now, *truth)
        assert m_fused == m_ref, f"motors differ at t={now:.4f} s: {m_fused} != {m_ref}"
        seen_saturated |= max(m_fused) == 65535
        seen_stopped |= max(m_fused) == 0
        if k % 50 == 0:
            for name in LOGGED:
                assert fused.log_value(name) == reference.log_value(name), f"{name} at t={now:.3f} s"
    cf, cr = fused.controller, reference.controller
    assert cf.attitude_desired_deg == cr.attitude_desired_deg
    assert cf.rate_desired_dps == cr.rate_desired_dps
    for pf, pr in zip(cf.attitude.pids(), cr.attitude.pids()):
        assert (pf.integ, pf.prev_measured, pf.desired) == (pr.integ, pr.prev_measured, pr.desired)
    # the flight took the fused path (ControllerPid.update runs no tick of it), saturated, stopped
    assert calls["n"] == 0
    assert seen_saturated and seen_stopped
    assert fused.supervisor_state == "Flying"

