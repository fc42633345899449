"""The emulator's controller against the firmware's own C code, tick by tick.

tests/data/firmware/controller_pid.npz holds golden vectors recorded from controllerPid,
powerDistribution and powerDistributionCap of bitcraze/crazyflie-firmware (the commit is in the
file; `tools/firmware_vectors.py` wrote it with the `cffirmware` bindings).  CI does not need the
bindings: the vectors are the contract.  Tolerances on EVERY tick: motor commands ±2, desired
attitude 1e-3°, thrust 1 unit (the C code runs in float32, the emulator in float64); also desired
rates 0.01 °/s and the int16 rate-loop outputs ±1.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lander_hil.firmware import params as fwparams
from lander_hil.sim.onboard.controller_pid import ControllerPid
from lander_hil.sim.onboard.pid import Lpf2p, Lpf2p3
from lander_hil.sim.onboard.power_distribution import (BatteryCompensation, THRUST_MAX_N, VMOTOR2THRUST,
                                                       cap_motors, mix_legacy)
from lander_hil.sim.onboard.types import Control, Setpoint, StabMode, State

VECTORS = Path(__file__).parent / "data" / "firmware" / "controller_pid.npz"
MOTOR_TOL = 2
ATTITUDE_TOL_DEG = 1e-3
THRUST_TOL = 1.0
RATE_TOL_DPS = 0.01   # desired rates (not in the contract; measured ≤ 0.003 °/s)
OUTPUT_TOL = 1        # the int16 rate-loop outputs: a float32 rounding can flip one truncation


@pytest.fixture(scope="module")
def vectors():
    with np.load(VECTORS) as data:
        return {k: data[k] for k in data.files}


def _meta(vectors) -> dict:
    return json.loads(str(vectors["meta"]))


def replay(vectors, name: str, ctrl=None) -> dict[str, np.ndarray]:
    """Feed the recorded inputs of one scenario to a fresh controller (the emulated one unless
    given); its outputs per tick."""
    g = {k.split("/", 1)[1]: v for k, v in vectors.items() if k.startswith(name + "/")}
    ctrl = ControllerPid(fwparams.defaults()) if ctrl is None else ctrl
    control = Control()
    n = len(g["tick"])
    out = {"attitude_desired": np.zeros((n, 3)), "rate_desired": np.zeros((n, 3)),
           "actuator_thrust": np.zeros(n), "control_thrust": np.zeros(n),
           "control_rpy": np.zeros((n, 3), int), "motors": np.zeros((n, 4), int)}
    sp, st = Setpoint(), State()
    modes = g["sp_modes"].tolist()
    cols = {k: g[k].astype(float).tolist() for k in ("sp_position", "sp_velocity", "sp_attitude",
                                                     "sp_attitude_rate", "st_position", "st_velocity",
                                                     "st_attitude", "gyro")}
    thrust, body, ticks = g["sp_thrust"].astype(float).tolist(), g["sp_velocity_body"].tolist(), g["tick"].tolist()
    for i in range(n):
        sp = Setpoint()  # a setpoint is not changed once handed over (its modes are read once)
        (sp.mode_x, sp.mode_y, sp.mode_z, sp.mode_roll, sp.mode_pitch, sp.mode_yaw,
         sp.mode_quat) = (StabMode(m) for m in modes[i])
        sp.position, sp.velocity = tuple(cols["sp_position"][i]), tuple(cols["sp_velocity"][i])
        sp.attitude_deg, sp.attitude_rate_dps = tuple(cols["sp_attitude"][i]), tuple(cols["sp_attitude_rate"][i])
        sp.velocity_body, sp.thrust = bool(body[i]), thrust[i]
        st.position, st.velocity = tuple(cols["st_position"][i]), tuple(cols["st_velocity"][i])
        st.attitude_deg = tuple(cols["st_attitude"][i])
        ctrl.update(control, sp, tuple(cols["gyro"][i]), st, ticks[i])
        out["attitude_desired"][i] = ctrl.attitude_desired_deg
        out["rate_desired"][i] = ctrl.rate_desired_dps
        out["actuator_thrust"][i] = ctrl.actuator_thrust
        out["control_thrust"][i] = control.thrust
        out["control_rpy"][i] = (control.roll, control.pitch, control.yaw)
        out["motors"][i] = getattr(ctrl, "motors", None) or cap_motors(mix_legacy(control))
    return {**out, "_golden": g}


def _first_bad(diff: np.ndarray, tol: float) -> str:
    bad = np.flatnonzero(np.any(np.atleast_2d(diff.T).T > tol, axis=-1) if diff.ndim > 1 else diff > tol)
    return f"{bad.size} ticks off (first at index {bad[0]}, max {diff.max():.6g})" if bad.size else ""


def test_vectors_come_from_the_pinned_firmware(vectors):
    meta = _meta(vectors)
    assert meta["firmware_commit"] == "2a18fc299d7b48cf094d26c38a79f33dec64b5d7"
    assert set(meta["scenarios"]) >= {"takeoff_position", "position_steps", "yaw_across_180", "velocity_world",
                                      "hover_type10", "attitude_rpyt", "mode_changes", "saturated", "hl_commander"}


@pytest.mark.parametrize("name", ["takeoff_position", "position_steps", "yaw_across_180", "velocity_world",
                                  "hover_type10", "attitude_rpyt", "mode_changes", "saturated", "hl_commander"])
def test_controller_matches_the_firmware_on_every_tick(vectors, name):
    r = replay(vectors, name)
    g = r["_golden"]
    att = np.abs(r["attitude_desired"] - g["attitude_desired"])
    att = np.minimum(att, 360.0 - att)  # ±180° are the same yaw
    problems = {
        "attitude setpoint (deg)": _first_bad(att, ATTITUDE_TOL_DEG),
        "actuator thrust": _first_bad(np.abs(r["actuator_thrust"] - g["actuator_thrust"]), THRUST_TOL),
        "control thrust": _first_bad(np.abs(r["control_thrust"] - g["control_thrust"]), THRUST_TOL),
        "motor commands": _first_bad(np.abs(r["motors"] - g["motors"]), MOTOR_TOL),
        "rate setpoint (deg/s)": _first_bad(np.abs(r["rate_desired"] - g["rate_desired"]), RATE_TOL_DPS),
        "rate-loop outputs": _first_bad(np.abs(r["control_rpy"] - g["control_rpy"]), OUTPUT_TOL),
    }
    problems = {k: v for k, v in problems.items() if v}
    assert not problems, f"{name}: {problems}"
    # the scenario exercised what it claims: the motors ran and the loop did not sit idle
    assert g["motors"].max() > 30000


def test_saturated_flight_keeps_the_attitude_differential(vectors):
    """At full thrust the cap lowers all four motors together (powerDistributionCap)."""
    g = {k.split("/", 1)[1]: v for k, v in vectors.items() if k.startswith("saturated/")}
    capped = g["motors"].max(axis=1) == 65535
    assert capped.sum() > 50
    c = Control()
    for i in np.flatnonzero(capped)[:200]:
        c.thrust = float(g["control_thrust"][i])
        c.roll, c.pitch, c.yaw = (int(v) for v in g["control_rpy"][i])
        uncapped = mix_legacy(c)
        motors = cap_motors(uncapped)
        excess = max(uncapped) - 65535
        assert all(m == max(0, u - excess) for m, u in zip(motors, uncapped))
        assert np.abs(np.array(motors) - g["motors"][i]).max() <= MOTOR_TOL


@pytest.mark.parametrize("key,cutoff_hz", [("gyro_80hz", 80.0), ("acc_30hz", 30.0)])
def test_sensor_low_pass_matches_the_firmware(vectors, key, cutoff_hz):
    lpf = Lpf2p(1000.0, cutoff_hz)
    out = np.array([lpf.apply(float(x)) for x in vectors["filter_input"]])
    np.testing.assert_allclose(out, vectors[f"filter_{key}"], atol=1e-3, rtol=1e-5)
    # the 3-axis form the emulator runs, fed each sample held for two ticks, as a 500 Hz physics
    # step feeds the 1 kHz filter: the same as the single filter stepped twice
    three = Lpf2p3(1000.0, cutoff_hz)
    singles = [Lpf2p(1000.0, cutoff_hz) for _ in range(3)]
    for x in vectors["filter_input"][:300].astype(float):
        sample = (x, -x, 2.0 * x)
        expected = []
        for f, v in zip(singles, sample):
            f.apply(v)
            expected.append(f.apply(v))
        assert three.apply(sample, times=2) == pytest.approx(tuple(expected), rel=1e-12, abs=1e-12)


def test_battery_compensation_gives_the_commanded_force():
    """CF2.1: the PWM duty times the supply voltage is the motor voltage whose force (the cubic fit)
    is command/65535 × THRUST_MAX_N; a lower battery needs a higher duty."""
    comp = BatteryCompensation()
    for _ in range(2000):
        comp.update(3.7)
    assert comp.supply_voltage_v == pytest.approx(3.7, abs=1e-6)
    for command in (10000, 30000, 38000, 60000):
        duty = comp.pwm(command)
        volts = duty / 65535 * comp.supply_voltage_v
        force = sum(c * volts ** k for k, c in enumerate(VMOTOR2THRUST))
        assert force == pytest.approx(command / 65535 * THRUST_MAX_N, rel=1e-6)
    fresh = BatteryCompensation()  # 4.2 V
    assert comp.pwm(38000) > fresh.pwm(38000)
    assert comp.pwm(1000) == 0.0  # below the fit's minimum force: motor off


@pytest.mark.parametrize("name", ["position_steps", "mode_changes", "saturated"])
def test_cffirmware_backend_reproduces_the_vectors(vectors, name):
    """Where the bindings are built: `--firmware cffirmware`'s adapter (setpoint/state marshalling,
    the reset that takes the C controller over) gives the C code's recorded outputs exactly."""
    pytest.importorskip("cffirmware", reason="the firmware's bindings are not built (tools/build_cffirmware.sh)")
    from lander_hil.sim.onboard.cffirmware_controller import CffirmwareControllerPid

    r = replay(vectors, name, CffirmwareControllerPid(fwparams.defaults()))
    g = r["_golden"]
    assert np.array_equal(r["motors"], g["motors"])
    assert np.array_equal(r["actuator_thrust"].astype(np.float32), g["actuator_thrust"])


