"""What the official Crazyflie client (cfclient) asks a Crazyflie for, beyond the firmware emulation.

cfclient 2026.8.1 indexes `param.values["deck"][...]` in its flight tab (a KeyError without it),
starts log blocks with `sys.canfly`, `controller.*`, `posCtl.target*` and `gyro.*` (its flight tab
and its default PID-tuning log configurations), reads `firmware.*` and `imu_sensors.*` in its about
box, and writes a few params from buttons.  The list was read once from cfclient's source and is
kept as test data (`tests/data/cfclient_2026.8.1_needs.json`).

`ClientCompatBackend` wraps the firmware backend the protocol layer talks to (the
`FirmwareEmulator`) and adds exactly those names, without touching the emulator:

* params: `deck.*` are read-only presence flags, all 0 except `deck.bcFlow2` = 1 (see
  POSITIONING_DECK); the other added params are kept here and change nothing in the simulation
  (a light, a console dump, a self-test: there is nothing to light or test).
* log variables: `sys.canfly`, `sys.isFlying`, `sys.isTumbled` from the supervisor's bits (as the
  firmware derives them); `posCtl.targetX/Y/Z` = the position controller's target
  (`ctrltarget.*`); `controller.*` (the attitude and rate setpoints), `gyro.*` and
  `posCtl.targetVX/VY/VZ` are the emulator's own log variables (served from it as they are); a
  backend that lacks one reads NaN here: a plot shows a gap, never a made-up number.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from lander_hil.firmware.params import PARAMS, ParamSpec

#: The deck a positioning-capable Crazyflie reports.  cfclient enables its command-based flight
#: (take off, land, move buttons through the high-level commander) only with one of Flow, Flow v2,
#: Lighthouse, Loco.  The simulated drone always has a position (its estimator is fed by the
#: simulated mocap, or by the client's extpose); Flow v2 is the one whose flag makes cfclient
#: start nothing else (no Lighthouse or Loco tab traffic).  No flow sensor is simulated.
POSITIONING_DECK = "bcFlow2"

#: Deck presence flags cfclient reads (uint8, read-only on a real drone).
DECK_FLAGS = ("bcFlow", "bcFlow2", "bcZRanger", "bcZRanger2", "bcLighthouse4", "bcLoco", "bcDWM1000",
              "bcLedRing", "bcColorLedBot", "bcColorLedTop")


def _flag(group: str, name: str, doc: str, default: int = 0, read_only: bool = False) -> ParamSpec:
    return ParamSpec(group, name, "uint8", default, 0, 255, doc, read_only=read_only)


#: Params cfclient reads or writes that the firmware table (firmware/params.py) does not model.
CLIENT_PARAMS: tuple[ParamSpec, ...] = (
    *(_flag("deck", d, f"1 when a {d[2:]} deck is attached (simulator: "
                       + ("reported, see client_compat.POSITIONING_DECK)" if d == POSITIONING_DECK else "none)"),
            default=1 if d == POSITIONING_DECK else 0, read_only=True) for d in DECK_FLAGS),
    _flag("flightmode", "althold", "cfclient's altitude-hold switch (no effect in the simulator)"),
    _flag("imu_sensors", "BMP388", "1: the barometer is present", default=1, read_only=True),
    _flag("firmware", "modified", "1 when built from a modified tree (the simulator: 0)", read_only=True),
    ParamSpec("firmware", "revision0", "uint32", 0, 0, 2**32 - 1, "firmware git revision, low word",
              read_only=True),
    ParamSpec("firmware", "revision1", "uint16", 0, 0, 2**16 - 1, "firmware git revision, high word",
              read_only=True),
    _flag("ring", "effect", "LED-ring effect (no LED ring in the simulator)"),
    _flag("ring", "neffect", "number of LED-ring effects", default=0, read_only=True),
    _flag("ring", "headlightEnable", "LED-ring headlight (no LED ring in the simulator)"),
    _flag("system", "taskDump", "write 1: print the task list on the console (nothing in the simulator)"),
    _flag("system", "storageStats", "write 1: print storage statistics (nothing in the simulator)"),
    _flag("health", "startPropTest", "write 1: propeller test (not simulated)"),
    _flag("health", "startBatTest", "write 1: battery test (not simulated)"),
)

#: Log variables cfclient starts log blocks with, and their firmware types.
CLIENT_LOG_VARIABLES: dict[str, str] = {
    "sys.canfly": "uint8", "sys.isFlying": "uint8", "sys.isTumbled": "uint8",
    **{f"controller.{n}": "float" for n in ("roll", "pitch", "yaw", "rollRate", "pitchRate", "yawRate")},
    **{f"gyro.{a}": "float" for a in "xyz"},
    **{f"posCtl.target{n}": "float" for n in ("X", "Y", "Z", "VX", "VY", "VZ")},
}

#: supervisor.info bits behind the sys.* flags (crtp.md §7).
_SUPERVISOR_BIT = {"sys.canfly": 3, "sys.isFlying": 4, "sys.isTumbled": 5}
#: Added log variables that are another name for one the emulator logs.
_ALIASES = {"posCtl.targetX": "ctrltarget.x", "posCtl.targetY": "ctrltarget.y", "posCtl.targetZ": "ctrltarget.z"}


class ClientCompatBackend:
    """A firmware backend with cfclient's extra params and log variables (see the module docstring).

    Everything else is the wrapped backend's: commands, its params, its log variables.
    """

    def __init__(self, backend: Any) -> None:
        self._backend = backend
        own = dict(backend.LOG_VARIABLES)
        self.LOG_VARIABLES: Mapping[str, str] = {**own, **{k: v for k, v in CLIENT_LOG_VARIABLES.items()
                                                           if k not in own}}
        self.extra_params: dict[str, ParamSpec] = {s.full_name: s for s in CLIENT_PARAMS if s.full_name not in PARAMS}
        self._extra_values: dict[str, float | int] = {n: int(s.default) if s.is_integer else float(s.default)
                                                      for n, s in self.extra_params.items()}

    @property
    def param_specs(self) -> list[ParamSpec]:
        """The param table served: the firmware table, then the client's additions."""
        return [*PARAMS.values(), *self.extra_params.values()]

    def __getattr__(self, name: str) -> Any:          # commands etc.: the emulator's own
        return getattr(self._backend, name)

    def get_param(self, name: str) -> float | int:
        if name in self._extra_values:
            return self._extra_values[name]
        return self._backend.get_param(name)

    def set_param(self, name: str, value: Any) -> float | int:
        spec = self.extra_params.get(name)
        if spec is None:
            return self._backend.set_param(name, value)
        if spec.read_only:
            raise ValueError(f"{name} is read-only")
        v = float(value)
        if not math.isfinite(v) or not spec.minimum <= v <= spec.maximum:
            raise ValueError(f"{name}={value!r} is outside [{spec.minimum:g}, {spec.maximum:g}]")
        self._extra_values[name] = int(v) if spec.is_integer else v
        return self._extra_values[name]

    def log_value(self, name: str) -> float:
        if name in self._backend.LOG_VARIABLES:
            return self._backend.log_value(name)
        bit = _SUPERVISOR_BIT.get(name)
        if bit is not None:
            return float(int(self._backend.log_value("supervisor.info")) >> bit & 1)
        alias = _ALIASES.get(name)
        if alias is not None and alias in self._backend.LOG_VARIABLES:
            return self._backend.log_value(alias)
        if name in CLIENT_LOG_VARIABLES:
            return math.nan                      # not modelled by this backend: a gap, not a number
        raise KeyError(name)
