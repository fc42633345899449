"""The Crazyflie firmware parameters this project knows: one table, one source of truth.

The same table is used by the onboard-firmware emulation (its gains and switches), by the
simulated Crazyflie's CRTP param TOC (names, types, read/write), and by the `firmware_params/*.yaml`
validator that applies a set to a real or simulated drone.  Defaults are the CF2.x platform
defaults of `bitcraze/crazyflie-firmware` at 2a18fc29 (see `shared/reference/crazyflie-facts.md`
§4); names are the firmware's `PARAM_GROUP_START(group)` / `PARAM_ADD(type, name, ...)` names.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Mapping

if TYPE_CHECKING:
    from pathlib import Path

#: CRTP param type byte (low nibble layout of the firmware's PARAM_* type) per type name,
#: with the `struct` format and the integer range.  Read-only params set bit 0x40 in the TOC.
PARAM_TYPES: dict[str, tuple[int, str, float, float]] = {
    "int8": (0x00, "<b", -(2**7), 2**7 - 1),
    "int16": (0x01, "<h", -(2**15), 2**15 - 1),
    "int32": (0x02, "<i", -(2**31), 2**31 - 1),
    "uint8": (0x08, "<B", 0, 2**8 - 1),
    "uint16": (0x09, "<H", 0, 2**16 - 1),
    "uint32": (0x0A, "<I", 0, 2**32 - 1),
    "float": (0x06, "<f", -3.4e38, 3.4e38),
}


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One firmware parameter: `group.name`, its firmware type, default and accepted range."""

    group: str
    name: str
    type: str
    default: float
    minimum: float
    maximum: float
    doc: str
    read_only: bool = False

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def is_integer(self) -> bool:
        return self.type != "float"


def _gains(group: str, prefix_fmt: str, axes: Mapping[str, tuple[float, float, float]],
           kff_name: str, what: str) -> list[ParamSpec]:
    specs: list[ParamSpec] = []
    for axis, (kp, ki, kd) in axes.items():
        p = prefix_fmt.format(axis=axis)
        specs += [
            ParamSpec(group, f"{p}Kp" if "_" not in p else f"{p}kp", "float", kp, 0.0, 1e4,
                      f"{what} {axis} proportional gain"),
            ParamSpec(group, f"{p}Ki" if "_" not in p else f"{p}ki", "float", ki, 0.0, 1e4,
                      f"{what} {axis} integral gain"),
            ParamSpec(group, f"{p}Kd" if "_" not in p else f"{p}kd", "float", kd, 0.0, 1e4,
                      f"{what} {axis} derivative gain"),
            ParamSpec(group, f"{p}{kff_name}", "float", 0.0, 0.0, 1e4,
                      f"{what} {axis} feed-forward gain"),
        ]
    return specs


def _build_table() -> dict[str, ParamSpec]:
    specs: list[ParamSpec] = [
        ParamSpec("stabilizer", "estimator", "uint8", 0, 0, 3,
                  "state estimator: 0 auto (complementary), 1 complementary, 2 Kalman"),
        ParamSpec("stabilizer", "controller", "uint8", 0, 0, 4,
                  "controller: 0 auto (PID), 1 PID, 2 Mellinger, 3 INDI, 4 Brescianini "
                  "(the simulated drone flies PID for every value)"),
        ParamSpec("stabilizer", "stop", "uint8", 0, 0, 1, "1 stops the motors at once"),
        ParamSpec("commander", "enHighLevel", "uint8", 0, 0, 1,
                  "1 enables the high-level commander (takeoff/land/go_to)"),
        ParamSpec("kalman", "resetEstimation", "uint8", 0, 0, 1,
                  "write 1 to reset the Kalman filter; it reads back 0 once done"),
        ParamSpec("locSrv", "extPosStdDev", "float", 0.01, 1e-6, 10.0,
                  "standard deviation (m) assumed for external position measurements"),
        ParamSpec("locSrv", "extQuatStdDev", "float", 4.5e-3, 1e-6, 10.0,
                  "standard deviation assumed for external quaternion measurements"),
        ParamSpec("posCtlPid", "thrustBase", "uint16", 36000, 0, 65535,
                  "hover thrust offset (16-bit PWM units)"),
        ParamSpec("posCtlPid", "thrustMin", "uint16", 20000, 0, 65535,
                  "lowest thrust the position controller commands (16-bit PWM units)"),
        ParamSpec("posCtlPid", "rLimit", "float", 20.0, 0.0, 90.0, "roll limit (deg)"),
        ParamSpec("posCtlPid", "pLimit", "float", 20.0, 0.0, 90.0, "pitch limit (deg)"),
        ParamSpec("posCtlPid", "xVelMax", "float", 1.0, 0.0, 10.0, "x velocity limit (m/s)"),
        ParamSpec("posCtlPid", "yVelMax", "float", 1.0, 0.0, 10.0, "y velocity limit (m/s)"),
        ParamSpec("posCtlPid", "zVelMax", "float", 1.0, 0.0, 10.0, "z velocity limit (m/s)"),
    ]
    specs += _gains("posCtlPid", "{axis}", {"x": (2.0, 0.0, 0.0), "y": (2.0, 0.0, 0.0),
                                            "z": (2.0, 0.5, 0.0)}, "Kff", "position PID")
    specs += _gains("velCtlPid", "v{axis}", {"x": (25.0, 1.0, 0.0), "y": (25.0, 1.0, 0.0),
                                             "z": (25.0, 15.0, 0.0)}, "KFF", "velocity PID")
    specs += _gains("pid_attitude", "{axis}_", {"roll": (6.0, 3.0, 0.0), "pitch": (6.0, 3.0, 0.0),
                                                "yaw": (6.0, 1.0, 0.35)}, "kff", "attitude PID")
    specs += _gains("pid_rate", "{axis}_", {"roll": (250.0, 500.0, 2.5),
                                            "pitch": (250.0, 500.0, 2.5),
                                            "yaw": (120.0, 16.7, 0.0)}, "kff", "rate PID")
    return {s.full_name: s for s in specs}


