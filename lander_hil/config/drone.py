"""Drone models as data (`drones/*.yaml`): one validated schema for the simulated airframe.

A drone file holds everything physical the simulator needs about one airframe: mass, inertia,
arm and propeller geometry, how the firmware's four motor commands (0..65535) become rotor speed
and force (the thrust map), the motor time constants (spin-up and spin-down apart), rotor drag,
ground effect and the battery.  Every value names where it comes from under `sources:`; a file
without a source for a value is refused, so a model can always be traced back to a measurement,
a publication or an identification flight (`lander-hil identify`).

Two thrust maps, the two ways the Crazyflie firmware drives its motors:

* `pwm_rpm_quadratic` (CF2.0, no battery compensation): the command is a PWM duty; the motor
  turns at rpm = a·pwm + b (0 when the command is 0), scaled by vbat / `voltage_reference_v` when
  that is given (the sag of an uncompensated motor), and each rotor pushes
  thrust_n_per_rpm·rpm + thrust_n_per_rpm2·rpm².
* `force_linear` (CF2.1 builds, CONFIG_ENABLE_THRUST_BAT_COMPENSATED): the command is a per-motor
  force, command/65535 × `max_force_per_motor_n`; the firmware's battery compensation delivers it
  while the battery can (the motor at full duty gives max force × (vbat / `full_force_min_v`)²,
  so below that voltage the force saturates there).  The rotor speed follows from the thrust curve.

Errors name the key path and what is allowed, as the flight files' do::

    drones/x.yaml: thrust_map.kind: 'pwm' is not allowed; allowed values: 'pwm_rpm_quadratic', ...
    drones/x.yaml: sources: no source for mass_kg

`shipped_drone_path(name)` finds a shipped model by name wherever lander-hil is installed, through
`lander_hil/shipped.py` (the top-level `drones/` of a checkout, package data `lander_hil.drones` in
a wheel), as the shipped flights and parameter sets are found.  Files are read with
`config/yaml_file.py` (UTF-8, no YAML aliases, not empty).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any, Literal, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from lander_hil.config.yaml_file import YamlFileError, load_yaml_file
from lander_hil.shipped import find_shipped, shipped_names

#: The drone every command uses when none is named (the published CF2 constants).
DEFAULT_DRONE = "cf2"
#: Schema version written by `lander-hil identify` and accepted by the loader.
DRONE_SCHEMA_VERSION = 1
#: The shipped folder (lander_hil/shipped.py) that holds the drone models.
DRONES_FOLDER = "drones"
#: `--help` text of every command's `--drone`.
DRONE_ARG_HELP = ("simulated drone model: a shipped name (cf2, cf21_mocap) or a drones/*.yaml file "
                  "(default: the flight file's drone.model, else cf2)")


class DroneConfigError(ValueError):
    """A drone file that cannot be used: missing, unreadable, not YAML, or against the schema."""


def shipped_drone_path(name: str) -> Path | None:
    """Path of the shipped drone model `name` (`cf2` -> drones/cf2.yaml, the checkout's or the
    installed package data's), or None: the one place that knows where the shipped models are."""
    return find_shipped(DRONES_FOLDER, name)


def shipped_drone_names() -> list[str]:
    """Names of the shipped drone models."""
    return shipped_names(DRONES_FOLDER)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _pos(desc: str) -> Any:
    return Field(gt=0.0, allow_inf_nan=False, description=desc)


class PwmRpmThrustMap(_Section):
    """CF2.0: the command is a PWM duty, rpm = a·pwm + b; no battery compensation."""

    kind: Literal["pwm_rpm_quadratic"]
    pwm_to_rpm: tuple[float, float] = Field(description="rpm = a * pwm + b for pwm 1..65535 (0 -> 0 rpm)")
    voltage_reference_v: float | None = Field(
        None, gt=2.5, le=5.0,
        description="battery voltage at which pwm_to_rpm was measured; rpm scales with vbat/this "
                    "(null: the map does not depend on the battery)")

    @model_validator(mode="after")
    def _slope(self) -> "PwmRpmThrustMap":
        a, b = self.pwm_to_rpm
        if not (math.isfinite(a) and math.isfinite(b) and a > 0.0 and a * 65535.0 + b > 0.0):
            raise ValueError(f"pwm_to_rpm must be [a > 0, b] with a positive rpm at full command, got {[a, b]}")
        return self


class ForceLinearThrustMap(_Section):
    """CF2.1 battery-compensated build: the command is a per-motor force."""

    kind: Literal["force_linear"]
    max_force_per_motor_n: float = Field(gt=0.0, le=2.0, allow_inf_nan=False,
                                         description="force of one motor at command 65535 (N)")
    full_force_min_v: float | None = Field(
        None, gt=2.5, le=5.0,
        description="lowest battery voltage (V) at which full force is still delivered; below it "
                    "the force saturates at max force x (vbat/this)^2 (null: never)")


ThrustMap = Union[PwmRpmThrustMap, ForceLinearThrustMap]


class MotorTimeConstants(_Section):
    """First-order motor lag on rotor speed; spin-up and spin-down may differ."""

    spin_up_s: float = Field(gt=0.0, le=1.0, allow_inf_nan=False)
    spin_down_s: float = Field(gt=0.0, le=1.0, allow_inf_nan=False)


class RotorDrag(_Section):
    """Rotor (blade-flapping / induced) drag: F_body = -coeff * sum(rotor omega, rad/s) * v_body."""

    xy: float = Field(ge=0.0, le=1e-4, allow_inf_nan=False, description="N per (m/s * rad/s), body x and y")
    z: float = Field(ge=0.0, le=1e-4, allow_inf_nan=False, description="N per (m/s * rad/s), body z")


class Battery(_Section):
    capacity_mah: float = Field(gt=10.0, le=100000.0, allow_inf_nan=False)


#: The physical fields of a drone file: each needs an entry under `sources:`.
PHYSICAL_FIELDS = ("mass_kg", "inertia_kgm2", "arm_m", "prop_offset_m", "prop_radius_m", "thrust_map",
                   "thrust_n_per_rpm2", "thrust_n_per_rpm", "torque_nm_per_rpm2", "motor_time_constant",
                   "rotor_drag", "ground_effect_coeff", "battery")


class DroneConfig(_Section):
    """One airframe.  SI units; rpm = revolutions per minute."""

    schema_version: Literal[1] = DRONE_SCHEMA_VERSION
    name: str = Field(min_length=1)
    description: str = ""
    mass_kg: float = Field(gt=0.005, le=2.0, allow_inf_nan=False, description="take-off mass with battery and markers")
    inertia_kgm2: tuple[float, float, float] = Field(description="diagonal inertia ixx, iyy, izz (kg m^2)")
    arm_m: float = Field(gt=0.0, le=0.5, allow_inf_nan=False, description="centre to motor axis (m)")
    prop_offset_m: float = Field(gt=0.0, le=0.5, allow_inf_nan=False,
                                 description="|x| = |y| of each rotor in the X configuration (m)")
    prop_radius_m: float = Field(gt=0.0, le=0.5, allow_inf_nan=False)
    thrust_map: ThrustMap = Field(discriminator="kind")
    thrust_n_per_rpm2: float = Field(gt=0.0, le=1e-6, allow_inf_nan=False,
                                     description="rotor thrust = thrust_n_per_rpm * rpm + this * rpm^2 (N)")
    thrust_n_per_rpm: float = Field(0.0, ge=-1e-4, le=1e-4, allow_inf_nan=False)
    torque_nm_per_rpm2: float = Field(gt=0.0, le=1e-8, allow_inf_nan=False,
                                      description="rotor yaw (drag) torque = this * rpm^2 (N m)")
    motor_time_constant: MotorTimeConstants
    rotor_drag: RotorDrag
    ground_effect_coeff: float = Field(ge=0.0, le=100.0, allow_inf_nan=False,
                                       description="extra thrust per rotor = thrust * coeff * (r / 4h)^2")
    battery: Battery
    sources: dict[str, str] = Field(description="where each physical value comes from")

    @model_validator(mode="after")
    def _checks(self) -> "DroneConfig":
        if not all(math.isfinite(v) and 0.0 < v < 1e-2 for v in self.inertia_kgm2):
            raise ValueError(f"inertia_kgm2 must be three positive values below 1e-2 kg m^2, got {list(self.inertia_kgm2)}")
        missing = [f for f in PHYSICAL_FIELDS if not str(self.sources.get(f, "")).strip()]
        if missing:
            raise ValueError(f"sources: no source for {', '.join(missing)} (every value must say where it comes from)")
        unknown = sorted(set(self.sources) - set(PHYSICAL_FIELDS))
        if unknown:
            raise ValueError(f"sources: {', '.join(unknown)} name no value of the model; known: {', '.join(PHYSICAL_FIELDS)}")
        if 2.0 * self.thrust_n_per_rpm2 * 2000.0 + self.thrust_n_per_rpm <= 0.0:
            raise ValueError("the thrust curve must rise with rotor speed above 2000 rpm")
        return self


def _describe(err: dict[str, Any]) -> str:
    loc = tuple(p for p in err["loc"] if p not in ("pwm_rpm_quadratic", "force_linear"))
    where = ".".join(str(p) for p in loc) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        return f"{where}: unknown key"
    if kind == "missing":
        return f"{where}: required key missing"
    if kind == "union_tag_invalid":
        where += "." + str(err.get("ctx", {}).get("discriminator", "kind")).strip("'")
    if kind in ("literal_error", "union_tag_invalid"):
        expected = err.get("ctx", {}).get("expected", "") or err.get("ctx", {}).get("expected_tags", "")
        got = err["input"] if kind == "literal_error" else err.get("ctx", {}).get("tag")
        return f"{where}: {got!r} is not allowed; allowed values: {expected}"
    msg = err["msg"].removeprefix("Value error, ")
    return f"{where}: {msg} (got {err.get('input')!r})" if kind != "value_error" or loc else f"{msg}"


def parse_drone(doc: Any, source: str = "<drone>") -> DroneConfig:
    """Validate a loaded YAML document; errors name `source` and each key path."""
    if not isinstance(doc, dict):
        raise DroneConfigError(f"{source}: a drone file must be a YAML mapping, got {type(doc).__name__}")
    try:
        return DroneConfig.model_validate(doc)
    except ValidationError as exc:
        raise DroneConfigError("\n".join(f"{source}: {_describe(e)}" for e in exc.errors())) from None


def resolve_drone_path(name_or_path: str | Path) -> Path:
    """A drone file as given, or a shipped model by name (`cf2`, `cf2.yaml`, `drones/cf2.yaml`)."""
    text = str(name_or_path)
    p = Path(text).expanduser()
    if p.is_file():
        return p
    shipped = shipped_drone_path(text)
    if shipped is not None:
        return shipped
    if p.suffix in (".yaml", ".yml") or "/" in text:
        raise DroneConfigError(f"no drone file {text!r}")
    raise DroneConfigError(f"no drone {text!r}; shipped drones: {', '.join(shipped_drone_names())} "
                           f"(or give a drones/*.yaml file)")


@functools.lru_cache(maxsize=32)
def _load_cached(path: str, mtime_ns: int) -> DroneConfig:
    p = Path(path)
    try:
        doc = load_yaml_file(p, "drone file")
    except YamlFileError as exc:
        raise DroneConfigError(str(exc)) from None
    return parse_drone(doc, str(p))


def load_drone(name_or_path: str | Path | None = None) -> DroneConfig:
    """Read and validate a drone model (a shipped name or a file; None: the default `cf2`)."""
    path = resolve_drone_path(DEFAULT_DRONE if name_or_path is None else name_or_path)
    try:
        mtime = path.stat().st_mtime_ns
    except OSError as exc:
        raise DroneConfigError(f"cannot read drone file {path}: {exc.strerror}") from None
    return _load_cached(str(path.resolve()), mtime)


def drone_reference(name_or_path: str) -> str:
    """What a flight should carry to name this drone in any process: a shipped name as it is,
    a file as an absolute path.  Validates the model (raises DroneConfigError)."""
    path = resolve_drone_path(name_or_path)
    load_drone(path)
    shipped = shipped_drone_path(path.stem)
    if shipped is not None and path.resolve() == shipped.resolve():
        return path.stem
    return str(path.resolve())


def with_drone(flight: Any, name_or_path: str | None) -> Any:
    """A copy of `flight` (FlightConfig) flown with the drone model `name_or_path` (None: as it is)."""
    if name_or_path is None:
        if flight.drone.model is not None:
            drone_reference(flight.drone.model)  # validate the flight file's choice
        return flight
    ref = drone_reference(name_or_path)
    return flight.model_copy(update={"drone": flight.drone.model_copy(update={"model": ref})})


def dump_drone(drone: DroneConfig, path: str | Path, header: str = "") -> Path:
    """Write `drone` as a drone file (what `lander-hil identify` produces); returns the path."""
    doc = drone.model_dump(mode="json")
    text = yaml.safe_dump(doc, sort_keys=False, width=100, allow_unicode=True)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("".join(f"# {line}\n" for line in header.splitlines()) + text, encoding="utf-8")
    parse_drone(yaml.safe_load(p.read_text(encoding="utf-8")), str(p))  # what we wrote reads back
    return p


def varied_drone_doc(base: str, *, thrust: float = 1.0, mass: float = 1.0, tau_s: float,
                     drag: float = 1.0, name: str = "truth") -> dict[str, Any]:
    """The shipped drone `base` as a YAML document with its thrust scaled (either thrust map), its mass
    scaled, one motor time constant `tau_s` (s, spin-up and spin-down) and its horizontal rotor drag
    scaled: a drone with known parameters to identify (tests, tools/identify_check.py)."""
    path = shipped_drone_path(base)
    if path is None:
        raise DroneConfigError(f"no shipped drone {base!r}; shipped drones: {', '.join(shipped_drone_names())}")
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    doc["name"] = name
    if doc["thrust_map"]["kind"] == "pwm_rpm_quadratic":
        doc["thrust_n_per_rpm2"] *= thrust
        doc["thrust_n_per_rpm"] *= thrust
    else:
        doc["thrust_map"]["max_force_per_motor_n"] *= thrust
    doc["mass_kg"] *= mass
    doc["motor_time_constant"] = {"spin_up_s": tau_s, "spin_down_s": tau_s}
    doc["rotor_drag"]["xy"] *= drag
    return doc
