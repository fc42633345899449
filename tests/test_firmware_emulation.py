"""The onboard-firmware emulation against what the real Crazyflie firmware does (crazyflie-facts §2.3,
§4; crtp.md §5-9).  Each test states what it asserts and why.

Closed-loop tests fly a SimRig for a few simulated seconds; sans-I/O tests drive the emulator
directly with synthetic true states.
"""

from __future__ import annotations

import math

import pytest

from lander_hil.config.flight import FlightConfig
from lander_hil.types import Quat, Vec3, quat_from_euler
from lander_hil.firmware.params import ParamError
from lander_hil.sim.firmware import FirmwareEmulator, FirmwareError
from lander_hil.sim.rig import SimRig
from lander_hil.sim.world import RigidState

LEVEL = RigidState(Vec3(0.0, 0.0, 1.0), Quat(0.0, 0.0, 0.0, 1.0), Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0))


def hold(rig: SimRig, setpoint: tuple[float, float, float, float], seconds: float, every_s: float = 0.01,
         probe=None) -> list:
    """Stream a position setpoint at 1/every_s Hz for `seconds`; collect probe(rig) each period."""
    out = []
    for _ in range(round(seconds / every_s)):
        rig.firmware.command_position(rig.t, *setpoint)
        rig.advance(every_s)
        if probe:
            out.append(probe(rig))
    return out


@pytest.fixture
def rig():
    r = SimRig(FlightConfig(), seed=11)
    yield r
    r.close()


def start_sp(rig: SimRig) -> tuple[float, float, float, float]:
    x, y, z = rig.start_position
    return x, y, z, math.degrees(rig.start_yaw_rad)


def test_position_step_settles_like_the_firmware_pid_cascade(rig):
    """A 0.5 m step in x with the default gains.  With kp = 2 /s a perfect velocity loop would give
    a first-order response with a 10-90 % rise time of ln 9 / 2 ≈ 1.1 s and a 1.0 m/s initial
    demand (below the 1 m/s · 1.1 limit); the real velocity loop (kp 25 deg/(m/s), plus the attitude
    and motor lags) makes the cascade an underdamped second-order one, which rises faster and
    overshoots a little (measured: 0.5 s, 7-10 %, 0.88 m/s peak).  Asserted: rise time 0.4-1.3 s,
    speed never above the 1.1 m/s limit, overshoot < 20 % (0.1 m), within 3 cm from 3 s on."""
    x, y, z, yaw = start_sp(rig)
    hold(rig, (x, y, z, yaw), 1.0)
    t0 = rig.t
    trace = hold(rig, (x + 0.5, y, z, yaw), 5.0,
                 probe=lambda r: (r.t - t0, r.world.drone_state().position.x - x, r.world.drone_state().velocity))
    t10 = next(t for t, dx, _ in trace if dx >= 0.05)
    t90 = next(t for t, dx, _ in trace if dx >= 0.45)
    assert 0.4 <= t90 - t10 <= 1.3
    assert max(math.hypot(v.x, v.y) for _, _, v in trace) <= 1.1
    assert max(dx for _, dx, _ in trace) < 0.6
    assert all(abs(dx - 0.5) < 0.03 for t, dx, _ in trace if t >= 3.0)


def test_velocity_and_hover_setpoints_fly_as_commanded(rig):
    """velocityWorld (type 8) makes the drone move at the commanded world velocity; hover
    (type 10) holds the commanded height while moving at a body-frame velocity."""
    fw = rig.firmware
    for _ in range(150):
        fw.command_velocity_world(rig.t, 0.3, -0.2, 0.0, 0.0)
        rig.advance(0.01)
    v = rig.world.drone_state().velocity
    # the switch from position to velocity mode resets every PID, as the firmware's does, so the
    # vz integrator that carried the hover thrust starts again from 0: a small sag while it refills
    assert v.x == pytest.approx(0.3, abs=0.05) and v.y == pytest.approx(-0.2, abs=0.05) and abs(v.z) < 0.1
    z_hold = rig.start_position.z - 0.2
    for _ in range(250):
        fw.command_hover(rig.t, 0.0, 0.0, 0.0, z_hold)
        rig.advance(0.01)
    s = rig.world.drone_state()
    assert s.position.z == pytest.approx(z_hold, abs=0.03)
    assert math.hypot(s.velocity.x, s.velocity.y) < 0.05