#: Every known parameter by `group.name`, in TOC order.
PARAMS: dict[str, ParamSpec] = _build_table()


class ParamError(ValueError):
    """A parameter name, type or value that must not reach a drone."""


def lookup(full_name: str) -> ParamSpec:
    """Return the spec of `group.name`, or raise a ParamError that names the closest real names."""
    spec = PARAMS.get(full_name)
    if spec is None:
        close = difflib.get_close_matches(full_name, PARAMS.keys(), n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ParamError(f"unknown firmware parameter {full_name!r}{hint}")
    return spec


def check_value(full_name: str, value: object) -> float | int:
    """Validate one value for a parameter and return it coerced to the firmware type.

    Refuses booleans for float params, non-integers for integer params, NaN/Inf and anything
    outside the documented range, so nothing bad is ever written to a drone.
    """
    spec = lookup(full_name)
    if spec.read_only:
        raise ParamError(f"{full_name} is read-only on the drone")
    if isinstance(value, bool):
        value = int(value)
    if not isinstance(value, (int, float)):
        raise ParamError(f"{full_name} takes a number ({spec.type}), got {value!r}")
    if not math.isfinite(float(value)):
        raise ParamError(f"{full_name} must be finite, got {value!r}")
    if spec.is_integer:
        if float(value) != int(value):
            raise ParamError(f"{full_name} is {spec.type}: it takes a whole number, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    if not spec.minimum <= value <= spec.maximum:
        raise ParamError(f"{full_name}={value!r} is outside its range "
                         f"[{spec.minimum:g}, {spec.maximum:g}] ({spec.doc})")
    return value


def check_set(values: Mapping[str, object]) -> dict[str, float | int]:
    """Validate a whole parameter set before any of it is written; all errors in one message."""
    from lander_hil.config.yaml_file import clip

    problems: list[str] = []
    checked: dict[str, float | int] = {}
    for name, value in values.items():
        if not isinstance(name, str):
            problems.append(f"parameter name {clip(name)} is not text: write it as group.name, e.g. posCtlPid.xKp")
            continue
        try:
            checked[name] = check_value(name, value)
        except ParamError as exc:
            problems.append(str(exc))
    if problems:
        raise ParamError("; ".join(problems))
    return checked


def defaults(names: Iterable[str] | None = None) -> dict[str, float | int]:
    """Default values (the firmware's), for all params or the named ones."""
    chosen = PARAMS.keys() if names is None else names
    return {n: (int(PARAMS[n].default) if PARAMS[n].is_integer else float(PARAMS[n].default))
            for n in chosen}


#: The shipped folder (lander_hil/shipped.py) that holds the parameter sets.
PARAMS_FOLDER = "firmware_params"


def resolve_param_file(name_or_path: str) -> "Path":
    """A parameter file by path, or a shipped set by name (`mocap_pid_kalman`,
    `firmware_params/mocap_pid_kalman.yaml`) wherever lander-hil is installed; else ParamError."""
    from lander_hil.config.yaml_file import clip
    from lander_hil.shipped import resolve_user_or_shipped, shipped_names

    found = resolve_user_or_shipped(PARAMS_FOLDER, name_or_path)
    if found is None:
        raise ParamError(f"no parameter file {clip(name_or_path)}; shipped sets: "
                         + ", ".join(shipped_names(PARAMS_FOLDER)))
    return found


def load_param_file(path: str) -> dict[str, float | int]:
    """Read a `firmware_params/*.yaml` set (`params: {group.name: value}`) and validate it all.

    `path` may also name a shipped set (`resolve_param_file`).  The file may also carry a
    `description:` string; any other top-level key is an error.
    """
    from lander_hil.config.yaml_file import YamlFileError, clip, load_yaml_file

    resolved = resolve_param_file(path)
    try:
        doc = load_yaml_file(resolved, "parameter file")
    except YamlFileError as exc:
        raise ParamError(str(exc)) from None
    path = str(resolved)
    if not isinstance(doc, dict) or not isinstance(doc.get("params"), dict):
        raise ParamError(f"{path}: expected a mapping with a 'params:' mapping of group.name: value")
    extra = set(doc) - {"params", "description"}
    if extra:
        raise ParamError(f"{path}: unknown top-level key(s) {clip(sorted(map(str, extra)))}; "
                         "allowed: 'description', 'params'")
    try:
        return check_set(doc["params"])
    except ParamError as exc:
        raise ParamError(f"{path}: {exc}") from None
