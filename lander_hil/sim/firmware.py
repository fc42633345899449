"""What the Crazyflie's onboard firmware does with our commands: a sans-I/O emulation.

`FirmwareEmulator.update(now, truth)` is called at the physics rate with the TRUE state; the
emulator derives from it what the drone's sensors would report and flies its OWN estimate, so a
wrong estimate (extpose stopped, estimator reset) looks wrong.  It returns the four 16-bit motor
commands.  Every gain, limit and switch is a firmware parameter of `lander_hil/firmware/params.py`,
read live, so one `firmware_params/*.yaml` configures this and a real drone alike.

Modelled after `bitcraze/crazyflie-firmware@2a18fc29` (crazyflie-facts.md §2.3, §4; crtp.md §5-8):

* Controller (controller_pid.c): position + velocity PIDs at 100 Hz in the yaw-aligned body frame
  (x/y), output limits vMax·1.1 (z: max(vMax, 0.5)·1.1) and roll/pitch limit·1.1 then ±limit,
  thrust = 1000·vz_pid + thrustBase, at least thrustMin, saturated to 16 bits; 20 Hz low-pass on
  their D terms; attitude and rate PIDs at 500 Hz with their integration limits; legacy X power
  distribution  m1 = T - r/2 + p/2 + y, m2 = T - r/2 - p/2 - y, m3 = T + r/2 - p/2 + y,
  m4 = T + r/2 + p/2 - y  (p = legacy nose-up pitch output, y = -yaw output).  Thrust 0 resets all
  PIDs, as the firmware does.  Internally angles are right-handed (pitch > 0 = nose down = +x
  acceleration); the log reports pitch with the firmware's legacy inverted sign.
* Estimator (a Kalman filter on position/velocity, kalman_core.c's structure reduced to what the
  controllers see): predicted at 100 Hz from an IMU derived from the truth with a random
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
* High-level commander: takeoff / land / go_to / stop as smooth (quintic, zero velocity and
  acceleration at both ends) trajectories; accepted only while no low-level stream owns the
  commander (crtp.md §5), EBUSY when flying is not allowed.  `commander.enHighLevel` is stored but,
  as in the current firmware, has no effect (crtp.md §3: deprecated).
* Supervisor (crtp.md §7), updated at 25 Hz as the firmware's (so a lock shows up to 40 ms after
  its cause; the motors stop at once): auto-arm (CF2.1), Flying/Landed from motor activity, tumble check
  (acc z < 0.5 g for 1 s or < -0.2 g for 0.1 s; free fall resets) → Crashed, motors off;
  emergency stop (packet, watchdog after first keep-alive 1 s, `stabilizer.stop` ≠ 0) → Locked
  until reboot (a new FirmwareEmulator); `supervisor.info` bitfield.
* Battery: a 250 mAh LiPo; open-circuit voltage from state of charge, sag through 0.12 Ω
  internal resistance under a current that grows with the motor commands (≈ 2.1 A at hover,
  ≈ 7 min of hover from full), updated at 10 Hz; pm.state 3 (low power) after 5 s below 3.2 V.
  Thrust does not depend on the battery voltage (the CF2.1 builds compensate it).

Rates are gated on `now` (s), so any physics rate ≥ 500 Hz keeps the firmware's loop rates; a slower
physics rate (≥ 240 Hz) runs the attitude loop once per physics step with that step as its dt.
"""

from __future__ import annotations

import math
import random
from typing import Mapping

import numpy as np

from lander_hil.core.types import Quat, Vec3, euler_from_quat
from lander_hil.firmware import params as fwparams
from lander_hil.firmware.watchdogs import COMMANDER_WDT_SHUTDOWN_S, COMMANDER_WDT_STABILIZE_S, ESTOP_WATCHDOG_S
from lander_hil.sim.crazyflie_model import GRAVITY_MPS2, load_model
from lander_hil.sim.world import RigidState

POSITION_RATE_HZ = 100.0
ATTITUDE_RATE_HZ = 500.0
UINT16_MAX = 65535
INT16_MAX = 32767
VEL_MAX_OVERHEAD = 1.10
RP_LIMIT_OVERHEAD = 1.10
THRUST_SCALE = 1000.0
PID_POS_VEL_LPF_HZ = 20.0
DEFAULT_PID_INTEGRATION_LIMIT = 5000.0
#: Attitude (deg) and rate (deg/s) PID integration limits, crazyflie-facts §4.2.
ATT_ILIMIT = {"roll": 20.0, "pitch": 20.0, "yaw": 360.0}
RATE_ILIMIT = {"roll": 33.3, "pitch": 33.3, "yaw": 166.7}

TUMBLE_TILT_ACC_Z_G = 0.5
TUMBLE_TILT_S = 1.0
TUMBLE_UPSIDE_DOWN_ACC_Z_G = -0.2
TUMBLE_UPSIDE_DOWN_S = 0.1
FREE_FALL_ACC_G = 0.1
IS_FLYING_HOLD_S = 2.0
LANDED_RESET_S = 3.0

PRIO_DISABLE, PRIO_HIGHLEVEL, PRIO_CRTP = 0, 1, 2
#: Position ticks (100 Hz) per supervisor update (25 Hz, as the firmware's) and per battery update.
SUPERVISOR_DIVIDER = 4
BATTERY_DIVIDER = 10

# estimator noise model
ACC_BIAS_SIGMA_MPS2 = 0.05  # 5 mg residual after the firmware's level calibration
ACC_NOISE_MPS2 = 0.1  # std of the 10 ms mean acceleration (vibration dominates the sensor noise)
GYRO_BIAS_SIGMA_DPS = 0.2
ATT_ERROR_SIGMA_DEG = 0.1  # IMU mounting misalignment
PROC_NOISE_ACC_XY = 0.5
PROC_NOISE_ACC_Z = 1.0
INITIAL_POS_STD_XY_M = 100.0
INITIAL_POS_STD_Z_M = 1.0
INITIAL_VEL_STD_MPS = 0.01
KALMAN_MAX_POS_M = 100.0
KALMAN_MAX_VEL_MPS = 10.0
EXTPOSE_YAW_GAIN = 0.1

