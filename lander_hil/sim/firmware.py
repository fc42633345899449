"""What the Crazyflie's onboard firmware does with our commands: a sans-I/O emulation.

`FirmwareEmulator.update(now, truth)` is called at the physics rate with the TRUE state; the
emulator derives from it what the drone's sensors would report and flies its OWN estimate, so a
wrong estimate (extpose stopped, estimator reset) looks wrong.  It returns the four 16-bit motor
commands.  Every gain, limit and switch is a firmware parameter of `lander_hil/firmware/params.py`,
read live, so one `firmware_params/*.yaml` configures this and a real drone alike.

Modelled after `bitcraze/crazyflie-firmware@2a18fc29` (crazyflie-facts.md §2.3, §4; crtp.md §5-8):

* Controller: `lander_hil/sim/onboard/controller_pid.py` (controller_pid.c, pid.c) and
  `onboard/power_distribution.py` (legacy quad-X mixer, powerDistributionCap), run at the
  firmware's 1 kHz stabilizer ticks and held against golden vectors from the firmware's C code
  (tests/test_firmware_vectors.py); `controller="cffirmware"` flies that C code itself.  Internally
  `_att_deg` is right-handed (pitch > 0 = nose down = +x acceleration); the controller's state_t and
  the log carry pitch with the firmware's legacy inverted sign.  The gyro passes the IMU driver's
  80 Hz low-pass; the accelerometer's 30 Hz low-pass is not modelled (the estimator takes the
  10 ms mean acceleration, itself a low-pass).
* Estimator (`onboard/estimator.py`: a Kalman filter on position/velocity, kalman_core.c's
  structure reduced to what the controllers see; tools/compare_estimator.py compares it with the
  firmware's core): predicted at 100 Hz from an IMU derived from the truth with a random
  accelerometer bias (σ `ACC_BIAS_SIGMA_MPS2` per world axis, drawn per seed) and noise; corrected
  by extpos/extpose with the weight of `locSrv.extPosStdDev`; process noise as the firmware's
  procNoiseAcc_xy = 0.5, procNoiseAcc_z = 1.0 (m/s²).  Without external poses the estimate drifts
  ~½·bias·t² and kalman.varP* grows (~t³).  Attitude: true roll/pitch plus a small constant error
  per seed (accelerometer misalignment), yaw plus an error that integrates the gyro bias and is
  pulled back by extpose quaternions.  Gyro white noise is left out (the firmware low-passes the
  gyro).  `kalman.resetEstimation` = 1 resets (origin, σ 100 m in x/y, 1 m in z) and reads back 0;
  |pos| > 100 m or |vel| > 10 m/s also resets (kalman_supervisor.c).
* Commander: priorities DISABLE < HIGHLEVEL < CRTP; setpoint watchdog (> 0.5 s while flying:
  level out, x/y off, z kept; > 2 s: motors off, Locked); legacy RPYT with the thrust lock (until
  a thrust-0 packet) — all-zero RPYT cuts thrust; stop = null setpoint; notify-setpoint-stop hands
  over to the high-level planner, which emits a null setpoint (motors off) while idle.
* High-level commander (`onboard/planner.py`): takeoff / land / go_to / stop as smooth trajectories (the firmware
  planner's 7th-order polynomial: zero velocity, acceleration and jerk at both ends); accepted
  only while no low-level stream owns the commander (crtp.md §5), EBUSY when flying is not allowed.  `commander.enHighLevel` is stored but,
  as in the current firmware, has no effect (crtp.md §3: deprecated).
* Supervisor (`onboard/supervisor.py`, crtp.md §7), updated at 25 Hz as the firmware's (so a lock shows up to 40 ms after
  its cause; the motors stop at once): auto-arm (CF2.1), Flying/Landed from motor activity, tumble check
  (acc z < 0.5 g for 1 s or < -0.2 g for 0.1 s; free fall resets) → Crashed, motors off;
  emergency stop (packet, watchdog after first keep-alive 1 s, `stabilizer.stop` ≠ 0) → Locked
  until reboot (a new FirmwareEmulator); `supervisor.info` bitfield.
* Battery (`onboard/power_management.py`): a 250 mAh LiPo; open-circuit voltage from state of
  charge, sag through 0.12 Ω internal resistance under a current that grows with the motor
  commands (≈ 2.1 A at hover, ≈ 7 min of hover from full), updated at 10 Hz; pm.state 3 (low
  power) after 5 s below 3.2 V.  The CF2.1 build's thrust battery compensation is
  `onboard/power_distribution.BatteryCompensation`, for a world that models PWM and voltage.

Each update runs the 1 kHz stabilizer ticks up to `now` (s), counted from the first update, so any
physics rate keeps the firmware's loop rates (a physics step longer than 1 ms runs several ticks on
the same sensors).
"""

from __future__ import annotations

import math
import random
from enum import Enum
from typing import Mapping

import numpy as np

from lander_hil.types import Quat, Vec3, euler_from_quat
from lander_hil.firmware import params as fwparams
from lander_hil.firmware.watchdogs import COMMANDER_WDT_SHUTDOWN_S
from lander_hil.sim.crazyflie_model import GRAVITY_MPS2, load_model
from lander_hil.sim.onboard import FIRMWARE_CONTROLLERS
from lander_hil.sim.onboard.controller_pid import (INT16_MAX, MAIN_LOOP_RATE_HZ, POSITION_DIVIDER, ControllerPid,
                                                   integrate_yaw_rate)
from lander_hil.sim.onboard.estimator import PositionEstimator
from lander_hil.sim.onboard.supervisor import (CAN_FLY as _CAN_FLY, MOTORS_ALLOWED as _MOTORS_ALLOWED,
                                              FLYING, LOCKED, WARNING_LEVEL_OUT, SUPERVISOR_STATE_NAMES, Supervisor)
from lander_hil.sim.onboard.planner import Planner, PlannerState
from lander_hil.sim.onboard.power_management import BATTERY_CAPACITY_AH, PowerManagement
from lander_hil.sim.onboard.pid import Lpf2p3, cap_angle
from lander_hil.sim.onboard.power_distribution import cap_motors
from lander_hil.sim.onboard.types import Control, Setpoint, StabMode, State
from lander_hil.sim.world import RigidState

POSITION_RATE_HZ = 100.0  # the commander/estimator/supervisor work of this emulation (the position loop's rate)
UINT16_MAX = 65535
#: crtp_commander_rpyt.c: a legacy thrust below MIN is 0, above MAX is MAX
RPYT_MIN_THRUST = 1000
RPYT_MAX_THRUST = 60000
#: the IMU driver's low-pass on the gyro (sensors_bmi088: 80 Hz at the 1 kHz sample rate)
GYRO_LPF_CUTOFF_HZ = 80.0

FREE_FALL_ACC_G = 0.1

