"""The firmware's OWN controller in the loop: controllerPid and power distribution from the
`cffirmware` Python bindings (built from bitcraze/crazyflie-firmware by tools/build_cffirmware.sh),
behind the same interface as `controller_pid.ControllerPid` (`--firmware cffirmware`).

Nothing of the firmware is in this package: the bindings are imported at run time where a user
built and installed them.  The C controller keeps its state in file-static variables, so one
process has ONE such controller: a new `CffirmwareControllerPid` resets it (a null setpoint makes
controllerPid re-initialise every PID and filter) and takes it over; the previous one must not be
used again.  Gains are written into the C PID objects through the shared object's symbol table;
the velocity and angle limits (posCtlPid.rLimit, xVelMax, ...) are compile-time constants there,
so a value other than the default is refused.
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
from typing import Mapping

from lander_hil.sim.onboard.controller_pid import ControllerPid
from lander_hil.sim.onboard.types import Control, Setpoint, State

BUILD_HINT = ("build the firmware's Python bindings with `bash tools/build_cffirmware.sh` "
              "(README: 'Real firmware in the loop') and run with that venv, or put the firmware's "
              "build/ folder on PYTHONPATH")

#: PidObject (pid.h): float fields in order, then lpf2pData (7 floats) and a bool → 96 bytes
_PID_FIELDS = ("desired", "error", "prevMeasured", "integ", "deriv", "kp", "ki", "kd", "kff", "outP",
               "outI", "outD", "outFF", "iLimit", "outputLimit", "dt")
_PID_SIZE = 96
#: position_controller_pid.c's struct this_s: six pidAxis_s {PidObject; mode; setpoint; output}
_AXIS_SIZE = _PID_SIZE + 12
_AXIS_ORDER = ("vx", "vy", "vz", "x", "y", "z")
_THRUST_BASE_OFFSET = 6 * _AXIS_SIZE


class CffirmwareUnavailable(RuntimeError):
    """`--firmware cffirmware` asked for where the bindings are not importable."""


def load_cffirmware():
    """The `cffirmware` module, or CffirmwareUnavailable saying how to build it."""
    try:
        import cffirmware  # type: ignore[import-not-found]
    except ImportError as exc:
        raise CffirmwareUnavailable(f"--firmware cffirmware: the cffirmware module is not importable ({exc}); "
                                    f"{BUILD_HINT}") from None
    return cffirmware


class _Symbols:
    """Addresses of the shared object's symbols (static ones included, from `nm`)."""

    def __init__(self, cff) -> None:
        so = cff._cffirmware.__file__
        lib = ctypes.CDLL(so)
        try:
            out = subprocess.run(["nm", so], check=True, capture_output=True, text=True).stdout
        except (OSError, subprocess.CalledProcessError) as exc:
            raise CffirmwareUnavailable(f"cannot read the symbols of {so} with nm ({exc}); install binutils") from None
        offsets: dict[str, int] = {}
        for line in out.splitlines():
            parts = line.split()
            if len(parts) == 3:
                offsets.setdefault(parts[2], int(parts[0], 16))
        self.base = ctypes.cast(lib.pidRoll, ctypes.c_void_p).value - offsets["pidRoll"]
        self.offsets = offsets

    def address(self, name: str) -> int:
        return self.base + self.offsets[name]


class _PidView:
    """Read/write access to one C PidObject's floats."""

    def __init__(self, address: int) -> None:
        self.floats = (ctypes.c_float * len(_PID_FIELDS)).from_address(address)

    def set(self, field: str, value: float) -> None:
        self.floats[_PID_FIELDS.index(field)] = value

    def get(self, field: str) -> float:
        return self.floats[_PID_FIELDS.index(field)]