def test_a_param_change_changes_the_response_at_once(rig):
    """posCtlPid.xKp halved mid-flight (set_param, as a firmware_params file or cflib would):
    the same step is slower, so the gain is live and named as the firmware's."""
    def speed_after_step(r: SimRig) -> float:
        x, y, z, yaw = start_sp(r)
        hold(r, (x, y, z, yaw), 0.5)
        hold(r, (x + 0.3, y, z, yaw), 0.4)
        return r.world.drone_state().velocity.x

    fast = speed_after_step(rig)
    with SimRig(FlightConfig(), seed=11) as slow_rig:
        assert slow_rig.firmware.set_param("posCtlPid.xKp", 1.0) == 1.0
        assert slow_rig.firmware.get_param("posCtlPid.xKp") == 1.0
        slow = speed_after_step(slow_rig)
    assert slow < 0.75 * fast


def test_params_from_the_constructor_and_bad_params_are_refused():
    """Initial params are validated through the param table; a typo or out-of-range value is a
    clear error naming the param (nothing bad reaches the emulated drone)."""
    fw = FirmwareEmulator({"velCtlPid.vzKi": 10.0}, seed=0)
    assert fw.get_param("velCtlPid.vzKi") == 10.0
    with pytest.raises(ParamError, match="posCtlPid.xKP"):
        fw.set_param("posCtlPid.xKP", 1.0)
    with pytest.raises(ParamError, match="rLimit"):
        FirmwareEmulator({"posCtlPid.rLimit": 200.0})


def test_commander_watchdog_levels_at_half_a_second_and_locks_at_two(rig):
    """Setpoints stop without notify-stop: after 0.5 s the supervisor levels out (WarningLevelOut,
    attitude level), after 2 s the motors stop and the drone is Locked; a later setpoint does not
    restart it (reboot required).  This is the last line of defence when a ground station dies."""
    sp = start_sp(rig)
    hold(rig, (sp[0] + 0.3, *sp[1:]), 0.3)  # tilted, accelerating
    rig.advance(0.6)
    fw = rig.firmware
    assert fw.supervisor_state == "WarningLevelOut"
    rig.advance(0.1)
    assert abs(fw.log_value("stabilizer.roll")) < 3.0 and abs(fw.log_value("stabilizer.pitch")) < 3.0
    assert min(rig.world.motor_rpm) > 10000
    rig.advance(1.4)  # 2.1 s since the last setpoint
    assert fw.supervisor_state == "Locked" and fw.motors_cut
    assert int(fw.log_value("supervisor.info")) & (1 << 6)
    hold(rig, sp, 0.2)
    assert fw.motors_cut


def test_stop_setpoint_cuts_the_motors_without_locking(rig):
    """Generic stop (type 0) is a null setpoint: motors off at once, but not a lock — a new
    position setpoint is obeyed (as on the real firmware)."""
    fw = rig.firmware
    fw.command_stop(rig.t)
    rig.advance(0.02)
    assert fw.motors_cut
    assert fw.supervisor_state != "Locked"
    fw.command_position(rig.t, *start_sp(rig))
    rig.advance(0.02)
    assert not fw.motors_cut


def test_all_zero_legacy_setpoint_cuts_thrust(rig):
    """cflib sends RPYT(0, 0, 0, 0) on every disconnect; on the firmware it cuts thrust."""
    rig.firmware.command_rpyt(rig.t, 0.0, 0.0, 0.0, 0)
    rig.advance(0.02)
    assert rig.firmware.motors_cut