PRIO_DISABLE, PRIO_HIGHLEVEL, PRIO_CRTP = 0, 1, 2
#: Position ticks (100 Hz) per supervisor update (25 Hz, as the firmware's) and per battery update.
SUPERVISOR_DIVIDER = 4
BATTERY_DIVIDER = 10

# estimator noise model
ACC_BIAS_SIGMA_MPS2 = 0.05  # 5 mg residual after the firmware's level calibration
ACC_NOISE_MPS2 = 0.1  # std of the 10 ms mean acceleration (vibration dominates the sensor noise)
GYRO_BIAS_SIGMA_DPS = 0.2
ATT_ERROR_SIGMA_DEG = 0.1  # IMU mounting misalignment
EXTPOSE_YAW_GAIN = 0.1


_RAD2DEG = 180.0 / math.pi
_INT16_MAX_F = float(INT16_MAX)
_TICK_S = 1.0 / MAIN_LOOP_RATE_HZ
_D, _A, _V = StabMode.DISABLE, StabMode.ABS, StabMode.VELOCITY
_atan2, _asin = math.atan2, math.asin
_NULL_SETPOINT = Setpoint()


class FirmwareError(ValueError):
    """A command the emulated firmware cannot take (non-finite values, unknown log variable)."""


class CommanderMode(Enum):
    """Which low-level setpoint the commander holds (the CRTP packet type that set it)."""

    NONE = "none"          # nothing received yet
    STOP = "stop"          # the null setpoint (motors off)
    POSITION = "position"  # generic type 7
    VELOCITY = "velocity"  # generic types 1/8 (world frame)
    HOVER = "hover"        # generic types 5/10 (body-frame velocity, absolute height)
    RPYT = "rpyt"          # legacy roll/pitch/yaw-rate/thrust


ERRNO_OK, ERRNO_EBUSY, ERRNO_EINVAL = 0, 16, 22


def _finite(*values: float) -> bool:
    # a sum of floats is finite only if every term is (inf or nan in any term propagates); only
    # an overflowing sum of huge finite values needs the value-by-value check
    return math.isfinite(sum(values)) or all(math.isfinite(v) for v in values)


