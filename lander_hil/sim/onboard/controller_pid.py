"""controller_pid.c: the PID cascade, called once per 1 kHz stabilizer tick.

Per tick (`ControllerPid.update(control, setpoint, gyro_dps, state, tick)`), as the firmware:

1. a change of the setpoint's modes resets every PID (previous measurement = actual value) and
   every D filter, and the desired roll/pitch to the current attitude;
2. every 2nd tick (500 Hz): the desired yaw follows the setpoint (yaw rate integrated at 500 Hz, or
   the absolute yaw), wrapped to ±180°;
3. every 10th tick (100 Hz): position PIDs (yaw-aligned body frame, the CURRENT yaw) → velocity
   setpoint → velocity PIDs → desired roll/pitch and thrust = 1000·vz_pid + thrustBase (≥ thrustMin,
   ≤ 65535); the vz PID's output limit is 65535/2/1000 with C's integer division (32.767);
4. every 2nd tick: thrust and/or roll/pitch taken directly where the setpoint disables z or x/y;
   attitude PIDs → rate setpoints (or the setpoint's rates in velocity mode) → rate PIDs on the gyro
   (pitch on −gyro.y) → outputs saturated to ±32767 and truncated to int16; yaw output negated;
5. every tick: thrust = the position loop's; thrust 0 zeroes the outputs and resets as in (1),
   with the desired yaw set to the current yaw.

Gains and limits are the firmware's params (names as in `lander_hil/firmware/params.py`), set with
`set_param`; their defaults are the firmware's CF2 platform defaults.
"""

from __future__ import annotations

import math
import struct
from typing import Mapping

from lander_hil.sim.onboard.pid import Pid, cap_angle
from lander_hil.sim.onboard.types import Control, Setpoint, StabMode, State