# battery
BATTERY_CAPACITY_AH = 0.250
BATTERY_R_OHM = 0.12
BATTERY_IDLE_A = 0.08
BATTERY_MOTOR_FULL_A = 4.4  # all four motors at 65535 together: I = idle + full * mean(duty^1.5)
BATTERY_START_SOC = 0.93
BATTERY_LOW_V = 3.2
BATTERY_LOW_S = 5.0
#: (state of charge, open-circuit volts) of a 1S LiPo, linearly interpolated.
LIPO_OCV = ((0.0, 3.0), (0.05, 3.45), (0.15, 3.62), (0.3, 3.72), (0.5, 3.82), (0.7, 3.93),
            (0.85, 4.04), (0.93, 4.12), (1.0, 4.2))


_RAD2DEG = 180.0 / math.pi
_POSITION_PERIOD_S = 1.0 / POSITION_RATE_HZ
_ATTITUDE_PERIOD_S = 1.0 / ATTITUDE_RATE_HZ
_PROC_NOISE_ACC_XY_SQ = PROC_NOISE_ACC_XY * PROC_NOISE_ACC_XY
_PROC_NOISE_ACC_Z_SQ = PROC_NOISE_ACC_Z * PROC_NOISE_ACC_Z
_atan2, _asin = math.atan2, math.asin


class FirmwareError(ValueError):
    """A command the emulated firmware cannot take (non-finite values, unknown log variable)."""


# supervisor states (crtp.md §7)
NOT_INITIALIZED, PREFL_NOT_PASSED, PREFL_PASSED, ARMING, READY_TO_FLY, FLYING, WARNING_LEVEL_OUT, \
    LANDED, RESET, EXCEPT_FREE_FALL, LOCKED, CRASHED = range(12)
SUPERVISOR_STATE_NAMES = ("NotInitialized", "PreFlChecksNotPassed", "PreFlChecksPassed", "Arming",
                          "ReadyToFly", "Flying", "WarningLevelOut", "Landed", "Reset",
                          "ExceptFreeFall", "Locked", "Crashed")
_MOTORS_ALLOWED = frozenset((ARMING, READY_TO_FLY, FLYING, WARNING_LEVEL_OUT, LANDED))
_CAN_FLY = frozenset((READY_TO_FLY, FLYING, WARNING_LEVEL_OUT, LANDED))

ERRNO_OK, ERRNO_EBUSY, ERRNO_EINVAL = 0, 16, 22


class _Pid:
    """The firmware's pid.c: P on error, I with an integration limit, D on error (optionally
    low-passed by a 2-pole Butterworth, lpf2p), feed-forward on the desired value, output limit."""

    __slots__ = ("kp", "ki", "kd", "kff", "dt", "integ", "i_limit", "out_limit", "prev_error",
                 "_b0", "_b1", "_b2", "_a1", "_a2", "_d1", "_d2", "filtered")

    def __init__(self, kp: float, ki: float, kd: float, kff: float, dt: float, i_limit: float,
                 lpf_hz: float = 0.0) -> None:
        self.kp, self.ki, self.kd, self.kff, self.dt = kp, ki, kd, kff, dt
        self.i_limit = i_limit
        self.out_limit = 0.0
        self.integ = 0.0
        self.prev_error = 0.0
        self.filtered = lpf_hz > 0.0
        self._d1 = self._d2 = 0.0
        if self.filtered:
            fr = (1.0 / dt) / lpf_hz
            ohm = math.tan(math.pi / fr)
            c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
            self._b0 = ohm * ohm / c
            self._b1 = 2.0 * self._b0
            self._b2 = self._b0
            self._a1 = 2.0 * (ohm * ohm - 1.0) / c
            self._a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        else:
            self._b0 = self._b1 = self._b2 = self._a1 = self._a2 = 0.0

    def reset(self) -> None:
        self.integ = 0.0
        self.prev_error = 0.0
        self._d1 = self._d2 = 0.0

    def update(self, error: float, desired: float = 0.0) -> float:
        dt = self.dt
        out = self.kp * error
        if self.kd != 0.0:
            deriv = (error - self.prev_error) / dt
            if self.filtered:
                d0 = deriv - self._d1 * self._a1 - self._d2 * self._a2
                deriv = d0 * self._b0 + self._d1 * self._b1 + self._d2 * self._b2
                self._d2 = self._d1
                self._d1 = d0
            out += self.kd * deriv
        integ = self.integ + error * dt
        lim = self.i_limit
        if integ > lim:
            integ = lim
        elif integ < -lim:
            integ = -lim
        self.integ = integ
        out += self.ki * integ + self.kff * desired
        ol = self.out_limit
        if ol != 0.0:
            if out > ol:
                out = ol
            elif out < -ol:
                out = -ol
        self.prev_error = error
        return out