def test_emergency_stop_locks_until_reboot(rig):
    """Emergency stop: motors off and Locked; setpoints and arming requests do not bring it back.
    Only a new FirmwareEmulator (a reboot) flies again."""
    fw = rig.firmware
    fw.emergency_stop(rig.t)
    rig.advance(0.002)
    assert fw.motors_cut  # at once
    rig.advance(0.05)  # the supervisor runs at 25 Hz
    assert fw.locked
    hold(rig, start_sp(rig), 0.1)
    assert fw.arm(rig.t, True) == (False, False)
    assert fw.motors_cut and fw.locked


def test_emergency_stop_watchdog_trips_one_second_after_the_last_keepalive(rig):
    """Inactive until the first keep-alive; then silence for more than 1 s → emergency stop."""
    fw = rig.firmware
    sp = start_sp(rig)
    hold(rig, sp, 1.5)
    assert not fw.locked  # never armed: no watchdog
    fw.emergency_stop_watchdog(rig.t)
    hold(rig, sp, 0.9)
    assert not fw.locked
    hold(rig, sp, 0.2)
    assert fw.locked and fw.motors_cut


def test_tumble_detection_stops_the_motors():
    """Upside down for more than 0.1 s while flying → Crashed, motors off (supervisor tumble check)."""
    fw = FirmwareEmulator(seed=1)
    fw.initialise_hovering(0.0, LEVEL)
    upside_down = RigidState(Vec3(0.0, 0.0, 1.0), quat_from_euler(math.pi, 0.0, 0.0), Vec3(0.0, 0.0, 0.0),
                             Vec3(0.0, 0.0, 0.0))
    t = 0.0
    for _ in range(20):  # 0.04 s
        t += 0.002
        fw.command_position(t, 0.0, 0.0, 1.0, 0.0)
        fw.update(t, upside_down)
    assert fw.supervisor_state == "Flying" and not fw.motors_cut
    for _ in range(60):  # 0.12 s more
        t += 0.002
        fw.command_position(t, 0.0, 0.0, 1.0, 0.0)
        fw.update(t, upside_down)
    assert fw.supervisor_state == "Crashed" and fw.motors_cut
    assert int(fw.log_value("supervisor.info")) & (1 << 7)


def test_estimate_drifts_without_external_pose_and_holds_with_it():
    """Fed by mocap the estimate stays within ~1 cm of the truth; with no external pose (dry-run
    source, nothing sent) it integrates the biased IMU: after 4 s it is off by several cm, the
    error grows faster than linearly, and kalman.varPX grows by orders of magnitude.  The drone
    flies the estimate, so it wanders away from the setpoint in reality."""
    def errors(source: str) -> tuple[list[float], float, float]:
        with SimRig(FlightConfig(), seed=5, estimator_source=source) as r:
            var0 = r.firmware.log_value("kalman.varPX")
            errs = hold(r, start_sp(r), 4.0, probe=lambda rr: math.dist(rr.firmware.estimate[0],
                                                                      rr.world.drone_state().position))
            return errs, var0, r.firmware.log_value("kalman.varPX")

    fed, _, fed_var = errors("mocap")
    blind, var0, blind_var = errors("extpose")
    assert max(fed) < 0.01
    assert blind[-1] > 0.05
    assert blind[-1] > 3 * blind[len(blind) // 2]  # ~t^2: 4x expected, > 3x required
    assert blind_var > 100 * var0 and blind_var > 100 * fed_var


def test_reset_estimation_resets_reads_back_zero_and_reconverges(rig):
    """kalman.resetEstimation = 1: the estimate restarts (large variance, reads back 0 once
    done), then the mocap feed brings the variance below cflib's 0.001 convergence threshold."""
    fw = rig.firmware
    fw.set_param("kalman.resetEstimation", 1)
    rig.advance(0.002)
    assert fw.get_param("kalman.resetEstimation") == 0
    assert fw.log_value("kalman.varPX") > 1.0
    rig.advance(0.3)
    assert fw.log_value("kalman.varPX") < 1e-3
    assert math.dist(fw.estimate[0], rig.world.drone_state().position) < 0.02


def test_kalman_bounds_reset_an_estimate_that_runs_away():
    """|vel| > 10 m/s (or |pos| > 100 m) resets the filter, as kalman_supervisor.c does."""
    fw = FirmwareEmulator(seed=2)
    fw.initialise_hovering(0.0, LEVEL)
    fast = RigidState(Vec3(0.0, 0.0, 1.0), Quat(0.0, 0.0, 0.0, 1.0), Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0))
    fw.update(0.0, fast)
    # an impossible 20 m/s jump in one 10 ms tick: the IMU sees 2000 m/s^2
    fw.update(0.01, RigidState(fast.position, fast.orientation, Vec3(20.0, 0.0, 0.0), fast.angular_velocity))
    assert fw.log_value("kalman.varPX") > 1.0
    assert fw.estimate[1] == (0.0, 0.0, 0.0)