#: RATE_MAIN_LOOP and the two rates the controller divides it into (Hz)
MAIN_LOOP_RATE_HZ = 1000
ATTITUDE_RATE_HZ = 500
POSITION_RATE_HZ = 100
ATTITUDE_DIVIDER = MAIN_LOOP_RATE_HZ // ATTITUDE_RATE_HZ
POSITION_DIVIDER = MAIN_LOOP_RATE_HZ // POSITION_RATE_HZ
ATTITUDE_DT_S = 1.0 / ATTITUDE_RATE_HZ
POSITION_DT_S = 1.0 / POSITION_RATE_HZ
#: position_controller_pid.c
VEL_MAX_OVERHEAD = 1.10
RP_LIMIT_OVERHEAD = 1.10
THRUST_SCALE = 1000.0
ZVEL_LIMIT_FLOOR_MPS = 0.5  # "the ROS landing detector trips below 0.5"
UINT16_MAX = 65535
INT16_MAX = 32767
#: 65535 / 2 in C integer arithmetic, then / thrustScale (float)
VZ_PID_OUTPUT_LIMIT = (UINT16_MAX // 2) / THRUST_SCALE
POS_VEL_D_FILTER_HZ = 20.0  # PID_POS_*_FILT_CUTOFF / PID_VEL_*_FILT_CUTOFF, all enabled
#: attitude (deg) and rate (deg/s) PID integration limits (platform_defaults_cf2.h)
ATTITUDE_I_LIMIT_DEG = {"roll": 20.0, "pitch": 20.0, "yaw": 360.0}
RATE_I_LIMIT_DPS = {"roll": 33.3, "pitch": 33.3, "yaw": 166.7}

_ABS, _VEL, _DISABLE = StabMode.ABS, StabMode.VELOCITY, StabMode.DISABLE
_DEG2RAD = math.pi / 180.0
_F32 = struct.Struct("f")


def _f32(value: float) -> float:
    """Round to float32: the yaw setpoint integrates thousands of small steps, and the firmware's
    float32 rounding of each one would otherwise drift from ours by ~1e-3° within seconds."""
    return _F32.unpack(_F32.pack(value))[0]


_ATTITUDE_DT_F32 = _f32(ATTITUDE_DT_S)


def integrate_yaw_rate(attitude_desired_deg: list[float], yaw_rate_dps: float, yaw_deg: float,
                       max_delta_deg: float) -> None:
    """The 500 Hz yaw-rate step of controllerPid: the desired yaw (deg, float32 as the firmware's)
    advanced by one attitude period at `yaw_rate_dps`, wrapped, and kept within `max_delta_deg` of
    the measured yaw when that is not 0 (YAW_MAX_DELTA)."""
    step = _f32(_f32(yaw_rate_dps) * _ATTITUDE_DT_F32)
    attitude_desired_deg[2] = _f32(cap_angle(_f32(_f32(attitude_desired_deg[2]) + step)))
    if max_delta_deg != 0.0:
        delta = cap_angle(attitude_desired_deg[2] - yaw_deg)
        if delta > max_delta_deg:
            attitude_desired_deg[2] = yaw_deg + max_delta_deg
        elif delta < -max_delta_deg:
            attitude_desired_deg[2] = yaw_deg - max_delta_deg


def saturate_int16(value: float) -> int:
    """attitude_pid_controller.c's saturateSignedInt16: ±32767, then truncated toward zero."""
    if value > INT16_MAX:
        return INT16_MAX
    if value < -INT16_MAX:
        return -INT16_MAX
    return int(value)


class PositionController:
    """position_controller_pid.c: position PIDs → velocity PIDs → desired roll/pitch and thrust."""

    def __init__(self) -> None:
        dt, f = POSITION_DT_S, POS_VEL_D_FILTER_HZ
        self.pid_x = Pid(2.0, 0.0, 0.0, 0.0, dt, d_filter_hz=f)
        self.pid_y = Pid(2.0, 0.0, 0.0, 0.0, dt, d_filter_hz=f)
        self.pid_z = Pid(2.0, 0.5, 0.0, 0.0, dt, d_filter_hz=f)
        self.pid_vx = Pid(25.0, 1.0, 0.0, 0.0, dt, d_filter_hz=f)
        self.pid_vy = Pid(25.0, 1.0, 0.0, 0.0, dt, d_filter_hz=f)
        self.pid_vz = Pid(25.0, 15.0, 0.0, 0.0, dt, d_filter_hz=f)
        self.r_limit_deg = 20.0
        self.p_limit_deg = 20.0
        self.x_vel_max_mps = 1.0
        self.y_vel_max_mps = 1.0
        self.z_vel_max_mps = 1.0
        self.thrust_base = 36000
        self.thrust_min = 20000

    def pids(self) -> tuple[Pid, ...]:
        return (self.pid_x, self.pid_y, self.pid_z, self.pid_vx, self.pid_vy, self.pid_vz)

    def reset(self, x: float, y: float, z: float) -> None:
        """positionControllerResetAllPID + ResetAllfilters (position PIDs: previous = actual)."""
        # written out (pidReset: integral 0, previous = actual; filterReset: delay line 0): every
        # attitude tick without thrust runs this
        for pid, actual in ((self.pid_x, x), (self.pid_y, y), (self.pid_z, z), (self.pid_vx, 0.0),
                            (self.pid_vy, 0.0), (self.pid_vz, 0.0)):
            pid.integ = 0.0
            pid.prev_measured = actual
            f = pid.d_filter
            if f is not None:
                f.d1 = f.d2 = 0.0

    def update(self, setpoint: Setpoint, state: State) -> tuple[float, float, float]:
        """One 100 Hz step: returns (thrust 0..65535, desired roll, desired pitch (legacy sign), deg)."""
        self.pid_x.output_limit = self.x_vel_max_mps * VEL_MAX_OVERHEAD
        self.pid_y.output_limit = self.y_vel_max_mps * VEL_MAX_OVERHEAD
        self.pid_z.output_limit = max(self.z_vel_max_mps, ZVEL_LIMIT_FLOOR_MPS) * VEL_MAX_OVERHEAD
        yaw = state.attitude_deg[2] * _DEG2RAD
        cy, sy = math.cos(yaw), math.sin(yaw)
        px, py, pz = setpoint.position
        sx, sy_, sz = state.position
        vx, vy, vz = setpoint.velocity
        body = setpoint.velocity_body
        if setpoint.mode_x == _ABS:
            vx_sp = self.pid_x.update(px * cy + py * sy, sx * cy + sy_ * sy)
        elif not body:
            vx_sp = vx * cy + vy * sy
        else:
            vx_sp = vx
        if setpoint.mode_y == _ABS:
            vy_sp = self.pid_y.update(-px * sy + py * cy, -sx * sy + sy_ * cy)
        elif not body:
            vy_sp = vy * cy - vx * sy
        else:
            vy_sp = vy
        vz_sp = self.pid_z.update(pz, sz) if setpoint.mode_z == _ABS else vz
        return self._velocity(vx_sp, vy_sp, vz_sp, state, cy, sy)

    def _velocity(self, vx_sp: float, vy_sp: float, vz_sp: float, state: State, cy: float,
                  sy: float) -> tuple[float, float, float]:
        """velocityController: body-frame velocity PIDs → roll/pitch (deg), vz PID → thrust."""
        r_lim, p_lim = self.r_limit_deg, self.p_limit_deg
        self.pid_vx.output_limit = p_lim * RP_LIMIT_OVERHEAD
        self.pid_vy.output_limit = r_lim * RP_LIMIT_OVERHEAD
        self.pid_vz.output_limit = VZ_PID_OUTPUT_LIMIT
        svx, svy, svz = state.velocity
        pitch = -self.pid_vx.update(vx_sp, svx * cy + svy * sy)
        roll = -self.pid_vy.update(vy_sp, -svx * sy + svy * cy)
        roll = -r_lim if roll < -r_lim else (r_lim if roll > r_lim else roll)
        pitch = -p_lim if pitch < -p_lim else (p_lim if pitch > p_lim else pitch)
        thrust = self.pid_vz.update(vz_sp, svz) * THRUST_SCALE + self.thrust_base
        if thrust < self.thrust_min:
            thrust = float(self.thrust_min)
        thrust = 0.0 if thrust < 0.0 else (float(UINT16_MAX) if thrust > UINT16_MAX else thrust)
        return thrust, roll, pitch


class AttitudeController:
    """attitude_pid_controller.c: attitude PIDs (deg → deg/s) and rate PIDs (deg/s → int16)."""

    def __init__(self) -> None:
        dt = ATTITUDE_DT_S
        a, r = ATTITUDE_I_LIMIT_DEG, RATE_I_LIMIT_DPS
        self.pid_roll = Pid(6.0, 3.0, 0.0, 0.0, dt, i_limit=a["roll"])
        self.pid_pitch = Pid(6.0, 3.0, 0.0, 0.0, dt, i_limit=a["pitch"])
        self.pid_yaw = Pid(6.0, 1.0, 0.35, 0.0, dt, i_limit=a["yaw"], is_yaw_angle=True)
        self.pid_roll_rate = Pid(250.0, 500.0, 2.5, 0.0, dt, i_limit=r["roll"])
        self.pid_pitch_rate = Pid(250.0, 500.0, 2.5, 0.0, dt, i_limit=r["pitch"])
        self.pid_yaw_rate = Pid(120.0, 16.7, 0.0, 0.0, dt, i_limit=r["yaw"])
        self.yaw_max_delta_deg = 0.0  # YAW_MAX_DELTA: 0 = the yaw setpoint may run away from the yaw
        # no D filter and no output limit on any of the six (the firmware defaults, fixed at
        # construction): their pid.c arithmetic can be written out (`_angle_pids`, `_rate_pids`)
        self.plain = all(pid.d_filter is None and pid.output_limit == 0.0 for pid in self.pids())

    def pids(self) -> tuple[Pid, ...]:
        return (self.pid_roll, self.pid_pitch, self.pid_yaw, self.pid_roll_rate,
                self.pid_pitch_rate, self.pid_yaw_rate)

    def reset(self, roll: float, pitch: float, yaw: float) -> None:
        """attitudeControllerResetAllPID: angle PIDs' previous = actual, rate PIDs' = 0."""
        self.pid_roll.reset(roll)
        self.pid_pitch.reset(pitch)
        self.pid_yaw.reset(yaw)
        self.pid_roll_rate.reset(0.0)
        self.pid_pitch_rate.reset(0.0)
        self.pid_yaw_rate.reset(0.0)


class ControllerPid:
    """controllerPid: the whole cascade with the firmware's file-static state.

    Read after `update`: `attitude_desired_deg` (roll, pitch legacy sign, yaw), `rate_desired_dps`,
    `actuator_thrust`.
    """

    def __init__(self, params: Mapping[str, float] | None = None) -> None:
        self.position = PositionController()
        self.attitude = AttitudeController()
        self.attitude_desired_deg = [0.0, 0.0, 0.0]
        self.rate_desired_dps = [0.0, 0.0, 0.0]
        self.actuator_thrust = 0.0
        self._previous_modes: tuple[int, ...] = (0,) * 7  # zero-init: reset on the first tick
        self._modes_of: Setpoint | None = None  # the setpoint object _previous_modes was read from
        self._targets = self._param_targets()
        if params:
            for name, value in params.items():
                self.set_param(name, value)

    def _param_targets(self) -> dict[str, tuple[object, str]]:
        pc, ac = self.position, self.attitude
        t: dict[str, tuple[object, str]] = {}
        for axis in "xyz":
            pid = getattr(pc, f"pid_{axis}")
            for g in "pid":
                t[f"posCtlPid.{axis}K{g}"] = (pid, f"k{g}")
            t[f"posCtlPid.{axis}Kff"] = (pid, "kff")
            vpid = getattr(pc, f"pid_v{axis}")
            for g in "pid":
                t[f"velCtlPid.v{axis}K{g}"] = (vpid, f"k{g}")
            t[f"velCtlPid.v{axis}KFF"] = (vpid, "kff")
        for axis in ("roll", "pitch", "yaw"):
            for group, pid in (("pid_attitude", getattr(ac, f"pid_{axis}")),
                               ("pid_rate", getattr(ac, f"pid_{axis}_rate"))):
                for g in ("p", "i", "d", "ff"):
                    t[f"{group}.{axis}_k{g}"] = (pid, f"k{g}")
        for name, attr in (("rLimit", "r_limit_deg"), ("pLimit", "p_limit_deg"),
                           ("xVelMax", "x_vel_max_mps"), ("yVelMax", "y_vel_max_mps"),
                           ("zVelMax", "z_vel_max_mps"), ("thrustBase", "thrust_base"),
                           ("thrustMin", "thrust_min")):
            t[f"posCtlPid.{name}"] = (pc, attr)
        return t

    @property
    def velocity_setpoint_mps(self) -> tuple[float, float, float]:
        """The position loop's last velocity setpoint (m/s; x/y in the yaw-aligned body frame): the
        velocity PIDs' desired values, what the firmware logs as posCtl.targetVX/VY/VZ."""
        pc = self.position
        return pc.pid_vx.desired, pc.pid_vy.desired, pc.pid_vz.desired

    @property
    def param_names(self) -> frozenset[str]:
        """The firmware params this controller reads."""
        return frozenset(self._targets)

    def param_targets(self) -> dict[str, tuple[object, str]]:
        """firmware param → (object, attribute) holding it (gains on the PIDs, limits on the loops)."""
        return dict(self._targets)

    def set_param(self, name: str, value: float) -> bool:
        """Apply one firmware param if this controller reads it; False otherwise."""
        target = self._targets.get(name)
        if target is None:
            return False
        obj, attr = target
        setattr(obj, attr, int(value) if attr in ("thrust_base", "thrust_min") else float(value))
        return True

    def reinitialize(self, state: State) -> None:
        """controllerPidReinitialize: every PID and filter reset to the current state."""
        (x, y, z), (roll, pitch, yaw) = state.position, state.attitude_deg
        self.position.reset(x, y, z)
        self.attitude.reset(roll, pitch, yaw)
        self.attitude_desired_deg[0] = roll
        self.attitude_desired_deg[1] = pitch

    def initialise(self, state: State, setpoint: Setpoint, hover_thrust: float) -> None:
        """Start already flying `setpoint` at `state` (the simulator's airborne start): no reset on
        the first tick, the vz integrator carrying `hover_thrust` (0..65535) as in steady hover."""
        self.reinitialize(state)
        self._previous_modes = setpoint.modes()
        self._modes_of = setpoint
        self.attitude_desired_deg[2] = state.attitude_deg[2]
        vz = self.position.pid_vz
        if vz.ki > 0.0:
            vz.integ = (hover_thrust - self.position.thrust_base) / THRUST_SCALE / vz.ki
        self.actuator_thrust = hover_thrust

    def read_modes(self, setpoint: Setpoint, state: State) -> None:
        """Step (1) of `update`: a setpoint whose modes differ from the last one's resets every PID
        (the modes of one setpoint object are read once)."""
        if setpoint is not self._modes_of:
            self._modes_of = setpoint
            modes = setpoint.modes()
            if modes != self._previous_modes:
                self._previous_modes = modes
                self.reinitialize(state)

    def update(self, control: Control, setpoint: Setpoint, gyro_dps: tuple[float, float, float],
               state: State, tick: int) -> None:
        """One 1 kHz tick; writes `control` (kept between ticks, as the firmware's)."""
        if setpoint is not self._modes_of:
            self.read_modes(setpoint, state)
        att_des = self.attitude_desired_deg
        attitude_tick = tick % ATTITUDE_DIVIDER == 0
        if attitude_tick:
            if setpoint.mode_yaw == _VEL:
                integrate_yaw_rate(att_des, setpoint.attitude_rate_dps[2], state.attitude_deg[2],
                                   self.attitude.yaw_max_delta_deg)
            elif setpoint.mode_yaw == _ABS:
                att_des[2] = setpoint.attitude_deg[2]
            elif setpoint.mode_quat == _ABS:
                raise NotImplementedError("quaternion attitude setpoints are not emulated")
            y = att_des[2]
            if not -180.0 <= y <= 180.0:
                att_des[2] = cap_angle(y)
        if tick % POSITION_DIVIDER == 0:
            self.actuator_thrust, att_des[0], att_des[1] = self.position.update(setpoint, state)
        if attitude_tick:
            if setpoint.mode_z == _DISABLE:
                self.actuator_thrust = setpoint.thrust
            if setpoint.mode_x == _DISABLE or setpoint.mode_y == _DISABLE:
                att_des[0] = setpoint.attitude_deg[0]
                att_des[1] = setpoint.attitude_deg[1]
            roll, pitch, yaw = state.attitude_deg
            rate = self.rate_desired_dps
            ac = self.attitude
            if ac.plain:  # _angle_pids and _rate_pids, written out: the 500 Hz hot path
                rd, pd, yd = att_des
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
                d = pid.prev_measured - yaw
                d = d - 360.0 if d > 180.0 else (d + 360.0 if d < -180.0 else d)
                i = pid.integ + e * dt
                lim = pid.i_limit
                if lim != 0.0:
                    i = lim if i > lim else (-lim if i < -lim else i)
                pid.integ = i
                y_rate = pid.kp * e + pid.kd * (d / dt) + pid.ki * i + pid.kff * yd
                pid.desired, pid.prev_measured = yd, yaw
                if setpoint.mode_roll == _VEL:
                    r_rate = setpoint.attitude_rate_dps[0]
                if setpoint.mode_pitch == _VEL:
                    p_rate = setpoint.attitude_rate_dps[1]
                rate[0], rate[1], rate[2] = r_rate, p_rate, y_rate
                gx, gy, gz = gyro_dps
                gy = -gy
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
            else:
                rate[0], rate[1], rate[2] = _angle_pids(ac, att_des[0], att_des[1], att_des[2], roll, pitch, yaw)
                if setpoint.mode_roll == _VEL:
                    rate[0] = setpoint.attitude_rate_dps[0]
                if setpoint.mode_pitch == _VEL:
                    rate[1] = setpoint.attitude_rate_dps[1]
                gx, gy, gz = gyro_dps
                r_out, p_out, y_out = _rate_pids(ac, rate[0], rate[1], rate[2], gx, -gy, gz)
            # saturate_int16, written out (hot path)
            control.roll = INT16_MAX if r_out > INT16_MAX else (-INT16_MAX if r_out < -INT16_MAX else int(r_out))
            control.pitch = INT16_MAX if p_out > INT16_MAX else (-INT16_MAX if p_out < -INT16_MAX else int(p_out))
            control.yaw = -(INT16_MAX if y_out > INT16_MAX else (-INT16_MAX if y_out < -INT16_MAX else int(y_out)))
        control.thrust = self.actuator_thrust
        if control.thrust == 0.0:
            control.roll = control.pitch = control.yaw = 0
            self.reinitialize(state)
            att_des[2] = state.attitude_deg[2]



def _angle_pids(ac: AttitudeController, roll_d: float, pitch_d: float, yaw_d: float, roll: float,
                pitch: float, yaw: float) -> tuple[float, float, float]:
    """attitudeControllerCorrectAttitudePID: desired angles (deg) → desired rates (deg/s).  For
    PIDs without D filter or output limit (the firmware defaults) pid.c's arithmetic is written out
    here: it runs 1500 times per simulated second."""
    pr, pp, py = ac.pid_roll, ac.pid_pitch, ac.pid_yaw
    if not ac.plain:
        return pr.update(roll_d, roll), pp.update(pitch_d, pitch), py.update(yaw_d, yaw)
    dt = pr.dt
    e = roll_d - roll
    i = pr.integ + e * dt
    lim = pr.i_limit
    if lim != 0.0:
        i = lim if i > lim else (-lim if i < -lim else i)
    pr.integ = i
    out_r = pr.kp * e + pr.kd * ((pr.prev_measured - roll) / dt) + pr.ki * i + pr.kff * roll_d
    pr.desired, pr.prev_measured = roll_d, roll
    dt = pp.dt
    e = pitch_d - pitch
    i = pp.integ + e * dt
    lim = pp.i_limit
    if lim != 0.0:
        i = lim if i > lim else (-lim if i < -lim else i)
    pp.integ = i
    out_p = pp.kp * e + pp.kd * ((pp.prev_measured - pitch) / dt) + pp.ki * i + pp.kff * pitch_d
    pp.desired, pp.prev_measured = pitch_d, pitch
    dt = py.dt
    e = yaw_d - yaw
    e = e - 360.0 if e > 180.0 else (e + 360.0 if e < -180.0 else e)
    d = py.prev_measured - yaw
    d = d - 360.0 if d > 180.0 else (d + 360.0 if d < -180.0 else d)
    i = py.integ + e * dt
    lim = py.i_limit
    if lim != 0.0:
        i = lim if i > lim else (-lim if i < -lim else i)
    py.integ = i
    out_y = py.kp * e + py.kd * (d / dt) + py.ki * i + py.kff * yaw_d
    py.desired, py.prev_measured = yaw_d, yaw
    return out_r, out_p, out_y


def _rate_pids(ac: AttitudeController, roll_d: float, pitch_d: float, yaw_d: float, roll: float,
               pitch: float, yaw: float) -> tuple[float, float, float]:
    """attitudeControllerCorrectRatePID before the int16 saturation: desired rates → outputs
    (pid.c's arithmetic written out, as in `_angle_pids`)."""
    pr, pp, py = ac.pid_roll_rate, ac.pid_pitch_rate, ac.pid_yaw_rate
    if not ac.plain:
        return pr.update(roll_d, roll), pp.update(pitch_d, pitch), py.update(yaw_d, yaw)
    dt = pr.dt
    e = roll_d - roll
    i = pr.integ + e * dt
    lim = pr.i_limit
    if lim != 0.0:
        i = lim if i > lim else (-lim if i < -lim else i)
    pr.integ = i
    out_r = pr.kp * e + pr.kd * ((pr.prev_measured - roll) / dt) + pr.ki * i + pr.kff * roll_d
    pr.desired, pr.prev_measured = roll_d, roll
    dt = pp.dt
    e = pitch_d - pitch
    i = pp.integ + e * dt
    lim = pp.i_limit
    if lim != 0.0:
        i = lim if i > lim else (-lim if i < -lim else i)
    pp.integ = i
    out_p = pp.kp * e + pp.kd * ((pp.prev_measured - pitch) / dt) + pp.ki * i + pp.kff * pitch_d
    pp.desired, pp.prev_measured = pitch_d, pitch
    dt = py.dt
    e = yaw_d - yaw
    i = py.integ + e * dt
    lim = py.i_limit
    if lim != 0.0:
        i = lim if i > lim else (-lim if i < -lim else i)
    py.integ = i
    out_y = py.kp * e + py.kd * ((py.prev_measured - yaw) / dt) + py.ki * i + py.kff * yaw_d
    py.desired, py.prev_measured = yaw_d, yaw
    return out_r, out_p, out_y