def _quintic(s: float) -> float:
    """Smooth 0..1 profile with zero velocity and acceleration at both ends."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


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
    }

    def __init__(self, params: Mapping[str, float] | None = None, seed: int = 0, *,
                 battery_capacity_ah: float = BATTERY_CAPACITY_AH) -> None:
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
        dtp = 1.0 / POSITION_RATE_HZ
        dta = 1.0 / ATTITUDE_RATE_HZ
        self._pid_x = _Pid(0, 0, 0, 0, dtp, DEFAULT_PID_INTEGRATION_LIMIT, PID_POS_VEL_LPF_HZ)
        self._pid_y = _Pid(0, 0, 0, 0, dtp, DEFAULT_PID_INTEGRATION_LIMIT, PID_POS_VEL_LPF_HZ)
        self._pid_z = _Pid(0, 0, 0, 0, dtp, DEFAULT_PID_INTEGRATION_LIMIT, PID_POS_VEL_LPF_HZ)
        self._pid_vx = _Pid(0, 0, 0, 0, dtp, DEFAULT_PID_INTEGRATION_LIMIT, PID_POS_VEL_LPF_HZ)
        self._pid_vy = _Pid(0, 0, 0, 0, dtp, DEFAULT_PID_INTEGRATION_LIMIT, PID_POS_VEL_LPF_HZ)
        self._pid_vz = _Pid(0, 0, 0, 0, dtp, DEFAULT_PID_INTEGRATION_LIMIT, PID_POS_VEL_LPF_HZ)
        self._pid_roll = _Pid(0, 0, 0, 0, dta, ATT_ILIMIT["roll"])
        self._pid_pitch = _Pid(0, 0, 0, 0, dta, ATT_ILIMIT["pitch"])
        self._pid_yaw = _Pid(0, 0, 0, 0, dta, ATT_ILIMIT["yaw"])
        self._pid_roll_rate = _Pid(0, 0, 0, 0, dta, RATE_ILIMIT["roll"])
        self._pid_pitch_rate = _Pid(0, 0, 0, 0, dta, RATE_ILIMIT["pitch"])
        self._pid_yaw_rate = _Pid(0, 0, 0, 0, dta, RATE_ILIMIT["yaw"])
        self._gain_targets: dict[str, tuple[_Pid, str]] = {}
        for group, fmt, axes, ff in (
                ("posCtlPid", "{a}K{g}", {"x": self._pid_x, "y": self._pid_y, "z": self._pid_z}, "Kff"),
                ("velCtlPid", "v{a}K{g}", {"x": self._pid_vx, "y": self._pid_vy, "z": self._pid_vz}, "KFF"),
                ("pid_attitude", "{a}_k{g}", {"roll": self._pid_roll, "pitch": self._pid_pitch,
                                               "yaw": self._pid_yaw}, "kff"),
                ("pid_rate", "{a}_k{g}", {"roll": self._pid_roll_rate, "pitch": self._pid_pitch_rate,
                                           "yaw": self._pid_yaw_rate}, "kff")):
            for axis, pid in axes.items():
                for g in ("p", "i", "d"):
                    self._gain_targets[f"{group}.{fmt.format(a=axis, g=g)}"] = (pid, "k" + g)
                prefix = fmt.split("K")[0].split("_k")[0].format(a=axis)
                self._gain_targets[f"{group}.{prefix}{'_' if '_' in fmt else ''}{ff}"] = (pid, "kff")
        missing = set(self._gain_targets) - set(fwparams.PARAMS)
        assert not missing, f"gain names not in the param table: {missing}"
        for name, (pid, attr) in self._gain_targets.items():
            setattr(pid, attr, float(self._params[name]))

        # sensors / estimator error model (drawn once per seed)
        g = rng.gauss
        self._acc_bias = (g(0.0, ACC_BIAS_SIGMA_MPS2), g(0.0, ACC_BIAS_SIGMA_MPS2), g(0.0, ACC_BIAS_SIGMA_MPS2))
        self._gyro_bias_z_dps = g(0.0, GYRO_BIAS_SIGMA_DPS)
        self._att_err_roll = g(0.0, ATT_ERROR_SIGMA_DEG)
        self._att_err_pitch = g(0.0, ATT_ERROR_SIGMA_DEG)
        self._yaw_err = 0.0
        self._true_yaw_deg = 0.0
        self._yaw_rate_sp = 0.0
        self._reset_estimate()
        self._prev_truth_vel: tuple[float, float, float] | None = None
        self._acc_body_z_g = 1.0

        # timing
        self._tick = 0
        self._now = 0.0
        self._last_pos_now = -math.inf
        self._last_att_now = -math.inf
        self._att_dt = 1.0 / ATTITUDE_RATE_HZ
        self._next_pos_t: float | None = None
        self._next_att_t: float | None = None

        # commander
        self._priority = PRIO_DISABLE
        self._sp_mode = "none"  # none|stop|position|velocity|hover|rpyt
        self._sp = (0.0, 0.0, 0.0, 0.0)
        self._sp_thrust = 0
        self._sp_time = -math.inf
        self._thrust_locked = True
        self._yaw_desired_deg = 0.0
        # high-level planner
        self._hl_state = "idle"  # idle|flying|landing
        self._hl_from = (0.0, 0.0, 0.0, 0.0)
        self._hl_to = (0.0, 0.0, 0.0, 0.0)
        self._hl_t0 = 0.0
        self._hl_duration = 1.0
        self._hl_last = (0.0, 0.0, 0.0, 0.0)

        # supervisor
        self._state = READY_TO_FLY  # auto-arm build: PreFlChecksPassed -> Arming -> ReadyToFly at boot
        self._armed = True
        self._estop = False
        self._estop_wdt_last: float | None = None
        self._tumbled = False
        self._tilt_since: float | None = None
        self._upside_since: float | None = None
        self._last_motor_active = -math.inf
        self._landed_since = 0.0

        # outputs
        self._att_des = [0.0, 0.0]  # roll, pitch (deg, right-handed)
        self._thrust = 0.0
        self._rate_out = (0.0, 0.0, 0.0)
        self._motors = (0, 0, 0, 0)
        self._att_deg = (0.0, 0.0, 0.0)
        self._target = (0.0, 0.0, 0.0, 0.0)
        self._locsrv = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)

        # battery
        self._battery_capacity_ah = float(battery_capacity_ah)
        self._soc = BATTERY_START_SOC
        self._vbat = self._ocv(self._soc) - BATTERY_R_OHM * BATTERY_IDLE_A
        self._low_since: float | None = None
        self._pm_state = 0

    # ------------------------------------------------------------------ params
    def set_param(self, name: str, value: object) -> float | int:
        """Write a firmware param (validated); takes effect at once.  Returns the stored value."""
        v = fwparams.check_value(name, value)
        self._params[name] = v
        target = self._gain_targets.get(name)
        if target is not None:
            setattr(target[0], target[1], float(v))
        if name == "stabilizer.stop" and v:
            self._estop = True
        return v

    def get_param(self, name: str) -> float | int:
        """Read a firmware param (kalman.resetEstimation reads 0 once the reset is done)."""
        fwparams.lookup(name)
        return self._params[name]

    # ------------------------------------------------------------------ commands
    def _accept_low_level(self, now: float, mode: str, values: tuple[float, float, float, float],
                          thrust: int = 0) -> bool:
        if not _finite(now, *values):
            raise FirmwareError(f"setpoint {mode} with a non-finite value: {values}")
        if self._priority > PRIO_CRTP:
            return False
        self._priority = PRIO_CRTP
        self._hl_state = "idle"  # a low-level setpoint stops the planner
        self._sp_mode = mode
        self._sp = values
        self._sp_thrust = thrust
        self._sp_time = now
        return True

    def command_position(self, now: float, x: float, y: float, z: float, yaw_deg: float) -> None:
        """Generic commander type 7: absolute position (m) and yaw (deg)."""
        self._accept_low_level(now, "position", (float(x), float(y), float(z), float(yaw_deg)))

    def command_velocity_world(self, now: float, vx: float, vy: float, vz: float, yawrate_dps: float) -> None:
        """Type 8: world velocity (m/s) and yaw rate (deg/s; the firmware negates it)."""
        self._accept_low_level(now, "velocity", (float(vx), float(vy), float(vz), -float(yawrate_dps)))

    def command_hover(self, now: float, vx: float, vy: float, yawrate_dps: float, z_distance: float) -> None:
        """Type 10: body-frame velocity (m/s), yaw rate (deg/s, negated), absolute height (m)."""
        self._accept_low_level(now, "hover", (float(vx), float(vy), float(z_distance), -float(yawrate_dps)))

    def command_rpyt(self, now: float, roll_deg: float, pitch_deg: float, yawrate_dps: float, thrust: int) -> None:
        """Legacy RPYT as decoded from the packet: roll (deg), pitch (deg, legacy sign: + nose up,
        cflib has already negated the user's pitch), yaw rate (deg/s, negated), raw thrust 0..65535.
        Thrust stays locked (0) until one packet with thrust 0 arrives."""
        thrust = int(thrust)
        if not 0 <= thrust <= UINT16_MAX:
            raise FirmwareError(f"legacy setpoint thrust must be 0..65535, got {thrust}")
        if thrust == 0:
            self._thrust_locked = False
        if self._thrust_locked:
            thrust = 0
        self._accept_low_level(now, "rpyt", (float(roll_deg), -float(pitch_deg), 0.0, -float(yawrate_dps)),
                               thrust)

    def command_stop(self, now: float) -> None:
        """Generic commander type 0: the null setpoint, motors off (not a lock)."""
        self._accept_low_level(now, "stop", (0.0, 0.0, 0.0, 0.0))

    def notify_setpoint_stop(self, now: float, remain_valid_ms: int = 0) -> None:
        """Meta commander: drop to the lowest priority so the high-level planner takes over
        (the firmware ignores remain_valid_ms).  An idle planner emits a null setpoint."""
        if self._priority >= PRIO_HIGHLEVEL:
            self._priority = PRIO_HIGHLEVEL
            self._sp_time = now
            x, y, z, yaw = self._target
            self._hl_last = (x, y, z, yaw)

    def _fuse_position(self, position: Vec3) -> tuple[float, float, float]:
        """One position measurement (m) into the estimator, weight locSrv.extPosStdDev."""
        x, y, z = position
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise FirmwareError(f"external position must be finite, got {tuple(position)}")
        sd = self._params["locSrv.extPosStdDev"]
        self._correct(x, y, z, sd * sd)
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
        self._estop_wdt_last = now

    def arm(self, now: float, armed: bool) -> tuple[bool, bool]:
        """Arming request; returns (success, is_armed).  Arming works only in PreFlChecksPassed."""
        if armed:
            if self._state == PREFL_PASSED:
                self._armed = True
                self._state = READY_TO_FLY
                return True, True
            return self._armed and self._state in _CAN_FLY, self._armed
        if self._state in (LOCKED, CRASHED):
            return False, False
        self._armed = False
        self._state = PREFL_PASSED
        return True, False

    def crash_recovery(self, now: float) -> bool:
        """Clears Crashed when the drone is not tumbled (crtp.md §7); True when recovered."""
        if self._state == CRASHED and not self._tumbled:
            self._state = READY_TO_FLY
            self._armed = True
            return True
        return self._state != CRASHED

    # high-level commander ------------------------------------------------------
    def _hl_accept(self, now: float, *values: float) -> int:
        if not _finite(now, *values):
            raise FirmwareError(f"high-level command with a non-finite value: {values}")
        if self._state not in _CAN_FLY or self._priority > PRIO_HIGHLEVEL:
            return ERRNO_EBUSY
        return ERRNO_OK

    def _hl_start(self, now: float, goal: tuple[float, float, float, float], duration_s: float, state: str) -> None:
        # from the last planner setpoint, or from the state estimate when the planner is idle
        if self._hl_state == "idle":
            x, y, z = self._est_p
            start = (x, y, z, math.radians(self._att_deg[2]))
        else:
            start = self._hl_last
        self._hl_from = start
        self._hl_to = goal
        self._hl_t0 = now
        self._hl_duration = max(duration_s, 1e-3)
        self._hl_state = state
        self._priority = PRIO_HIGHLEVEL
        self._sp_time = now

    def hl_takeoff(self, now: float, height_m: float, duration_s: float, yaw_rad: float | None = None) -> int:
        """TAKEOFF_2: climb to absolute `height_m` in `duration_s` (yaw None = keep current)."""
        err = self._hl_accept(now, height_m, duration_s)
        if err:
            return err
        x, y, _ = self._est_p
        yaw = math.radians(self._att_deg[2]) if yaw_rad is None else float(yaw_rad)
        self._hl_start(now, (x, y, float(height_m), yaw), float(duration_s), "flying")
        return ERRNO_OK

    def hl_land(self, now: float, height_m: float, duration_s: float, yaw_rad: float | None = None) -> int:
        """LAND_2: descend to absolute `height_m` in `duration_s`, then go idle (motors off)."""
        err = self._hl_accept(now, height_m, duration_s)
        if err:
            return err
        start = self._hl_last if self._hl_state != "idle" else (*self._est_p, math.radians(self._att_deg[2]))
        yaw = start[3] if yaw_rad is None else float(yaw_rad)
        self._hl_start(now, (start[0], start[1], float(height_m), yaw), float(duration_s), "landing")
        return ERRNO_OK

    def hl_go_to(self, now: float, x: float, y: float, z: float, yaw_rad: float, duration_s: float,
                 relative: bool = False) -> int:
        """GO_TO_2: to (x, y, z) m, yaw rad, in duration_s; relative to the current setpoint if asked."""
        err = self._hl_accept(now, x, y, z, yaw_rad, duration_s)
        if err:
            return err
        if self._hl_state == "idle":
            return ERRNO_EBUSY  # the planner must be flying (after a takeoff)
        base = self._hl_last if relative else (0.0, 0.0, 0.0, 0.0)
        goal = (base[0] + x, base[1] + y, base[2] + z, base[3] + yaw_rad)
        self._hl_start(now, goal, float(duration_s), "flying")
        return ERRNO_OK

    def hl_stop(self, now: float) -> int:
        """STOP: planner idle, null setpoint, motors off."""
        if self._priority <= PRIO_HIGHLEVEL:
            self._hl_state = "idle"
            self._priority = PRIO_HIGHLEVEL
            self._sp_time = now
        return ERRNO_OK

    def _hl_setpoint(self, now: float) -> tuple[float, float, float, float] | None:
        if self._hl_state == "idle":
            return None
        s = (now - self._hl_t0) / self._hl_duration
        if s >= 1.0 and self._hl_state == "landing":
            self._hl_state = "idle"
            return None
        k = _quintic(s)
        a, b = self._hl_from, self._hl_to
        sp = (a[0] + (b[0] - a[0]) * k, a[1] + (b[1] - a[1]) * k, a[2] + (b[2] - a[2]) * k,
              a[3] + (b[3] - a[3]) * k)
        self._hl_last = sp
        return sp

    # ------------------------------------------------------------------ estimator
    def _reset_estimate(self) -> None:
        self._est_p = [0.0, 0.0, 0.0]
        self._est_v = [0.0, 0.0, 0.0]
        # per axis group: [pp, pv, vv] for x/y (shared) and z
        vv = INITIAL_VEL_STD_MPS ** 2
        self._cov_xy = [INITIAL_POS_STD_XY_M ** 2, 0.0, vv]
        self._cov_z = [INITIAL_POS_STD_Z_M ** 2, 0.0, vv]
        self._yaw_err = 0.0

    def _predict(self, ax: float, ay: float, az: float, dt: float) -> None:
        p, v = self._est_p, self._est_v
        h = 0.5 * dt * dt
        p[0] += v[0] * dt + ax * h
        p[1] += v[1] * dt + ay * h
        p[2] += v[2] * dt + az * h
        v[0] += ax * dt
        v[1] += ay * dt
        v[2] += az * dt
        # covariance of (position, velocity) per axis group: F P F' + Q, F = [[1, dt], [0, 1]],
        # Q from the acceleration process noise (the firmware's procNoiseAcc_xy / _z)
        dt2 = dt * dt
        cov = self._cov_xy  # (unrolled over the two axis groups: hot path)
        pp, pv, vv = cov
        qv = _PROC_NOISE_ACC_XY_SQ * dt2
        cov[0] = pp + 2.0 * dt * pv + dt2 * vv + qv * dt2 * 0.25
        cov[1] = pv + dt * vv + qv * dt * 0.5
        cov[2] = vv + qv
        cov = self._cov_z
        pp, pv, vv = cov
        qv = _PROC_NOISE_ACC_Z_SQ * dt2
        cov[0] = pp + 2.0 * dt * pv + dt2 * vv + qv * dt2 * 0.25
        cov[1] = pv + dt * vv + qv * dt * 0.5
        cov[2] = vv + qv
        lim_p, lim_v = KALMAN_MAX_POS_M, KALMAN_MAX_VEL_MPS
        if not (-lim_p < p[0] < lim_p and -lim_p < p[1] < lim_p and -lim_p < p[2] < lim_p
                and -lim_v < v[0] < lim_v and -lim_v < v[1] < lim_v and -lim_v < v[2] < lim_v):
            self._reset_estimate()

    def _correct(self, x: float, y: float, z: float, r: float) -> None:
        p, v = self._est_p, self._est_v
        pp, pv, vv = self._cov_xy
        s = pp + r
        kp, kv = pp / s, pv / s
        innov = x - p[0]
        p[0] += kp * innov
        v[0] += kv * innov
        innov = y - p[1]
        p[1] += kp * innov
        v[1] += kv * innov
        self._cov_xy = [(1.0 - kp) * pp, (1.0 - kp) * pv, vv - kv * pv]
        pp, pv, vv = self._cov_z
        s = pp + r
        kp, kv = pp / s, pv / s
        innov = z - p[2]
        p[2] += kp * innov
        v[2] += kv * innov
        self._cov_z = [(1.0 - kp) * pp, (1.0 - kp) * pv, vv - kv * pv]

    # ------------------------------------------------------------------ the loop
    def update(self, now: float, truth: RigidState) -> tuple[int, int, int, int]:
        """One physics-rate tick: sensors from `truth`, estimator, supervisor, controllers.
        Returns the motor commands M1..M4 (0..65535)."""
        return self.update_raw(now, truth.position, truth.orientation, truth.velocity, truth.angular_velocity)

    def update_raw(self, now: float, pos: tuple[float, float, float], orn: tuple[float, float, float, float],
                   vel: tuple[float, float, float], avel: tuple[float, float, float]) -> tuple[int, int, int, int]:
        """`update` with plain tuples (the rig's hot path: no RigidState built per step)."""
        self._now = now
        next_pos_t = self._next_pos_t
        if next_pos_t is None:
            next_pos_t = self._next_pos_t = now
            self._next_att_t = now
        if now >= next_pos_t - 1e-9:
            next_pos_t += _POSITION_PERIOD_S
            self._next_pos_t = now + _POSITION_PERIOD_S if next_pos_t < now else next_pos_t
            self._position_tick(now, pos, orn, vel)
        next_att_t = self._next_att_t
        if now >= next_att_t - 1e-9:
            next_att_t += _ATTITUDE_PERIOD_S
            if next_att_t < now:  # physics slower than 500 Hz: one attitude step per physics step
                self._next_att_t = now + _ATTITUDE_PERIOD_S
                self._att_dt = max(_ATTITUDE_PERIOD_S, now - self._last_att_now)
            else:
                self._next_att_t = next_att_t
                self._att_dt = _ATTITUDE_PERIOD_S
            self._last_att_now = now
            self._attitude_tick(orn, avel)
        return self._motors

    def _position_tick(self, now: float, pos: tuple[float, float, float], orn: tuple[float, float, float, float],
                       vel: tuple[float, float, float]) -> None:
        dt = 1.0 / POSITION_RATE_HZ  # the PIDs' fixed dt, as the firmware's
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
        self._predict(ax + b[0] + n[i], ay + b[1] + n[i + 1], az + b[2] + n[i + 2], elapsed)
        self._yaw_err += self._gyro_bias_z_dps * elapsed

        # --- supervisor at 25 Hz (as the firmware's), battery at 10 Hz
        self._tick += 1
        if self._tick % SUPERVISOR_DIVIDER == 0:
            qx, qy, qz, qw = orn
            spec_z = az + GRAVITY_MPS2  # specific force (world frame) on the accelerometer
            self._acc_body_z_g = (ax * 2.0 * (qx * qz + qy * qw) + ay * 2.0 * (qy * qz - qx * qw)
                                  + spec_z * (1.0 - 2.0 * (qx * qx + qy * qy))) / GRAVITY_MPS2
            ff = FREE_FALL_ACC_G * GRAVITY_MPS2
            self._supervise(now, abs(ax) < ff and abs(ay) < ff and abs(spec_z) < ff)
        if self._tick % BATTERY_DIVIDER == 0:
            self._battery(dt * BATTERY_DIVIDER)

        # --- commander: which setpoint
        est_p, est_v = self._est_p, self._est_v
        yaw_est = self._att_deg[2]
        mode = "none"
        sp = self._sp
        if self._state in _MOTORS_ALLOWED and not self._estop:
            if self._priority == PRIO_HIGHLEVEL:
                hl = self._hl_setpoint(now)
                self._sp_time = now  # the HL commander refreshes the timestamp while it owns
                if hl is not None:
                    mode = "position"
                    sp = (hl[0], hl[1], hl[2], math.degrees(hl[3]))
            elif self._priority == PRIO_CRTP:
                age = now - self._sp_time
                if age <= COMMANDER_WDT_SHUTDOWN_S:
                    mode = self._sp_mode
                    if age > COMMANDER_WDT_STABILIZE_S and self._state in (FLYING, WARNING_LEVEL_OUT):
                        mode = "levelout"
        if mode in ("none", "stop"):
            self._thrust = 0.0
            self._target = (est_p[0], est_p[1], est_p[2], yaw_est)
            return
        cy = math.cos(math.radians(yaw_est))
        sy = math.sin(math.radians(yaw_est))
        vx_body = vy_body = 0.0
        vz_sp = 0.0
        xy_attitude = None
        thrust_direct = None
        if mode == "position":
            x, y, z, yaw_sp = sp
            self._yaw_desired_deg = yaw_sp
            vmax_over = VEL_MAX_OVERHEAD
            self._pid_x.out_limit = prm["posCtlPid.xVelMax"] * vmax_over
            self._pid_y.out_limit = prm["posCtlPid.yVelMax"] * vmax_over
            self._pid_z.out_limit = max(prm["posCtlPid.zVelMax"], 0.5) * vmax_over
            sx_b = x * cy + y * sy
            sy_b = -x * sy + y * cy
            ex_b = sx_b - (est_p[0] * cy + est_p[1] * sy)
            ey_b = sy_b - (-est_p[0] * sy + est_p[1] * cy)
            vx_body = self._pid_x.update(ex_b, sx_b)
            vy_body = self._pid_y.update(ey_b, sy_b)
            vz_sp = self._pid_z.update(z - est_p[2], z)
            self._target = (x, y, z, yaw_sp)
        elif mode == "velocity":
            vx, vy, vz, yawrate = sp
            vx_body = vx * cy + vy * sy
            vy_body = -vx * sy + vy * cy
            vz_sp = vz
            self._yaw_rate_sp = yawrate
            self._target = (est_p[0], est_p[1], est_p[2], yaw_est)
        elif mode == "hover":
            vx_body, vy_body, z, yawrate = sp
            self._pid_z.out_limit = max(prm["posCtlPid.zVelMax"], 0.5) * VEL_MAX_OVERHEAD
            vz_sp = self._pid_z.update(z - est_p[2], z)
            self._yaw_rate_sp = yawrate
            self._target = (est_p[0], est_p[1], z, yaw_est)
        elif mode == "rpyt":
            roll_sp, pitch_sp_rh, _, yawrate = sp
            xy_attitude = (roll_sp, pitch_sp_rh)
            thrust_direct = float(self._sp_thrust)
            self._yaw_rate_sp = yawrate
        elif mode == "levelout":
            xy_attitude = (0.0, 0.0)
            self._yaw_rate_sp = 0.0
            if self._sp_mode == "rpyt":
                thrust_direct = float(self._sp_thrust)
            else:
                z = self._target[2]
                self._pid_z.out_limit = max(prm["posCtlPid.zVelMax"], 0.5) * VEL_MAX_OVERHEAD
                vz_sp = self._pid_z.update(z - est_p[2], z)
        if xy_attitude is None:
            # velocity PIDs in the yaw-aligned body frame -> desired roll/pitch
            rlim, plim = prm["posCtlPid.rLimit"], prm["posCtlPid.pLimit"]
            self._pid_vx.out_limit = plim * RP_LIMIT_OVERHEAD
            self._pid_vy.out_limit = rlim * RP_LIMIT_OVERHEAD
            bvx = est_v[0] * cy + est_v[1] * sy
            bvy = -est_v[0] * sy + est_v[1] * cy
            pitch_rh = self._pid_vx.update(vx_body - bvx, vx_body)
            roll = -self._pid_vy.update(vy_body - bvy, vy_body)
            self._att_des[0] = max(-rlim, min(rlim, roll))
            self._att_des[1] = max(-plim, min(plim, pitch_rh))
        else:
            self._att_des[0], self._att_des[1] = xy_attitude
        if thrust_direct is None:
            self._pid_vz.out_limit = UINT16_MAX / 2.0 / THRUST_SCALE
            thrust = self._pid_vz.update(vz_sp - est_v[2], vz_sp) * THRUST_SCALE + prm["posCtlPid.thrustBase"]
            if thrust < prm["posCtlPid.thrustMin"]:
                thrust = prm["posCtlPid.thrustMin"]
            self._thrust = min(max(thrust, 0.0), float(UINT16_MAX))
        else:
            self._thrust = thrust_direct
        if mode != "position":
            self._yaw_desired_deg = _wrap_deg(self._yaw_desired_deg + self._yaw_rate_sp * dt)

    def _attitude_tick(self, orn: tuple[float, float, float, float], avel: tuple[float, float, float]) -> None:
        # hot path (500 Hz): plain floats, no helper calls beyond the six PIDs
        qx, qy, qz, qw = orn
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz); r01 = 2.0 * (qx * qy - qz * qw); r02 = 2.0 * (qx * qz + qy * qw)
        r10 = 2.0 * (qx * qy + qz * qw); r11 = 1.0 - 2.0 * (qx * qx + qz * qz); r12 = 2.0 * (qy * qz - qx * qw)
        r20 = 2.0 * (qx * qz - qy * qw); r21 = 2.0 * (qy * qz + qx * qw); r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        # estimated attitude (deg): truth (ZYX Euler, as core.types.euler_from_quat) + estimator errors
        k = _RAD2DEG
        sinp = -r20
        pitch = (1.5707963267948966 if sinp > 0 else -1.5707963267948966) if abs(sinp) >= 1.0 else _asin(sinp)
        roll_e = _atan2(r21, r22) * k + self._att_err_roll
        pitch_e = pitch * k + self._att_err_pitch
        yaw_true = _atan2(r10, r00) * k
        self._true_yaw_deg = yaw_true
        yaw_e = (yaw_true + self._yaw_err + 180.0) % 360.0 - 180.0
        self._att_deg = (roll_e, pitch_e, yaw_e)
        thrust = self._thrust
        if thrust <= 0.0:
            self._motors = (0, 0, 0, 0)
            self._reset_pids(yaw_e)
            return
        # gyro: body rates (deg/s) from the world angular velocity, plus the z bias
        wx, wy, wz = avel
        gx = (r00 * wx + r10 * wy + r20 * wz) * k
        gy = (r01 * wx + r11 * wy + r21 * wz) * k
        gz = (r02 * wx + r12 * wy + r22 * wz) * k + self._gyro_bias_z_dps
        # the six attitude/rate PIDs, unrolled (pid.c without filter or output limit: these have none)
        dt = self._att_dt
        rdt = 1.0 / dt
        roll_des, pitch_des = self._att_des
        yaw_des = self._yaw_desired_deg
        pid = self._pid_roll
        e = roll_des - roll_e
        i = pid.integ + e * dt
        lim = pid.i_limit
        pid.integ = i = lim if i > lim else (-lim if i < -lim else i)
        roll_rate_des = pid.kp * e + pid.kd * (e - pid.prev_error) * rdt + pid.ki * i + pid.kff * roll_des
        pid.prev_error = e
        pid = self._pid_pitch
        e = pitch_des - pitch_e
        i = pid.integ + e * dt
        lim = pid.i_limit
        pid.integ = i = lim if i > lim else (-lim if i < -lim else i)
        pitch_rate_des = pid.kp * e + pid.kd * (e - pid.prev_error) * rdt + pid.ki * i + pid.kff * pitch_des
        pid.prev_error = e
        pid = self._pid_yaw
        e = (yaw_des - yaw_e + 180.0) % 360.0 - 180.0
        i = pid.integ + e * dt
        lim = pid.i_limit
        pid.integ = i = lim if i > lim else (-lim if i < -lim else i)
        yaw_rate_des = pid.kp * e + pid.kd * (e - pid.prev_error) * rdt + pid.ki * i + pid.kff * yaw_des
        pid.prev_error = e
        pid = self._pid_roll_rate
        e = roll_rate_des - gx
        i = pid.integ + e * dt
        lim = pid.i_limit
        pid.integ = i = lim if i > lim else (-lim if i < -lim else i)
        r_out = pid.kp * e + pid.kd * (e - pid.prev_error) * rdt + pid.ki * i + pid.kff * roll_rate_des
        pid.prev_error = e
        pid = self._pid_pitch_rate
        e = pitch_rate_des - gy
        i = pid.integ + e * dt
        lim = pid.i_limit
        pid.integ = i = lim if i > lim else (-lim if i < -lim else i)
        p_out = pid.kp * e + pid.kd * (e - pid.prev_error) * rdt + pid.ki * i + pid.kff * pitch_rate_des
        pid.prev_error = e
        pid = self._pid_yaw_rate
        e = yaw_rate_des - gz
        i = pid.integ + e * dt
        lim = pid.i_limit
        pid.integ = i = lim if i > lim else (-lim if i < -lim else i)
        y_out = pid.kp * e + pid.kd * (e - pid.prev_error) * rdt + pid.ki * i + pid.kff * yaw_rate_des
        pid.prev_error = e
        lim = 32767.0
        r_out = lim if r_out > lim else (-lim if r_out < -lim else r_out)
        p_out = lim if p_out > lim else (-lim if p_out < -lim else p_out)
        y_out = lim if y_out > lim else (-lim if y_out < -lim else y_out)
        r = r_out * 0.5
        p = -p_out * 0.5  # legacy (nose-up) pitch output
        y = -y_out
        m1 = thrust - r + p + y
        m2 = thrust - r - p - y
        m3 = thrust + r - p + y
        m4 = thrust + r + p - y
        top = 65535.0
        self._motors = (int(top if m1 > top else (0.0 if m1 < 0.0 else m1)),
                        int(top if m2 > top else (0.0 if m2 < 0.0 else m2)),
                        int(top if m3 > top else (0.0 if m3 < 0.0 else m3)),
                        int(top if m4 > top else (0.0 if m4 < 0.0 else m4)))

    def _reset_pids(self, yaw_deg: float) -> None:
        for pid in (self._pid_x, self._pid_y, self._pid_z, self._pid_vx, self._pid_vy, self._pid_vz,
                    self._pid_roll, self._pid_pitch, self._pid_yaw, self._pid_roll_rate,
                    self._pid_pitch_rate, self._pid_yaw_rate):
            if pid.integ or pid.prev_error:
                pid.reset()
        if self._sp_mode != "position":
            self._yaw_desired_deg = yaw_deg

    # ------------------------------------------------------------------ supervisor, battery
    def _supervise(self, now: float, free_fall: bool) -> None:
        if self._params["stabilizer.stop"]:
            self._estop = True
        if self._estop_wdt_last is not None and now - self._estop_wdt_last > ESTOP_WATCHDOG_S:
            self._estop = True
        # tumble check
        acc_z = self._acc_body_z_g
        if free_fall:
            self._tilt_since = self._upside_since = None
        else:
            if acc_z < TUMBLE_TILT_ACC_Z_G:
                self._tilt_since = now if self._tilt_since is None else self._tilt_since
            else:
                self._tilt_since = None
            if acc_z < TUMBLE_UPSIDE_DOWN_ACC_Z_G:
                self._upside_since = now if self._upside_since is None else self._upside_since
            else:
                self._upside_since = None
        self._tumbled = ((self._tilt_since is not None and now - self._tilt_since > TUMBLE_TILT_S)
                         or (self._upside_since is not None and now - self._upside_since > TUMBLE_UPSIDE_DOWN_S))
        if max(self._motors) > 0:
            self._last_motor_active = now
        is_flying = now - self._last_motor_active < IS_FLYING_HOLD_S
        st = self._state
        if self._estop:
            if st != LOCKED:
                self._state = LOCKED
                self._armed = False
            return
        if st == LOCKED:
            return
        if st == CRASHED:
            return
        if self._tumbled and st in (FLYING, WARNING_LEVEL_OUT):
            self._state = CRASHED
            self._armed = False
            self._motors = (0, 0, 0, 0)
            return
        if st in (FLYING, WARNING_LEVEL_OUT) and self._priority == PRIO_CRTP:
            age = now - self._sp_time
            if age > COMMANDER_WDT_SHUTDOWN_S:
                self._state = LOCKED  # via ExceptFreeFall
                self._armed = False
                self._motors = (0, 0, 0, 0)
                return
            st = WARNING_LEVEL_OUT if age > COMMANDER_WDT_STABILIZE_S else FLYING
            self._state = st
        if st == READY_TO_FLY and is_flying:
            self._state = FLYING
        elif st in (FLYING, WARNING_LEVEL_OUT) and not is_flying:
            self._state = LANDED
            self._landed_since = now
        elif st == LANDED:
            if is_flying:
                self._state = FLYING
            elif now - self._landed_since > LANDED_RESET_S:
                self._state = READY_TO_FLY  # Reset -> PreFlChecks -> auto-arm
        if self._tumbled and self._state == PREFL_PASSED:
            self._state = PREFL_NOT_PASSED

    @staticmethod
    def _ocv(soc: float) -> float:
        table = LIPO_OCV
        if soc <= table[0][0]:
            return table[0][1]
        for (s0, v0), (s1, v1) in zip(table, table[1:]):
            if soc <= s1:
                return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)
        return table[-1][1]

    def _battery(self, dt: float) -> None:
        m = self._motors
        duty = sum((mi / UINT16_MAX) ** 1.5 for mi in m) / 4.0
        current = BATTERY_IDLE_A + BATTERY_MOTOR_FULL_A * duty
        self._soc = max(0.0, self._soc - current * dt / 3600.0 / self._battery_capacity_ah)
        self._vbat = self._ocv(self._soc) - BATTERY_R_OHM * current
        if self._vbat < BATTERY_LOW_V:
            self._low_since = self._now if self._low_since is None else self._low_since
        else:
            self._low_since = None
        self._pm_state = 3 if self._low_since is not None and self._now - self._low_since > BATTERY_LOW_S else 0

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
        return tuple(self._est_p), tuple(self._est_v)  # type: ignore[return-value]

    def supervisor_info(self) -> int:
        st = self._state
        bits = 0
        if st == PREFL_PASSED:
            bits |= 1 << 0
        if self._armed:
            bits |= 1 << 1
        bits |= 1 << 2  # auto-arm build (CF2.1)
        if st in _CAN_FLY:
            bits |= 1 << 3
        if st in (FLYING, WARNING_LEVEL_OUT):
            bits |= 1 << 4
        if self._tumbled:
            bits |= 1 << 5
        if st == LOCKED:
            bits |= 1 << 6
        if st == CRASHED:
            bits |= 1 << 7
        if self._hl_state != "idle":
            bits |= 1 << 8
        else:
            bits |= 1 << 9
        return bits

    def log_value(self, name: str) -> float:
        """The value the firmware would log under `name` (units as the firmware's: deg, m, V)."""
        group, _, var = name.partition(".")
        if name not in self.LOG_VARIABLES:
            raise FirmwareError(f"unknown log variable {name!r}; known: {', '.join(self.LOG_VARIABLES)}")
        roll, pitch_rh, yaw = self._att_deg
        if group in ("stateEstimate", "stabilizer"):
            if var in ("x", "y", "z"):
                return self._est_p["xyz".index(var)]
            if var in ("vx", "vy", "vz"):
                return self._est_v["xyz".index(var[1])]
            if var == "roll":
                return roll
            if var == "pitch":
                return -pitch_rh  # legacy inverted sign
            if var == "yaw":
                return yaw
            return self._thrust  # stabilizer.thrust
        if group == "pm":
            return {"vbat": self._vbat, "vbatMV": float(int(self._vbat * 1000.0)), "state": float(self._pm_state),
                    "batteryLevel": float(int(round(self._soc * 100.0)))}[var]
        if group == "supervisor":
            return float(self.supervisor_info())
        if group == "kalman":
            return self._cov_z[0] if var == "varPZ" else self._cov_xy[0]
        if group == "motor":
            return float(self._motors[int(var[1]) - 1])
        if group == "ctrltarget":
            return self._target["xyzw".index(var[0]) if var != "yaw" else 3]
        return self._locsrv[("x", "y", "z", "qx", "qy", "qz", "qw").index(var)]

    # ------------------------------------------------------------------ start states
    def initialise_hovering(self, now: float, truth: RigidState) -> None:
        """Start flying and converged at the true pose: the eval/training start state.

        Estimator at the true position/velocity with its steady-state covariance, a position
        setpoint at that pose (yaw kept), the z-velocity integrator carrying the hover thrust.
        """
        x, y, z = (float(v) for v in truth.position)
        self._est_p = [x, y, z]
        self._est_v = [float(v) for v in truth.velocity]
        self._cov_xy = [2e-5, 1e-5, 2e-3]
        self._cov_z = [2e-5, 1e-5, 2e-3]
        _, _, yaw = euler_from_quat(truth.orientation)
        yaw_deg = math.degrees(yaw)
        self._true_yaw_deg = yaw_deg
        self._yaw_err = 0.0
        self._att_deg = (self._att_err_roll, self._att_err_pitch, yaw_deg)
        self._prev_truth_vel = tuple(float(v) for v in truth.velocity)  # type: ignore[assignment]
        self._state = FLYING
        self._armed = True
        self._thrust_locked = False
        self._accept_low_level(now, "position", (x, y, z, yaw_deg))
        self._target = (x, y, z, yaw_deg)
        self._yaw_desired_deg = yaw_deg
        for pid in (self._pid_x, self._pid_y, self._pid_z, self._pid_vx, self._pid_vy, self._pid_vz,
                    self._pid_roll, self._pid_pitch, self._pid_yaw, self._pid_roll_rate, self._pid_pitch_rate,
                    self._pid_yaw_rate):
            pid.reset()
        ki = self._pid_vz.ki
        if ki > 0.0:
            self._pid_vz.integ = (self.hover_thrust_pwm - self._params["posCtlPid.thrustBase"]) / THRUST_SCALE / ki
        self._thrust = self.hover_thrust_pwm
        self._last_motor_active = now
        h = int(self.hover_thrust_pwm)
        self._motors = (h, h, h, h)
        self._next_pos_t = now
        self._next_att_t = now