def test_high_level_commander_takes_off_and_lands():
    """From the floor: HL takeoff to 0.5 m in 2 s climbs there (lagging the trajectory at first, as
    the z-velocity integrator starts from zero on the ground); land takes it down and the
    planner going idle stops the motors.  A low-level setpoint afterwards owns the commander and
    HL commands get EBUSY until notify-setpoint-stop (crtp.md §5, §8)."""
    with SimRig(FlightConfig(), seed=3, airborne_start=False) as r:
        fw = r.firmware
        ground = r.world.drone_state().position
        r.advance(0.5)
        fw.set_param("commander.enHighLevel", 1)
        assert fw.hl_takeoff(r.t, ground.z + 0.5, 2.0) == 0
        r.advance(1.0)
        mid = r.world.drone_state().position.z
        r.advance(2.0)
        top = r.world.drone_state().position
        assert ground.z + 0.05 < mid < ground.z + 0.45
        assert top.z == pytest.approx(ground.z + 0.5, abs=0.05)
        assert math.hypot(top.x - ground.x, top.y - ground.y) < 0.05
        assert int(fw.log_value("supervisor.info")) & (1 << 8)  # HL active
        assert fw.hl_land(r.t, ground.z, 2.0) == 0
        r.advance(2.5)
        assert fw.motors_cut and r.world.drone_state().position.z < ground.z + 0.05
        fw.command_position(r.t, ground.x, ground.y, ground.z + 0.3, 0.0)
        assert fw.hl_takeoff(r.t, 0.5, 1.0) == 16
        fw.notify_setpoint_stop(r.t, 0)
        assert fw.hl_takeoff(r.t, 0.5, 1.0) == 0


def test_supervisor_bits_idle_on_the_ground_and_flying():
    """supervisor.info reads 0x020E idle on the ground (armed, auto-arm, can fly, HL finished:
    crtp.md §7's worked value) and sets the flying bit once flying."""
    fw = FirmwareEmulator(seed=0)
    assert int(fw.log_value("supervisor.info")) == 0x020E
    fw.initialise_hovering(0.0, LEVEL)
    fw.update(0.0, LEVEL)
    assert int(fw.log_value("supervisor.info")) & (1 << 4)


def test_log_variables_use_the_firmware_types_and_units():
    """Types as the firmware's log TOC (pm.state int8, supervisor.info uint16, floats elsewhere);
    stabilizer.* in degrees, pitch with the legacy inverted sign (nose down reads negative)."""
    fw = FirmwareEmulator(seed=0)
    assert fw.LOG_VARIABLES["pm.state"] == "int8"
    assert fw.LOG_VARIABLES["supervisor.info"] == "uint16"
    for name in ("stateEstimate.x", "stabilizer.roll", "pm.vbat", "kalman.varPZ"):
        assert fw.LOG_VARIABLES[name] == "float"
    tilted = RigidState(Vec3(0.0, 0.0, 1.0), quat_from_euler(math.radians(10), math.radians(5), 0.0),
                        Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0))
    fw.update(0.0, tilted)
    assert fw.log_value("stabilizer.roll") == pytest.approx(10.0, abs=0.5)
    assert fw.log_value("stabilizer.pitch") == pytest.approx(-5.0, abs=0.5)
    with pytest.raises(FirmwareError, match="stateEstimate.q"):
        fw.log_value("stateEstimate.q")