class CffirmwareControllerPid:
    """controllerPid + powerDistribution + powerDistributionCap of the firmware's C code."""

    def __init__(self, params: Mapping[str, float] | None = None) -> None:
        cff = load_cffirmware()
        self._cff = cff
        cff.controllerPidInit()
        sym = _Symbols(cff)
        self._attitude_desired = (ctypes.c_float * 3).from_address(sym.address("attitudeDesired") + 4)
        self._rate_desired = (ctypes.c_float * 3).from_address(sym.address("rateDesired") + 4)
        self._actuator_thrust = ctypes.c_float.from_address(sym.address("actuatorThrust"))
        this = sym.address("this")
        pids = {f"pos_{a}": _PidView(this + i * _AXIS_SIZE) for i, a in enumerate(_AXIS_ORDER)}
        for axis in ("roll", "pitch", "yaw"):
            pids[f"att_{axis}"] = _PidView(sym.address(f"pid{axis.capitalize()}"))
            pids[f"rate_{axis}"] = _PidView(sym.address(f"pid{axis.capitalize()}Rate"))
        self._thrust_base = ctypes.c_uint16.from_address(this + _THRUST_BASE_OFFSET)
        self._thrust_min = ctypes.c_uint16.from_address(this + _THRUST_BASE_OFFSET + 2)
        self._gains: dict[str, tuple[_PidView, str]] = {}
        for axis in "xyz":
            for g in "pid":
                self._gains[f"posCtlPid.{axis}K{g}"] = (pids[f"pos_{axis}"], f"k{g}")
                self._gains[f"velCtlPid.v{axis}K{g}"] = (pids[f"pos_v{axis}"], f"k{g}")
            self._gains[f"posCtlPid.{axis}Kff"] = (pids[f"pos_{axis}"], "kff")
            self._gains[f"velCtlPid.v{axis}KFF"] = (pids[f"pos_v{axis}"], "kff")
        for axis in ("roll", "pitch", "yaw"):
            for g in ("p", "i", "d", "ff"):
                self._gains[f"pid_attitude.{axis}_k{g}"] = (pids[f"att_{axis}"], f"k{g}")
                self._gains[f"pid_rate.{axis}_k{g}"] = (pids[f"rate_{axis}"], f"k{g}")
        # the limits are constants folded into the C code: only their defaults can be "set"
        reference = ControllerPid()
        self._fixed = {name: float(getattr(obj, attr)) for name, (obj, attr) in reference.param_targets().items()
                       if name not in self._gains and name not in ("posCtlPid.thrustBase", "posCtlPid.thrustMin")}
        self._c_control = cff.control_t()
        self._c_setpoint = cff.setpoint_t()
        self._c_sensors = cff.sensorData_t()
        self._c_state = cff.state_t()
        self._uncapped = cff.motors_thrust_uncapped_t()
        self._capped = cff.motors_thrust_pwm_t()
        self._modes: tuple[int, ...] | None = None
        self.motors = (0, 0, 0, 0)
        if params:
            for name, value in params.items():
                if name in self.param_names and not self.set_param(name, value):
                    raise ValueError(f"param {name} = {value} cannot be applied to the cffirmware build: it is a "
                                     f"compile-time constant there ({self._fixed[name]:g})")
        # take the C controller over from whoever had it: a null setpoint on an attitude tick sets
        # the thrust to 0, which re-initialises every PID and filter
        self.update(Control(), Setpoint(), (0.0, 0.0, 0.0), State(), 2)
        for i in range(3):
            self._rate_desired[i] = 0.0

    @property
    def param_names(self) -> frozenset[str]:
        return frozenset(self._gains) | frozenset(self._fixed) | {"posCtlPid.thrustBase", "posCtlPid.thrustMin"}

    def set_param(self, name: str, value: float) -> bool:
        """Write a gain (or thrustBase/thrustMin) into the C controller; False for a fixed limit
        set to anything but its compiled value."""
        if name in self._gains:
            view, field = self._gains[name]
            view.set(field, float(value))
            return True
        if name == "posCtlPid.thrustBase":
            self._thrust_base.value = int(value)
            return True
        if name == "posCtlPid.thrustMin":
            self._thrust_min.value = int(value)
            return True
        if name in self._fixed:
            if abs(float(value) - self._fixed[name]) > 1e-6:
                print(f"warning: --firmware cffirmware: {name} is compiled into the firmware as "
                      f"{self._fixed[name]:g}; {value} not applied", file=sys.stderr)
                return False
            return True
        return False

    @property
    def attitude_desired_deg(self) -> list[float]:
        return list(self._attitude_desired)

    @property
    def rate_desired_dps(self) -> list[float]:
        return list(self._rate_desired)

    @property
    def actuator_thrust(self) -> float:
        return self._actuator_thrust.value

    def initialise(self, state: State, setpoint: Setpoint, hover_thrust: float) -> None:
        """Already flying `setpoint`: one tick to take the mode, then the vz integrator carrying the hover thrust."""
        self.update(Control(), setpoint, (0.0, 0.0, 0.0), state, 1)
        vz, _ = self._gains["velCtlPid.vzKi"]
        ki = vz.get("ki")
        if ki > 0.0:
            vz.set("integ", (hover_thrust - self._thrust_base.value) / 1000.0 / ki)
        self._actuator_thrust.value = hover_thrust

    def update(self, control: Control, setpoint: Setpoint, gyro_dps: tuple[float, float, float],
               state: State, tick: int) -> None:
        """One 1 kHz tick of the C controller; fills `control` and `self.motors` (capped)."""
        c = self._c_setpoint
        modes = setpoint.modes()
        if modes != self._modes:
            m = c.mode
            m.x, m.y, m.z, m.roll, m.pitch, m.yaw, m.quat = (int(v) for v in modes)
            self._modes = modes
        c.position.x, c.position.y, c.position.z = setpoint.position
        c.velocity.x, c.velocity.y, c.velocity.z = setpoint.velocity
        c.velocity_body = setpoint.velocity_body
        c.attitude.roll, c.attitude.pitch, c.attitude.yaw = setpoint.attitude_deg
        c.attitudeRate.roll, c.attitudeRate.pitch, c.attitudeRate.yaw = setpoint.attitude_rate_dps
        c.thrust = setpoint.thrust
        s = self._c_state
        s.position.x, s.position.y, s.position.z = state.position
        s.velocity.x, s.velocity.y, s.velocity.z = state.velocity
        s.attitude.roll, s.attitude.pitch, s.attitude.yaw = state.attitude_deg
        g = self._c_sensors.gyro
        g.x, g.y, g.z = gyro_dps
        cc = self._c_control
        self._cff.controllerPid(cc, c, self._c_sensors, s, tick)
        control.thrust, control.roll, control.pitch, control.yaw = cc.thrust, cc.roll, cc.pitch, cc.yaw
        self._cff.powerDistribution(cc, self._uncapped)
        self._cff.powerDistributionCap(self._uncapped, self._capped)
        m = self._capped.motors
        self.motors = (m.m1, m.m2, m.m3, m.m4)