def test_estimator_covariance_is_bounded_as_the_kalman_core():
    """kalman_core.c caps every covariance entry at 100 after each update (tools/compare_estimator.py
    measured kalman.varPX = 100, not 10⁴, right after a reset) and keeps the diagonal above 1e-6."""
    from lander_hil.sim.onboard.estimator import PositionEstimator

    est = PositionEstimator()
    est.predict(0.0, 0.0, 0.0, 0.01)
    assert est.cov_xy[0] == 100.0 and est.cov_z[0] == pytest.approx(1.0, rel=1e-3)
    for _ in range(2000):  # a long stream of very precise positions
        est.predict(0.0, 0.0, 0.0, 0.01)
        est.correct(0.1, 0.2, 0.3, 1e-12)
    assert est.cov_xy[0] >= 1e-6 and est.cov_z[0] >= 1e-6
    assert est.p == pytest.approx([0.1, 0.2, 0.3], abs=1e-6)


def test_high_level_planner_follows_the_firmware_planner(vectors):
    """takeoff and go-to through the emulated high-level commander trace the firmware planner's
    setpoints (its 7th-order no-jerk polynomial) to within 0.1 mm and 0.01°, every 10 ms."""
    from lander_hil.sim.firmware import FirmwareEmulator

    golden = vectors["planner_pos_yaw"].astype(float)
    fw = FirmwareEmulator(seed=0)
    rest = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    got = []
    for k in range(len(vectors["planner_t"])):
        t = k / 100.0  # the planner's 100 Hz (the vectors' planner_t)
        if k == 0:
            assert fw.hl_takeoff(t, 1.0, 2.0, yaw_rad=0.0) == 0
        if k == 300:
            assert fw.hl_go_to(t, 1.0, -0.5, 1.2, 0.5, 1.5) == 0
        fw.update_raw(t, *rest)
        got.append([fw.log_value(f"ctrltarget.{n}") for n in ("x", "y", "z", "yaw")])
    got = np.array(got)
    assert np.abs(got[:, :3] - golden[:, :3]).max() < 1e-4
    assert np.abs(got[:, 3] - np.degrees(golden[:, 3])).max() < 0.01


def test_cffirmware_and_the_emulation_fly_the_same_takeoff():
    """Where the bindings are built: a takeoff from the floor in the lockstep rig flies the same
    path with the firmware's C controller as with the emulation (same seed, to 1 mm)."""
    pytest.importorskip("cffirmware", reason="the firmware's bindings are not built (tools/build_cffirmware.sh)")
    from lander_hil.config.flight import load_flight
    from lander_hil.sim.rig import SimRig

    paths = {}
    for firmware in ("emulator", "cffirmware"):
        with SimRig(load_flight("spl"), 0, airborne_start=False, firmware=firmware) as rig:
            x, y, _ = rig.start_position
            path = []
            for _ in range(150):
                rig.firmware.command_position(rig.t, x, y, 0.9, 0.0)
                rig.advance(0.01)
                path.append(tuple(rig.world.drone_state().position))
            paths[firmware] = np.array(path)
    assert paths["emulator"][-1, 2] > 0.5  # it took off
    assert np.abs(paths["emulator"] - paths["cffirmware"]).max() < 1e-3