def test_battery_starts_near_4_1_volts_and_sags_under_load(rig):
    """pm.vbat: ~4.1 V at rest, lower while hovering (internal resistance) and slowly falling over
    the flight; a full 250 mAh pack would hover ~7 min."""
    rest = FirmwareEmulator(seed=0).log_value("pm.vbat")
    assert 4.0 <= rest <= 4.2
    hold(rig, start_sp(rig), 1.0)
    v1 = rig.firmware.log_value("pm.vbat")
    hold(rig, start_sp(rig), 3.0)
    v2 = rig.firmware.log_value("pm.vbat")
    assert 3.6 < v2 < v1 < rest - 0.15
    assert rig.firmware.log_value("pm.state") == 0


def test_a_larger_simulated_battery_discharges_more_slowly():
    """drone.sim_battery_capacity_mah sets the simulated pack (for long soaks): over the same hover,
    a 1000 mAh pack loses much less voltage than a 250 mAh one (not exactly a quarter: the
    sag under load varies with the hover current)."""
    drops = {}
    for mah in (250.0, 1000.0):
        flight = FlightConfig.model_validate({"drone": {"sim_battery_capacity_mah": mah}})
        r = SimRig(flight, seed=11)
        try:
            hold(r, start_sp(r), 1.0)
            v1 = r.firmware.log_value("pm.vbat")
            hold(r, start_sp(r), 4.0)
            drops[mah] = v1 - r.firmware.log_value("pm.vbat")
        finally:
            r.close()
    assert drops[250.0] > 0.0
    assert 0.0 < drops[1000.0] < 0.5 * drops[250.0]


def test_initialise_hovering_starts_converged_at_the_true_pose(rig):
    """The eval/training start: hovering in place, estimate converged, no transient: after 1 s
    without any command other than the initial setpoint the drone is within 2 cm of its start."""
    fw = rig.firmware
    assert fw.supervisor_state == "Flying"
    assert math.dist(fw.estimate[0], rig.start_position) < 1e-9
    hold(rig, start_sp(rig), 1.0)
    assert math.dist(rig.world.drone_state().position, rig.start_position) < 0.02


def test_non_finite_commands_are_refused():
    """A NaN setpoint or pose is a clear error, never a motor command."""
    fw = FirmwareEmulator(seed=0)
    with pytest.raises(FirmwareError, match="non-finite"):
        fw.command_position(0.0, math.nan, 0.0, 1.0, 0.0)
    with pytest.raises(FirmwareError, match="finite"):
        fw.external_pose(0.0, Vec3(0.0, math.inf, 0.0), Quat(0.0, 0.0, 0.0, 1.0))


@pytest.mark.parametrize("physics_hz", [240.0, 1000.0])
def test_firmware_loop_rates_do_not_depend_on_the_physics_rate(physics_hz):
    """The firmware's 100 Hz / 500 Hz loops are gated on `now`, so the step response at 240 Hz
    (the lowest accepted) and 1000 Hz physics matches the 500 Hz one within 2 cm at every 0.1 s."""
    def response(hz: float) -> list[float]:
        with SimRig(FlightConfig(), seed=2, physics_hz=hz) as r:
            x, y, z, yaw = start_sp(r)
            return hold(r, (x + 0.5, y, z, yaw), 3.0, every_s=0.1,
                        probe=lambda rr: rr.world.drone_state().position.x - x)

    ref, other = response(500.0), response(physics_hz)
    assert max(abs(a - b) for a, b in zip(ref, other)) < 0.02


def test_high_level_commands_are_refused_while_locked():
    """After an emergency stop the high-level commander answers EBUSY (16): nothing can spin the
    motors of a locked drone."""
    fw = FirmwareEmulator(seed=0)
    fw.emergency_stop(0.0)
    for k in range(5):
        fw.update(0.01 * k, LEVEL)
    assert fw.locked
    assert fw.hl_takeoff(0.05, 0.5, 1.0) == 16
    fw.update(0.06, LEVEL)
    assert fw.motors_cut