class FirmwareEmulator:
    """The onboard firmware of a simulated Crazyflie 2.1 (PID controller, Kalman-like estimator)."""

    #: Log variables this emulation provides and their firmware types (crtp.md §9).
    LOG_VARIABLES: Mapping[str, str] = {
        **{f"stateEstimate.{n}": "float" for n in ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")},
        **{f"stabilizer.{n}": "float" for n in ("roll", "pitch", "yaw", "thrust")},
        "pm.vbat": "float", "pm.vbatMV": "uint16", "pm.state": "int8", "pm.batteryLevel": "uint8",
        "supervisor.info": "uint16",
        "kalman.varPX": "float", "kalman.varPY": "float", "kalman.varPZ": "float",
        **{f"motor.m{i}": "uint32" for i in range(1, 5)},
        **{f"ctrltarget.{n}": "float" for n in ("x", "y", "z", "yaw")},
        **{f"locSrv.{n}": "float" for n in ("x", "y", "z", "qx", "qy", "qz", "qw")},
        # controller_pid.c's log group: desired attitude (deg, pitch with the legacy sign), desired
        # rates (deg/s), the control outputs and the position loop's thrust
        **{f"controller.{n}": "float" for n in ("roll", "pitch", "yaw", "rollRate", "pitchRate", "yawRate",
                                                 "cmd_thrust", "cmd_roll", "cmd_pitch", "cmd_yaw", "actuatorThrust")},
        # the IMU driver's gyro after its low-pass (deg/s, body frame), as the rate loop reads it
        **{f"gyro.{a}": "float" for a in "xyz"},
        # position_controller_pid.c: the velocity setpoint (m/s, x/y yaw-aligned body frame)
        **{f"posCtl.target{a}": "float" for a in ("VX", "VY", "VZ")},
    }

    def __init__(self, params: Mapping[str, float] | None = None, seed: int = 0, *,
                 battery_capacity_ah: float = BATTERY_CAPACITY_AH, controller: str = "emulator",
                 fused: bool = True) -> None:
        if controller not in FIRMWARE_CONTROLLERS:
            raise FirmwareError(f"unknown firmware controller {controller!r}; choose one of: "
                                f"{', '.join(FIRMWARE_CONTROLLERS)}")
        self._params: dict[str, float | int] = fwparams.defaults()
        if params:
            self._params.update(fwparams.check_set(params))
        rng = random.Random(seed)
        self._rng = rng
        # IMU noise drawn in seeded blocks (numpy): far cheaper per value than random.gauss
        self._np_rng = np.random.default_rng(rng.getrandbits(32))
        self._normals: list[float] = []
        self._normal_i = 0
        self.hover_thrust_pwm = load_model().hover_pwm  # for initialise_hovering's integrators
        # the firmware's PID controller (controller_pid.c), its gains and limits read live from params
        if controller == "cffirmware":
            from lander_hil.sim.onboard.cffirmware_controller import CffirmwareControllerPid

            self.controller: ControllerPid = CffirmwareControllerPid()  # type: ignore[assignment]
        else:
            self.controller = ControllerPid()
        self.controller_name = controller
        self._c_motors = controller == "cffirmware"  # the C code's own power distribution too
        # update_raw's fused path (False: every tick through the modules, `update_reference`)
        self._fused = fused
        # ... which writes out this controller's arithmetic: only the emulator's own with plain
        # attitude PIDs (the firmware defaults); `_fused_setpoint` is the setpoint whose modes the
        # controller has read, which it may fly
        self._fusable = type(self.controller) is ControllerPid and self.controller.attitude.plain
        self._fused_setpoint: Setpoint | None = None
        unknown = self.controller.param_names - set(fwparams.PARAMS)
        assert not unknown, f"controller params not in the param table: {unknown}"
        for name in self.controller.param_names:
            self.controller.set_param(name, self._params[name])
        self._control = Control()
        self._state_est = State()
        self._gyro_lpf = Lpf2p3(MAIN_LOOP_RATE_HZ, GYRO_LPF_CUTOFF_HZ)
        self._gyro_dps = (0.0, 0.0, 0.0)       # this update's gyro, before the low-pass
        self._gyro_filtered_dps = (0.0, 0.0, 0.0)  # after it, at the last tick run (the gyro.* log)

        # sensors / estimator error model (drawn once per seed)
        g = rng.gauss
        self._acc_bias = (g(0.0, ACC_BIAS_SIGMA_MPS2), g(0.0, ACC_BIAS_SIGMA_MPS2), g(0.0, ACC_BIAS_SIGMA_MPS2))
        self._gyro_bias_z_dps = g(0.0, GYRO_BIAS_SIGMA_DPS)
        self._att_err_roll = g(0.0, ATT_ERROR_SIGMA_DEG)
        self._att_err_pitch = g(0.0, ATT_ERROR_SIGMA_DEG)
        self._yaw_err = 0.0
        self._true_yaw_deg = 0.0
        self.estimator = PositionEstimator()
        self._prev_truth_vel: tuple[float, float, float] | None = None

        # timing: the firmware's 1 kHz stabilizer ticks, counted from the first update
        self._tick = 0           # 100 Hz system ticks done (supervisor/battery dividers)
        self._fw_tick = -1       # last 1 kHz stabilizer tick run
        self._tick_origin_s: float | None = None
        self._now = 0.0
        self._last_pos_now = -math.inf

        # commander
        self._priority = PRIO_DISABLE
        self._sp_mode = CommanderMode.NONE
        self._sp_lowlevel = Setpoint()  # the last low-level setpoint, as the firmware's setpoint_t
        self._sp_time = -math.inf
        self._thrust_locked = True
        self._setpoint = Setpoint()     # what the controller flies this tick (after the supervisor)
        # high-level planner
        self.planner = Planner()

        # supervisor (supervisor.c): its state is the Supervisor's; the facade reads it through
        # the properties below
        self.supervisor = Supervisor()

        # outputs
        self._motors = (0, 0, 0, 0)
        self._att_deg = (0.0, 0.0, 0.0)  # estimated roll, pitch (right-handed: + nose down), yaw
        self._target = (0.0, 0.0, 0.0, 0.0)
        self._locsrv = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)

        # battery
        self.power = PowerManagement(battery_capacity_ah)

    # ------------------------------------------------------------------ params
    def set_param(self, name: str, value: object) -> float | int:
        """Write a firmware param (validated); takes effect at once.  Returns the stored value."""
        v = fwparams.check_value(name, value)
        self._params[name] = v
        self.controller.set_param(name, v)
        if name == "stabilizer.stop" and v:
            self._estop = True
        return v

    def get_param(self, name: str) -> float | int:
        """Read a firmware param (kalman.resetEstimation reads 0 once the reset is done)."""
        fwparams.lookup(name)
        return self._params[name]

    # ------------------------------------------------------------------ commands
    def _accept_low_level(self, now: float, mode: CommanderMode, setpoint: Setpoint,
                          values: tuple[float, ...]) -> bool:
        if not _finite(now, *values):
            raise FirmwareError(f"setpoint {mode.value} with a non-finite value: {values}")
        if self._priority > PRIO_CRTP:
            return False
        self._priority = PRIO_CRTP
        self.planner.stop()  # a low-level setpoint stops the planner
        self._sp_mode = mode
        self._sp_lowlevel = setpoint
        self._sp_time = now
        return True

    def command_position(self, now: float, x: float, y: float, z: float, yaw_deg: float) -> None:
        """Generic commander type 7: absolute position (m) and yaw (deg)."""
        sp = Setpoint()
        sp.mode_x = sp.mode_y = sp.mode_z = sp.mode_yaw = _A
        sp.position = (float(x), float(y), float(z))
        sp.attitude_deg = (0.0, 0.0, float(yaw_deg))
        self._accept_low_level(now, CommanderMode.POSITION, sp, (x, y, z, yaw_deg))

    def command_velocity_world(self, now: float, vx: float, vy: float, vz: float, yawrate_dps: float) -> None:
        """World velocity (m/s) and yaw rate (deg/s) AS THE LEGACY TYPE 1 CARRIES IT: this negates it
        (crtp_commander_generic.c's legacy decoder does); type 8 carries it unnegated and the CRTP
        layer flips it before calling this."""
        sp = Setpoint()
        sp.mode_x = sp.mode_y = sp.mode_z = sp.mode_yaw = _V
        sp.velocity = (float(vx), float(vy), float(vz))
        sp.attitude_rate_dps = (0.0, 0.0, -float(yawrate_dps))
        self._accept_low_level(now, CommanderMode.VELOCITY, sp, (vx, vy, vz, yawrate_dps))

    def command_hover(self, now: float, vx: float, vy: float, yawrate_dps: float, z_distance: float) -> None:
        """Body-frame velocity (m/s), yaw rate (deg/s) as the LEGACY type 5 carries it (negated here;
        type 10 carries it unnegated and the CRTP layer flips it first), absolute height (m)."""
        sp = Setpoint()
        sp.mode_x = sp.mode_y = sp.mode_yaw = _V
        sp.mode_z = _A
        sp.velocity = (float(vx), float(vy), 0.0)
        sp.velocity_body = True
        sp.position = (0.0, 0.0, float(z_distance))
        sp.attitude_rate_dps = (0.0, 0.0, -float(yawrate_dps))
        self._accept_low_level(now, CommanderMode.HOVER, sp, (vx, vy, z_distance, yawrate_dps))

    def command_rpyt(self, now: float, roll_deg: float, pitch_deg: float, yawrate_dps: float, thrust: int) -> None:
        """Legacy RPYT as decoded from the packet: roll (deg), pitch (deg, legacy sign: + nose up,
        cflib has already negated the user's pitch), yaw rate (deg/s, negated as the firmware does),
        raw thrust 0..65535 (below 1000 → 0, above 60000 → 60000).  Thrust stays locked (0) until
        one packet with thrust 0 arrives."""
        thrust = int(thrust)
        if not 0 <= thrust <= UINT16_MAX:
            raise FirmwareError(f"legacy setpoint thrust must be 0..65535, got {thrust}")
        if self._priority == PRIO_DISABLE:
            self._thrust_locked = True
        if thrust == 0:
            self._thrust_locked = False
        if self._thrust_locked or thrust < RPYT_MIN_THRUST:
            thrust = 0
        sp = Setpoint()
        sp.mode_roll = sp.mode_pitch = _A
        sp.mode_yaw = _V
        sp.attitude_deg = (float(roll_deg), float(pitch_deg), 0.0)
        sp.attitude_rate_dps = (0.0, 0.0, -float(yawrate_dps))
        sp.thrust = float(min(thrust, RPYT_MAX_THRUST))
        self._accept_low_level(now, CommanderMode.RPYT, sp, (roll_deg, pitch_deg, yawrate_dps))

    def command_stop(self, now: float) -> None:
        """Generic commander type 0: the null setpoint, motors off (not a lock)."""
        self._accept_low_level(now, CommanderMode.STOP, Setpoint(), ())

    def notify_setpoint_stop(self, now: float, remain_valid_ms: int = 0) -> None:
        """Meta commander: drop to the lowest priority so the high-level planner takes over
        (the firmware ignores remain_valid_ms).  An idle planner emits a null setpoint."""
        if self._priority >= PRIO_HIGHLEVEL:
            self._priority = PRIO_HIGHLEVEL
            self._sp_time = now
            x, y, z, yaw = self._target
            self.planner.last = (x, y, z, yaw)

    def _fuse_position(self, position: Vec3) -> tuple[float, float, float]:
        """One position measurement (m) into the estimator, weight locSrv.extPosStdDev."""
        x, y, z = position
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise FirmwareError(f"external position must be finite, got {tuple(position)}")
        sd = self._params["locSrv.extPosStdDev"]
        self.estimator.correct(x, y, z, sd * sd)
        return x, y, z

    def external_position(self, now: float, position: Vec3) -> None:
        """extpos: one position measurement (m) for the estimator, weight locSrv.extPosStdDev."""
        self._locsrv = self._fuse_position(position) + self._locsrv[3:]

    def external_pose(self, now: float, position: Vec3, orientation: Quat) -> None:
        """extpose: position (m) and orientation (x, y, z, w); the quaternion corrects the yaw."""
        qx, qy, qz, qw = orientation
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not (math.isfinite(n) and n > 1e-6):
            raise FirmwareError(f"external pose quaternion must be finite and non-zero, got {tuple(orientation)}")
        x, y, z = self._fuse_position(position)
        yaw_meas = _atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)) * _RAD2DEG
        err = (yaw_meas - self._true_yaw_deg + 180.0) % 360.0 - 180.0
        self._yaw_err += EXTPOSE_YAW_GAIN * ((err - self._yaw_err + 180.0) % 360.0 - 180.0)
        self._locsrv = (x, y, z, qx / n, qy / n, qz / n, qw / n)

    def emergency_stop(self, now: float) -> None:
        """Supervisor emergency stop: motors off, Locked until reboot."""
        self._estop = True

    def emergency_stop_watchdog(self, now: float) -> None:
        """Keep-alive: once sent, it must come again within 1 s or the drone emergency-stops."""
        self.supervisor.estop_watchdog_last = now

    def arm(self, now: float, armed: bool) -> tuple[bool, bool]:
        """Arming request; returns (success, is_armed).  Arming works only in PreFlChecksPassed."""
        return self.supervisor.arm(armed)

    def crash_recovery(self, now: float) -> bool:
        """Clears Crashed when the drone is not tumbled (crtp.md §7); True when recovered."""
        return self.supervisor.crash_recovery()

    # high-level commander ------------------------------------------------------
    def _hl_accept(self, now: float, *values: float) -> int:
        if not _finite(now, *values):
            raise FirmwareError(f"high-level command with a non-finite value: {values}")
        if self._state not in _CAN_FLY or self._priority > PRIO_HIGHLEVEL:
            return ERRNO_EBUSY
        return ERRNO_OK

    def _hl_start(self, now: float, goal: tuple[float, float, float, float], duration_s: float,
                  state: PlannerState) -> None:
        # from the last planner setpoint, or from the state estimate when the planner is idle
        if self.planner.idle:
            x, y, z = self.estimator.p
            start = (x, y, z, math.radians(self._att_deg[2]))
        else:
            start = self.planner.last
        self.planner.start(now, start, goal, duration_s, state)
        self._priority = PRIO_HIGHLEVEL
        self._sp_time = now

    def hl_takeoff(self, now: float, height_m: float, duration_s: float, yaw_rad: float | None = None) -> int:
        """TAKEOFF_2: climb to absolute `height_m` in `duration_s` (yaw None = keep current)."""
        err = self._hl_accept(now, height_m, duration_s)
        if err:
            return err
        x, y, _ = self.estimator.p
        yaw = math.radians(self._att_deg[2]) if yaw_rad is None else float(yaw_rad)
        self._hl_start(now, (x, y, float(height_m), yaw), float(duration_s), PlannerState.FLYING)
        return ERRNO_OK

    def hl_land(self, now: float, height_m: float, duration_s: float, yaw_rad: float | None = None) -> int:
        """LAND_2: descend to absolute `height_m` in `duration_s`, then go idle (motors off)."""
        err = self._hl_accept(now, height_m, duration_s)
        if err:
            return err
        start = self.planner.last if not self.planner.idle else (*self.estimator.p, math.radians(self._att_deg[2]))
        yaw = start[3] if yaw_rad is None else float(yaw_rad)
        self._hl_start(now, (start[0], start[1], float(height_m), yaw), float(duration_s), PlannerState.LANDING)
        return ERRNO_OK

    def hl_go_to(self, now: float, x: float, y: float, z: float, yaw_rad: float, duration_s: float,
                 relative: bool = False) -> int:
        """GO_TO_2: to (x, y, z) m, yaw rad, in duration_s; relative to the current setpoint if asked."""
        err = self._hl_accept(now, x, y, z, yaw_rad, duration_s)
        if err:
            return err
        if self.planner.idle:
            return ERRNO_EBUSY  # the planner must be flying (after a takeoff)
        base = self.planner.last if relative else (0.0, 0.0, 0.0, 0.0)
        goal = (base[0] + x, base[1] + y, base[2] + z, base[3] + yaw_rad)
        self._hl_start(now, goal, float(duration_s), PlannerState.FLYING)
        return ERRNO_OK

    def hl_stop(self, now: float) -> int:
        """STOP: planner idle, null setpoint, motors off."""
        if self._priority <= PRIO_HIGHLEVEL:
            self.planner.stop()
            self._priority = PRIO_HIGHLEVEL
            self._sp_time = now
        return ERRNO_OK

    # ------------------------------------------------------------------ estimator
    def _reset_estimate(self) -> None:
        """kalman.resetEstimation / out of bounds: origin, initial covariance, yaw error cleared."""
        self.estimator.reset()
        self._yaw_err = 0.0

    # ------------------------------------------------------------------ the loop
    def update(self, now: float, truth: RigidState) -> tuple[int, int, int, int]:
        """One physics-rate tick: sensors from `truth`, estimator, supervisor, controllers.
        Returns the motor commands M1..M4 (0..65535)."""
        return self.update_raw(now, truth.position, truth.orientation, truth.velocity, truth.angular_velocity)

    def update_raw(self, now: float, pos: tuple[float, float, float], orn: tuple[float, float, float, float],
                   vel: tuple[float, float, float], avel: tuple[float, float, float]) -> tuple[int, int, int, int]:
        """`update` with plain tuples (the rig's hot path: no RigidState built per step).

        Runs every 1 kHz stabilizer tick up to `now` (ticks counted from the first call) with this
        call's sensors: the 100 Hz system work (estimator prediction, supervisor, battery, commander)
        on every 10th tick, the controller and power distribution on every tick.

        This is the FUSED path: `_sense_attitude`, the gyro low-pass (`Lpf2p3.apply`), the 500 Hz
        attitude tick of `ControllerPid.update` (desired yaw, attitude and rate PIDs, int16
        saturation) and the legacy mixer are written out in one function, because the simulator runs
        it 500 times per simulated second and Python's calls and look-ups were a large part of its
        cost; the position loop (`PositionController.update`), the mode check
        (`ControllerPid.read_modes`), the yaw-rate step (`integrate_yaw_rate`) and the 100 Hz system
        work stay calls into their modules.  It is taken for the emulator's own controller with the
        firmware's default PID structure (no D filter or output limit on the attitude PIDs) and any
        setpoint but a quaternion one; anything else goes through `ControllerPid.update`, which is
        what tests/test_firmware_vectors.py holds against the firmware's C code.
        `update_reference` is the same loop with every tick through the modules
        (FirmwareEmulator(fused=False)); tests/test_firmware_fused.py holds the two bit-identical
        over scripted flights with every setpoint type."""
        if not self._fused:
            return self.update_reference(now, pos, orn, vel, avel)
        self._now = now
        origin = self._tick_origin_s
        if origin is None:
            origin = self._tick_origin_s = now
        last_tick = int((now - origin) * MAIN_LOOP_RATE_HZ + 1e-6)
        tick = self._fw_tick
        if tick >= last_tick:
            return self._motors
        # --- _sense_attitude, written out (same arithmetic, each quaternion product computed once)
        qx, qy, qz, qw = orn
        xx = qx * qx; yy = qy * qy; zz = qz * qz; xy = qx * qy; zw = qz * qw  # noqa: E702
        xz = qx * qz; yw = qy * qw; yz = qy * qz; xw = qx * qw  # noqa: E702
        r00 = 1.0 - 2.0 * (yy + zz); r01 = 2.0 * (xy - zw); r02 = 2.0 * (xz + yw)
        r10 = 2.0 * (xy + zw); r11 = 1.0 - 2.0 * (xx + zz); r12 = 2.0 * (yz - xw)
        r20 = 2.0 * (xz - yw); r21 = 2.0 * (yz + xw); r22 = 1.0 - 2.0 * (xx + yy)
        k = _RAD2DEG
        sinp = -r20
        pitch = (1.5707963267948966 if sinp > 0 else -1.5707963267948966) if abs(sinp) >= 1.0 else _asin(sinp)
        yaw_true = _atan2(r10, r00) * k
        self._true_yaw_deg = yaw_true
        roll = _atan2(r21, r22) * k + self._att_err_roll
        pitch_rh = pitch * k + self._att_err_pitch
        yaw = (yaw_true + self._yaw_err + 180.0) % 360.0 - 180.0
        self._att_deg = (roll, pitch_rh, yaw)
        wx, wy, wz = avel
        gx_raw = (r00 * wx + r10 * wy + r20 * wz) * k
        gy_raw = (r01 * wx + r11 * wy + r21 * wz) * k
        gz_raw = (r02 * wx + r12 * wy + r22 * wz) * k + self._gyro_bias_z_dps
        gyro_raw = self._gyro_dps = (gx_raw, gy_raw, gz_raw)
        pitch = -pitch_rh  # state_t carries the legacy pitch sign
        controller, control, setpoint, state = self.controller, self._control, self._setpoint, self._state_est
        state.attitude_deg = (roll, pitch, yaw)
        gyro_lpf = self._gyro_lpf
        b0, b1, b2, a1, a2 = gyro_lpf.coefficients
        dl = gyro_lpf.delay
        att_des = controller.attitude_desired_deg
        fused_setpoint = self._fused_setpoint
        gyro = self._gyro_filtered_dps
        filtered_to = tick  # the gyro low-pass has run through this tick
        while tick < last_tick:
            tick += 1
            # An odd tick changes nothing here: it runs neither loop, the setpoint (so its modes) only
            # changes on a 100 Hz tick, and its thrust-0 reset is repeated by the next even tick.
            if tick & 1:
                continue
            position_tick = tick % POSITION_DIVIDER == 0
            if position_tick:
                self._system_tick(now, pos, orn, vel)
                setpoint = self._setpoint
                state.position = tuple(self.estimator.p)  # type: ignore[assignment]
                state.velocity = tuple(self.estimator.v)  # type: ignore[assignment]
                if self._fusable and setpoint.mode_quat != _A:
                    controller.read_modes(setpoint, state)  # step (1) of ControllerPid.update
                    fused_setpoint = setpoint
            if setpoint is not fused_setpoint:
                # the reference path: a setpoint the fused path does not take
                gyro = gyro_lpf.apply(gyro_raw, tick - filtered_to)
                filtered_to = tick
                controller.update(control, setpoint, gyro, state, tick)
                # the controller has now read this setpoint's modes: later ticks on it may be fused
                if self._fusable and setpoint.mode_quat != _A:
                    fused_setpoint = setpoint
                continue
            # --- the fused 500 Hz tick.  Gyro low-pass (Lpf2p3.apply): the held sample for the
            # ticks since the last filtered one, then the output step
            held = tick - filtered_to
            filtered_to = tick
            while held > 1:
                held -= 1
                e = gx_raw - dl[0] * a1 - dl[1] * a2
                dl[1] = dl[0]; dl[0] = e  # noqa: E702
                e = gy_raw - dl[2] * a1 - dl[3] * a2
                dl[3] = dl[2]; dl[2] = e  # noqa: E702
                e = gz_raw - dl[4] * a1 - dl[5] * a2
                dl[5] = dl[4]; dl[4] = e  # noqa: E702
            e = gx_raw - dl[0] * a1 - dl[1] * a2
            gx = e * b0 + dl[0] * b1 + dl[1] * b2
            dl[1] = dl[0]; dl[0] = e  # noqa: E702
            e = gy_raw - dl[2] * a1 - dl[3] * a2
            gyro_y = e * b0 + dl[2] * b1 + dl[3] * b2
            gy = -gyro_y  # the rate loop runs pitch on -gyro.y
            dl[3] = dl[2]; dl[2] = e  # noqa: E702
            e = gz_raw - dl[4] * a1 - dl[5] * a2
            gz = e * b0 + dl[4] * b1 + dl[5] * b2
            dl[5] = dl[4]; dl[4] = e  # noqa: E702
            gyro = (gx, gyro_y, gz)
            # ControllerPid.update on an attitude tick: the desired yaw
            mode_yaw = setpoint.mode_yaw
            if mode_yaw == _A:
                att_des[2] = setpoint.attitude_deg[2]
            elif mode_yaw == _V:
                integrate_yaw_rate(att_des, setpoint.attitude_rate_dps[2], yaw,
                                   controller.attitude.yaw_max_delta_deg)
            yd = att_des[2]
            if not -180.0 <= yd <= 180.0:
                att_des[2] = cap_angle(yd)
            if position_tick:
                controller.actuator_thrust, att_des[0], att_des[1] = controller.position.update(setpoint, state)
            if setpoint.mode_z == _D:
                controller.actuator_thrust = setpoint.thrust
            if setpoint.mode_x == _D or setpoint.mode_y == _D:
                att_des[0] = setpoint.attitude_deg[0]
                att_des[1] = setpoint.attitude_deg[1]
            rd, pd, yd = att_des
            ac = controller.attitude
            # attitude PIDs (pid.c without D filter or output limit; yaw wrapped to ±180°)
            pid = ac.pid_roll
            dt = pid.dt
            e = rd - roll
            i = pid.integ + e * dt
            lim = pid.i_limit
            if lim != 0.0:
                i = lim if i > lim else (-lim if i < -lim else i)
            pid.integ = i
            r_rate = pid.kp * e + pid.kd * ((pid.prev_measured - roll) / dt) + pid.ki * i + pid.kff * rd
            pid.desired, pid.prev_measured = rd, roll
            pid = ac.pid_pitch
            dt = pid.dt
            e = pd - pitch
            i = pid.integ + e * dt
            lim = pid.i_limit
            if lim != 0.0:
                i = lim if i > lim else (-lim if i < -lim else i)
            pid.integ = i
            p_rate = pid.kp * e + pid.kd * ((pid.prev_measured - pitch) / dt) + pid.ki * i + pid.kff * pd
            pid.desired, pid.prev_measured = pd, pitch
            pid = ac.pid_yaw
            dt = pid.dt
            e = yd - yaw
            e = e - 360.0 if e > 180.0 else (e + 360.0 if e < -180.0 else e)
            dm = pid.prev_measured - yaw
            dm = dm - 360.0 if dm > 180.0 else (dm + 360.0 if dm < -180.0 else dm)
            i = pid.integ + e * dt
            lim = pid.i_limit
            if lim != 0.0:
                i = lim if i > lim else (-lim if i < -lim else i)
            pid.integ = i
            y_rate = pid.kp * e + pid.kd * (dm / dt) + pid.ki * i + pid.kff * yd
            pid.desired, pid.prev_measured = yd, yaw
            if setpoint.mode_roll == _V:
                r_rate = setpoint.attitude_rate_dps[0]
            if setpoint.mode_pitch == _V:
                p_rate = setpoint.attitude_rate_dps[1]
            rate = controller.rate_desired_dps
            rate[0], rate[1], rate[2] = r_rate, p_rate, y_rate
            # rate PIDs on the filtered gyro
            pid = ac.pid_roll_rate
            dt = pid.dt
            e = r_rate - gx
            i = pid.integ + e * dt
            lim = pid.i_limit
            if lim != 0.0:
                i = lim if i > lim else (-lim if i < -lim else i)
            pid.integ = i
            r_out = pid.kp * e + pid.kd * ((pid.prev_measured - gx) / dt) + pid.ki * i + pid.kff * r_rate
            pid.desired, pid.prev_measured = r_rate, gx
            pid = ac.pid_pitch_rate
            dt = pid.dt
            e = p_rate - gy
            i = pid.integ + e * dt
            lim = pid.i_limit
            if lim != 0.0:
                i = lim if i > lim else (-lim if i < -lim else i)
            pid.integ = i
            p_out = pid.kp * e + pid.kd * ((pid.prev_measured - gy) / dt) + pid.ki * i + pid.kff * p_rate
            pid.desired, pid.prev_measured = p_rate, gy
            pid = ac.pid_yaw_rate
            dt = pid.dt
            e = y_rate - gz
            i = pid.integ + e * dt
            lim = pid.i_limit
            if lim != 0.0:
                i = lim if i > lim else (-lim if i < -lim else i)
            pid.integ = i
            y_out = pid.kp * e + pid.kd * ((pid.prev_measured - gz) / dt) + pid.ki * i + pid.kff * y_rate
            pid.desired, pid.prev_measured = y_rate, gz
            # saturateSignedInt16; yaw output negated
            # (compared with the float bound: a float-float comparison is the interpreter's fast one)
            control.roll = INT16_MAX if r_out > _INT16_MAX_F else (-INT16_MAX if r_out < -_INT16_MAX_F else int(r_out))
            control.pitch = INT16_MAX if p_out > _INT16_MAX_F else (-INT16_MAX if p_out < -_INT16_MAX_F else int(p_out))
            control.yaw = -(INT16_MAX if y_out > _INT16_MAX_F else (-INT16_MAX if y_out < -_INT16_MAX_F else int(y_out)))
            thrust = control.thrust = controller.actuator_thrust
            if thrust == 0.0:
                control.roll = control.pitch = control.yaw = 0
                controller.reinitialize(state)
                att_des[2] = yaw
        self._fused_setpoint = fused_setpoint
        if filtered_to < tick:
            gyro = gyro_lpf.apply(gyro_raw, tick - filtered_to)
        self._gyro_filtered_dps = gyro
        # only the last tick's motors reach the world before its next step
        sup = self.supervisor
        if sup.state in _MOTORS_ALLOWED and not sup.estop:
            if self._c_motors:
                self._motors = controller.motors  # type: ignore[attr-defined]
            else:
                # mix_legacy, written out; cap_motors only when a motor leaves 0..65535
                t = control.thrust
                r = int(control.roll / 2.0)
                p = int(control.pitch / 2.0)
                y = control.yaw
                m1, m2, m3, m4 = int(t - r + p + y), int(t - r - p - y), int(t + r - p + y), int(t + r + p - y)
                if (0 <= m1 <= UINT16_MAX and 0 <= m2 <= UINT16_MAX and 0 <= m3 <= UINT16_MAX
                        and 0 <= m4 <= UINT16_MAX):
                    self._motors = (m1, m2, m3, m4)
                else:
                    self._motors = cap_motors((m1, m2, m3, m4))
        else:
            self._motors = (0, 0, 0, 0)
        self._fw_tick = tick
        return self._motors

    def update_reference(self, now: float, pos: tuple[float, float, float],
                         orn: tuple[float, float, float, float], vel: tuple[float, float, float],
                         avel: tuple[float, float, float]) -> tuple[int, int, int, int]:
        """`update_raw` with every tick through the modules (`_sense_attitude`, `Lpf2p3`,
        `ControllerPid.update`, the mixer): the readable reference the fused path is tested equal to
        (FirmwareEmulator(fused=False) runs only this)."""
        self._now = now
        origin = self._tick_origin_s
        if origin is None:
            origin = self._tick_origin_s = now
        last_tick = int((now - origin) * MAIN_LOOP_RATE_HZ + 1e-6)
        tick = self._fw_tick
        if tick >= last_tick:
            return self._motors
        self._sense_attitude(orn, avel)
        controller, control, setpoint, state = self.controller, self._control, self._setpoint, self._state_est
        gyro_lpf = self._gyro_lpf
        gyro_raw = self._gyro_dps
        roll, pitch_rh, yaw = self._att_deg
        state.attitude_deg = (roll, -pitch_rh, yaw)  # state_t carries the legacy pitch sign
        gyro = self._gyro_filtered_dps
        filtered_to = tick  # the gyro low-pass has run through this tick
        while tick < last_tick:
            tick += 1
            # An odd tick changes nothing here: it runs neither loop, the setpoint (so its modes) only
            # changes on a 100 Hz tick, and its thrust-0 reset is repeated by the next even tick.
            if tick & 1:
                continue
            if tick % POSITION_DIVIDER == 0:
                self._system_tick(now, pos, orn, vel)
                setpoint = self._setpoint
                state.position = tuple(self.estimator.p)  # type: ignore[assignment]
                state.velocity = tuple(self.estimator.v)  # type: ignore[assignment]
            gyro = gyro_lpf.apply(gyro_raw, tick - filtered_to)  # one 1 kHz filter step per tick
            filtered_to = tick
            controller.update(control, setpoint, gyro, state, tick)
        if filtered_to < tick:
            gyro = gyro_lpf.apply(gyro_raw, tick - filtered_to)
        self._gyro_filtered_dps = gyro
        # only the last tick's motors reach the world before its next step
        if self._state in _MOTORS_ALLOWED and not self._estop:
            if self._c_motors:
                self._motors = controller.motors  # type: ignore[attr-defined]
            else:
                # mix_legacy, written out (hot path); cap_motors only when a motor leaves 0..65535
                t = control.thrust
                r = int(control.roll / 2.0)
                p = int(control.pitch / 2.0)
                y = control.yaw
                m = (int(t - r + p + y), int(t - r - p - y), int(t + r - p + y), int(t + r + p - y))
                in_range = 0 <= min(m) and max(m) <= UINT16_MAX
                self._motors = m if in_range else cap_motors(m)  # type: ignore[assignment]
        else:
            self._motors = (0, 0, 0, 0)
        self._fw_tick = tick
        return self._motors

    def _sense_attitude(self, orn: tuple[float, float, float, float], avel: tuple[float, float, float]) -> None:
        """Estimated attitude (deg: truth + the estimator's errors) and the gyro (deg/s, body) from the truth."""
        qx, qy, qz, qw = orn
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz); r01 = 2.0 * (qx * qy - qz * qw); r02 = 2.0 * (qx * qz + qy * qw)
        r10 = 2.0 * (qx * qy + qz * qw); r11 = 1.0 - 2.0 * (qx * qx + qz * qz); r12 = 2.0 * (qy * qz - qx * qw)
        r20 = 2.0 * (qx * qz - qy * qw); r21 = 2.0 * (qy * qz + qx * qw); r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        k = _RAD2DEG
        sinp = -r20
        pitch = (1.5707963267948966 if sinp > 0 else -1.5707963267948966) if abs(sinp) >= 1.0 else _asin(sinp)
        yaw_true = _atan2(r10, r00) * k
        self._true_yaw_deg = yaw_true
        self._att_deg = (_atan2(r21, r22) * k + self._att_err_roll, pitch * k + self._att_err_pitch,
                         (yaw_true + self._yaw_err + 180.0) % 360.0 - 180.0)
        wx, wy, wz = avel
        self._gyro_dps = ((r00 * wx + r10 * wy + r20 * wz) * k, (r01 * wx + r11 * wy + r21 * wz) * k,
                          (r02 * wx + r12 * wy + r22 * wz) * k + self._gyro_bias_z_dps)

    def _system_tick(self, now: float, pos: tuple[float, float, float], orn: tuple[float, float, float, float],
                     vel: tuple[float, float, float]) -> None:
        """The 100 Hz work: IMU and estimator, supervisor (25 Hz), battery (10 Hz), and which
        setpoint the controller flies (commander, planner, supervisor override)."""
        dt = 1.0 / POSITION_RATE_HZ
        prm = self._params
        # --- IMU over the time since the last tick (mean acceleration from the truth) and estimator
        pv = self._prev_truth_vel
        self._prev_truth_vel = vel
        elapsed = now - self._last_pos_now
        self._last_pos_now = now
        if not 0.5 * dt < elapsed < 3.0 * dt:
            elapsed = dt
        if pv is None:
            ax = ay = az = 0.0
        else:
            ax = (vel[0] - pv[0]) / elapsed
            ay = (vel[1] - pv[1]) / elapsed
            az = (vel[2] - pv[2]) / elapsed
        if prm["kalman.resetEstimation"]:
            self._reset_estimate()
            prm["kalman.resetEstimation"] = 0
        i = self._normal_i
        if i + 3 > len(self._normals):
            self._normals = self._np_rng.normal(0.0, ACC_NOISE_MPS2, 3 * 1024).tolist()
            i = 0
        self._normal_i = i + 3
        n = self._normals
        b = self._acc_bias
        if self.estimator.predict(ax + b[0] + n[i], ay + b[1] + n[i + 1], az + b[2] + n[i + 2], elapsed):
            self._yaw_err = 0.0  # out of bounds: the estimator reset itself
        self._yaw_err += self._gyro_bias_z_dps * elapsed

        # --- supervisor at 25 Hz (as the firmware's), battery at 10 Hz
        self._tick += 1
        if self._tick % SUPERVISOR_DIVIDER == 0:
            qx, qy, qz, qw = orn
            spec_z = az + GRAVITY_MPS2  # specific force (world frame) on the accelerometer
            self.supervisor.acc_body_z_g = (ax * 2.0 * (qx * qz + qy * qw) + ay * 2.0 * (qy * qz - qx * qw)
                                  + spec_z * (1.0 - 2.0 * (qx * qx + qy * qy))) / GRAVITY_MPS2
            ff = FREE_FALL_ACC_G * GRAVITY_MPS2
            self._supervise(now, abs(ax) < ff and abs(ay) < ff and abs(spec_z) < ff)
        if self._tick % BATTERY_DIVIDER == 0:
            self.power.update(self._motors, dt * BATTERY_DIVIDER, now)
        self._setpoint = self._select_setpoint(now)

    def _select_setpoint(self, now: float) -> Setpoint:
        """commanderGetSetpoint + the high-level commander + supervisorOverrideSetpoint: the setpoint
        the controller flies.  The null setpoint (all modes off, thrust 0) stops the motors."""
        est_p = self.estimator.p
        yaw_est = self._att_deg[2]
        sp: Setpoint | None = None
        if self._state in _MOTORS_ALLOWED and not self._estop:
            if self._priority == PRIO_HIGHLEVEL:
                hl = self.planner.setpoint(now)
                self._sp_time = now  # the HL commander refreshes the timestamp while it owns
                if hl is not None:
                    sp = Setpoint()
                    sp.mode_x = sp.mode_y = sp.mode_z = sp.mode_yaw = _A
                    sp.position = (hl[0], hl[1], hl[2])
                    sp.attitude_deg = (0.0, 0.0, math.degrees(hl[3]))
            elif self._priority == PRIO_CRTP and now - self._sp_time <= COMMANDER_WDT_SHUTDOWN_S:
                sp = self._sp_lowlevel
                if self._state == WARNING_LEVEL_OUT:
                    sp = sp.copy()  # level out: x/y off, roll/pitch 0, yaw rate 0, z kept
                    sp.mode_x = sp.mode_y = _D
                    sp.mode_roll = sp.mode_pitch = _A
                    sp.mode_yaw = _V
                    sp.attitude_deg = (0.0, 0.0, sp.attitude_deg[2])
                    sp.attitude_rate_dps = (0.0, 0.0, 0.0)
        if sp is None or (sp.mode_z == _D and sp.thrust == 0.0):
            self._target = (est_p[0], est_p[1], est_p[2], yaw_est)
            return sp if sp is not None else _NULL_SETPOINT
        if sp.mode_x == _A:
            self._target = (*sp.position, sp.attitude_deg[2])
        elif sp.mode_z == _A:
            self._target = (est_p[0], est_p[1], sp.position[2], yaw_est)
        else:
            self._target = (est_p[0], est_p[1], est_p[2], yaw_est)
        return sp

    # ------------------------------------------------------------------ supervisor, battery
    def _supervise(self, now: float, free_fall: bool) -> None:
        age = now - self._sp_time if self._priority == PRIO_CRTP else None
        if self.supervisor.update(now, free_fall, self._motors, bool(self._params["stabilizer.stop"]), age):
            self._motors = (0, 0, 0, 0)

    # supervisor state, as the rest of the facade reads and sets it
    _state = property(lambda self: self.supervisor.state,
                      lambda self, v: setattr(self.supervisor, "state", v))
    _armed = property(lambda self: self.supervisor.armed,
                      lambda self, v: setattr(self.supervisor, "armed", v))
    _estop = property(lambda self: self.supervisor.estop,
                      lambda self, v: setattr(self.supervisor, "estop", v))
    _tumbled = property(lambda self: self.supervisor.tumbled)
    _last_motor_active = property(lambda self: self.supervisor.last_motor_active,
                                  lambda self, v: setattr(self.supervisor, "last_motor_active", v))

    # ------------------------------------------------------------------ reporting
    @property
    def supervisor_state(self) -> str:
        """The supervisor state's firmware name (ReadyToFly, Flying, Locked, Crashed, ...)."""
        return SUPERVISOR_STATE_NAMES[self._state]

    @property
    def locked(self) -> bool:
        return self._state == LOCKED

    @property
    def motors_cut(self) -> bool:
        """True when every motor command is 0 (for the landing judge)."""
        return max(self._motors) == 0

    @property
    def estimate(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The estimator's position (m) and velocity (m/s)."""
        return tuple(self.estimator.p), tuple(self.estimator.v)  # type: ignore[return-value]

    def supervisor_info(self) -> int:
        """supervisor.info: the firmware's bitfield (crtp.md §7)."""
        return self.supervisor.info(not self.planner.idle)

    def log_value(self, name: str) -> float:
        """The value the firmware would log under `name` (units as the firmware's: deg, m, V)."""
        group, _, var = name.partition(".")
        if name not in self.LOG_VARIABLES:
            raise FirmwareError(f"unknown log variable {name!r}; known: {', '.join(self.LOG_VARIABLES)}")
        roll, pitch_rh, yaw = self._att_deg
        if group in ("stateEstimate", "stabilizer"):
            if var in ("x", "y", "z"):
                return self.estimator.p["xyz".index(var)]
            if var in ("vx", "vy", "vz"):
                return self.estimator.v["xyz".index(var[1])]
            if var == "roll":
                return roll
            if var == "pitch":
                return -pitch_rh  # legacy inverted sign
            if var == "yaw":
                return yaw
            return self._control.thrust  # stabilizer.thrust
        if group == "pm":
            pm = self.power
            return {"vbat": pm.vbat_v, "vbatMV": float(int(pm.vbat_v * 1000.0)), "state": float(pm.pm_state),
                    "batteryLevel": float(int(round(pm.soc * 100.0)))}[var]
        if group == "supervisor":
            return float(self.supervisor_info())
        if group == "kalman":
            return self.estimator.cov_z[0] if var == "varPZ" else self.estimator.cov_xy[0]
        if group == "motor":
            return float(self._motors[int(var[1]) - 1])
        if group == "ctrltarget":
            return self._target["xyzw".index(var[0]) if var != "yaw" else 3]
        if group == "controller":
            return self._controller_log(var)
        if group == "gyro":
            return self._gyro_filtered_dps["xyz".index(var)]
        if group == "posCtl":
            return self.velocity_setpoint_mps["XYZ".index(var[-1])]
        return self._locsrv[("x", "y", "z", "qx", "qy", "qz", "qw").index(var)]

    @property
    def velocity_setpoint_mps(self) -> tuple[float, float, float]:
        """The position loop's velocity setpoint (m/s, x/y yaw-aligned body frame); NaN where the
        controller does not expose it (the firmware's C controller through its bindings)."""
        v = getattr(self.controller, "velocity_setpoint_mps", None)
        return v if v is not None else (math.nan, math.nan, math.nan)

    def _controller_log(self, var: str) -> float:
        """controller.*: desired attitude and rates, control outputs, the position loop's thrust."""
        c, control = self.controller, self._control
        if var in ("roll", "pitch", "yaw"):
            return float(c.attitude_desired_deg[("roll", "pitch", "yaw").index(var)])
        if var.endswith("Rate"):
            return float(c.rate_desired_dps[("rollRate", "pitchRate", "yawRate").index(var)])
        if var == "actuatorThrust":
            return float(c.actuator_thrust)
        return float({"cmd_thrust": control.thrust, "cmd_roll": control.roll, "cmd_pitch": control.pitch,
                      "cmd_yaw": control.yaw}[var])

    # ------------------------------------------------------------------ start states
    def initialise_hovering(self, now: float, truth: RigidState) -> None:
        """Start flying and converged at the true pose: the eval/training start state.

        Estimator at the true position/velocity with its steady-state covariance, a position
        setpoint at that pose (yaw kept), the z-velocity integrator carrying the hover thrust.
        """
        x, y, z = (float(v) for v in truth.position)
        self.estimator.p = [x, y, z]
        self.estimator.v = [float(v) for v in truth.velocity]
        self.estimator.cov_xy = [2e-5, 1e-5, 2e-3]
        self.estimator.cov_z = [2e-5, 1e-5, 2e-3]
        _, _, yaw = euler_from_quat(truth.orientation)
        yaw_deg = math.degrees(yaw)
        self._true_yaw_deg = yaw_deg
        self._yaw_err = 0.0
        self._att_deg = (self._att_err_roll, self._att_err_pitch, yaw_deg)
        self._prev_truth_vel = tuple(float(v) for v in truth.velocity)  # type: ignore[assignment]
        self._state = FLYING
        self._armed = True
        self._thrust_locked = False
        self.command_position(now, x, y, z, yaw_deg)
        self._setpoint = self._sp_lowlevel
        self._target = (x, y, z, yaw_deg)
        roll, pitch_rh, _ = self._att_deg
        state = self._state_est
        state.position, state.velocity = (x, y, z), tuple(self.estimator.v)  # type: ignore[assignment]
        state.attitude_deg = (roll, -pitch_rh, yaw_deg)
        self.controller.initialise(state, self._setpoint, self.hover_thrust_pwm)
        self._control.thrust = self.hover_thrust_pwm
        self._last_motor_active = now
        h = int(self.hover_thrust_pwm)
        self._motors = (h, h, h, h)
        self._tick_origin_s = now
        self._fw_tick = -1
        self._fused_setpoint = None
