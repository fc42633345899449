"""The flight definition (`flights/*.yaml`): one validated schema for eval, sim, dry runs and real flights.

A flight file says where the pad is and how it moves, where the drone starts, the wind, the
motion-capture model and body names, the flight volume, the safety thresholds and the controller
settings.  Every section has safe defaults, so `scenario: spl` alone is a valid file (an empty
one is refused: it would fly on defaults nobody chose).  A wrong key or value is reported with its
path in the file and what is allowed there, e.g.::

    flights/x.yaml: pad.path.kind: 'circle' is not allowed; allowed values: 'static', 'linear', ...
    flights/x.yaml: wind.episode_prob: unknown key; allowed keys here: episode_probability, ...

Every float must be finite (`.inf` or `.nan` anywhere is refused: an infinite volume has no
geofence), the file must be UTF-8 without YAML aliases (`config/yaml_file.py`), and the shipped
flights are found by name wherever lander-hil is installed (`lander_hil/shipped.py`).

Who reads what: the mission core (the Pilot) gets a `MissionConfig` (`MissionConfig.from_flight`):
safety, volume, landing (approach and touchdown heights), the two mocap body names, the control
rate, the pad's size and the time cap -- the same on a real drone and in the simulator.  Only the
simulator reads the pad's path, the wind, the mocap imperfections (noise, latency, drops,
dropouts) and the drone's start pose and model.  Each controller's settings are its own section
under `controller:` (tracker, policy, assurance); nothing in the mission depends on which one flies.
"""

from __future__ import annotations

import math
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from lander_hil.config.yaml_file import YamlFileError, clip, load_yaml_file, shorten
from lander_hil.firmware.watchdogs import (COMMANDER_WDT_STABILIZE_S, MIN_SETPOINT_RATE_HZ,
                                          SETPOINTS_PER_STABILIZE_WINDOW)
from lander_hil.shipped import resolve_user_or_shipped, shipped_names
from lander_hil.types import BODY_NAME_FORBIDDEN

#: The paper's pad speed bound (m/s per axis), Methodology §A.
PAD_SPEED_LIMIT_MPS = 0.46
SCENARIOS = ("spl", "lmpl", "cmpl", "ctl")
#: The shipped folder (lander_hil/shipped.py) that holds the flight files.
FLIGHTS_FOLDER = "flights"
#: At most this many schema errors are listed, one line each.
MAX_ERROR_LINES = 8
#: Share of the control period a controller call may take by default (safety.controller_budget_s).
CONTROLLER_BUDGET_SHARE = 0.5


class FlightConfigError(ValueError):
    """A flight file that cannot be flown: unreadable, not YAML, or against the schema."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


Range = tuple[float, float]


def _ordered(r: Range, what: str) -> Range:
    lo, hi = r
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"{what} must be [low, high] with low <= high, got {list(r)}")
    return r


class PadPathConfig(_Section):
    """How the pad moves.  Speeds are per axis and capped at the paper's 0.46 m/s."""

    kind: Literal["static", "linear", "curved", "complex3d"] = "static"
    speed_mps: Range = Field((0.2, 0.46), description="speed drawn uniformly per episode (m/s)")
    direction_change_interval_s: Range = Field(
        (2.0, 5.0), description="linear: time between sudden reversals; curved: between turn-rate shifts (s)")
    turn_rate_radps: Range = Field((0.3, 0.9), description="curved/complex3d: |heading rate| (rad/s)")
    vertical_amplitude_m: float = Field(0.10, ge=0.0, le=0.5, description="complex3d: z excursion (m)")
    vertical_period_s: Range = Field((3.0, 6.0), description="complex3d: period of the z motion (s)")
    area_half_width_m: float = Field(1.5, gt=0.0, le=10.0,
                                     description="the pad centre stays inside +-this in x and y (m)")

    @field_validator("speed_mps")
    @classmethod
    def _speed(cls, v: Range) -> Range:
        _ordered(v, "speed_mps")
        if v[0] < 0 or v[1] > PAD_SPEED_LIMIT_MPS:
            raise ValueError(f"speed_mps must lie in [0, {PAD_SPEED_LIMIT_MPS}] m/s (the paper's bound)")
        return v

    @field_validator("direction_change_interval_s", "turn_rate_radps", "vertical_period_s")
    @classmethod
    def _range(cls, v: Range, info: Any) -> Range:
        _ordered(v, info.field_name)
        if v[0] <= 0 and info.field_name != "turn_rate_radps":
            raise ValueError(f"{info.field_name} must be positive")
        return v


class PadConfig(_Section):
    """The landing platform: the paper's cube whose top face is the pad."""

    size_m: float = Field(0.5, gt=0.05, le=2.0, description="cube edge (m); its top face is the pad")
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    path: PadPathConfig = PadPathConfig()


class DroneStartConfig(_Section):
    """Seeded random start pose of the drone relative to the pad's top centre, and which drone
    model the simulator flies."""

    model: str | None = Field(
        None, min_length=1,
        description="simulated drone only: a drone model, shipped name (cf2, cf21_mocap) or "
                    "drones/*.yaml file (relative to this flight file); default cf2; --drone overrides")
    height_above_pad_m: Range = (0.8, 1.2)
    horizontal_distance_m: Range = (0.0, 1.5)
    yaw_rad: Range = (-0.3, 0.3)
    start_airborne: bool = Field(
        True, description="eval/training start hovering at the start pose; flights take off from it")
    sim_battery_capacity_mah: float = Field(
        250.0, gt=10.0, le=100000.0,
        description="simulated drone only: battery capacity (mAh). A CF2.1's 250 mAh LiPo hovers "
                    "about 7 min; raise it for long soak tests. Not given: the drone model's battery")

    @field_validator("height_above_pad_m", "horizontal_distance_m", "yaw_rad")
    @classmethod
    def _range(cls, v: Range, info: Any) -> Range:
        return _ordered(v, info.field_name)


class ImpellerConfig(_Section):
    """CTL's impeller on the pad: a jet blowing up/out of the pad top (see sim/wind.py for the model)."""

    enabled: bool = False
    peak_force_n: float = Field(0.02, ge=0.0, le=0.2, description="force on the drone at the jet's core (N)")
    core_radius_m: float = Field(0.15, gt=0.0, le=2.0, description="radius of the jet's core (m)")
    reach_m: float = Field(0.6, gt=0.0, le=5.0, description="height above the pad where it has decayed (m)")
    gust_frequency_hz: float = Field(1.5, ge=0.0, le=50.0, description="turbulent fluctuation frequency")


class WindConfig(_Section):
    """The paper's probabilistic external force (eqs. 1-2), plus CTL's impeller."""

    episode_probability: float = Field(0.2, ge=0.0, le=1.0)
    step_probability: float = Field(0.2, ge=0.0, le=1.0)
    max_force_n: float = Field(0.005, ge=0.0, le=0.1, description="per world axis (N)")
    impeller: ImpellerConfig = ImpellerConfig()


class MocapConfig(_Section):
    """Motion capture: body names, rate, and the imperfections the simulated mocap adds."""

    drone_body: str = Field("cf1", min_length=1)
    pad_body: str = Field("pad", min_length=1)
    rate_hz: float = Field(100.0, gt=1.0, le=1000.0)
    position_noise_m: float = Field(0.0005, ge=0.0, le=0.1)
    orientation_noise_rad: float = Field(0.002, ge=0.0, le=0.5)
    latency_s: float = Field(0.005, ge=0.0, le=0.5)
    drop_probability: float = Field(0.0, ge=0.0, le=1.0, description="chance that one frame is lost")
    dropouts: tuple[tuple[float, float], ...] = Field(
        (), description="fault injection: [start_s, duration_s] windows with no drone pose at all")

    @field_validator("drone_body", "pad_body")
    @classmethod
    def _body_name(cls, v: str, info: Any) -> str:
        if v != v.strip():
            raise ValueError(f"{info.field_name} {clip(v)} has leading or trailing spaces")
        if BODY_NAME_FORBIDDEN in v:
            raise ValueError(f"{info.field_name} {clip(v)} contains '{BODY_NAME_FORBIDDEN}': mocap servers cut "
                             f"names there, so no body could ever match it")
        return v

    @field_validator("dropouts")
    @classmethod
    def _windows(cls, v: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        for start_s, duration_s in v:
            if start_s < 0 or duration_s <= 0:
                raise ValueError(f"each dropout is [start_s >= 0, duration_s > 0], got {[start_s, duration_s]}")
        return v

    @model_validator(mode="after")
    def _distinct(self) -> "MocapConfig":
        if self.drone_body == self.pad_body:
            raise ValueError(f"drone_body and pad_body are both {clip(self.drone_body)}: "
                             "the drone and the pad need their own rigid bodies")
        return self


class VolumeConfig(_Section):
    """The flight volume (m, world frame): setpoints are clamped inside it; outside it, the drone lands."""

    min_m: tuple[float, float, float] = (-2.5, -2.5, 0.0)
    max_m: tuple[float, float, float] = (2.5, 2.5, 2.5)

    @model_validator(mode="after")
    def _ordered(self) -> "VolumeConfig":
        if any(lo >= hi for lo, hi in zip(self.min_m, self.max_m)):
            raise ValueError(f"volume min_m {list(self.min_m)} must be below max_m {list(self.max_m)} on every axis")
        return self


class SafetyConfig(_Section):
    """Thresholds of the safety layer; each decision is logged with its reason."""

    mocap_hold_after_s: float = Field(0.10, gt=0.0, le=5.0, description="stale mocap -> hold position")
    mocap_land_after_s: float = Field(0.50, gt=0.0, le=10.0, description="-> land on the onboard estimate")
    mocap_cut_after_s: float = Field(3.0, gt=0.0, le=30.0,
                                     description="-> motors off, unless a landing is under way: then the cut "
                                                 "follows the descent on the onboard estimate")
    mocap_landing_margin_s: float = Field(
        1.5, gt=0.0, le=30.0,
        description="landing without mocap: motors off when the onboard estimate says the drone is down, "
                    "at the latest this long after a descent from the height at the loss should have ended (s)")
    min_mocap_rate_hz: float = Field(80.0, gt=0.0, le=1000.0, description="preflight: both bodies at least")
    battery_min_takeoff_v: float = Field(3.7, ge=3.0, le=4.3)
    battery_land_v: float = Field(3.3, ge=3.0, le=4.2)
    max_setpoint_speed_mps: float = Field(1.5, gt=0.0, le=5.0, description="setpoint rate limit")
    link_lost_after_s: float = Field(0.3, gt=0.0, le=5.0, description="no packet from the drone for this long -> link lost (s); the loss is then reported within 0.5 s")
    land_descent_speed_mps: float = Field(0.4, gt=0.0, le=2.0,
                                          description="safety landing: setpoint descent speed (m/s)")
    controller_fault_hold_s: float = Field(0.5, gt=0.0, le=10.0,
                                           description="controller fault: hold this long, then land (s); "
                                                       "also the longest a controller call may stay unanswered")
    controller_budget_s: float | None = Field(
        None, gt=0.0, le=1.0,
        description="longest a controller call may take in one tick (s); an overrun holds that tick. "
                    "Default: half the control period (5 ms at 100 Hz). A policy file whose p99 "
                    "inference time exceeds it is refused at load")
    controller_overruns_to_land: int = Field(
        5, ge=1, le=1000, description="this many controller overruns within 1 s -> land without it")
    battery_low_for_s: float = Field(1.0, ge=0.0, le=30.0,
                                     description="battery below battery_land_v this long -> land (s)")
    preflight_timeout_s: float = Field(15.0, gt=0.0, le=600.0,
                                       description="preflight checks must pass within this (s)")
    liftoff_timeout_s: float = Field(3.0, gt=0.0, le=60.0,
                                     description="takeoff: the drone must have risen liftoff_height_m "
                                                 "above its start (mocap) within this, else motors off (s)")
    liftoff_height_m: float = Field(0.1, gt=0.0, le=1.0,
                                    description="takeoff: height above the start that counts as off the ground (m)")

    @model_validator(mode="after")
    def _ordered(self) -> "SafetyConfig":
        if not self.mocap_hold_after_s < self.mocap_land_after_s < self.mocap_cut_after_s:
            raise ValueError("mocap_hold_after_s < mocap_land_after_s < mocap_cut_after_s must hold")
        return self


class LandingConfig(_Section):
    """The mission's landing geometry (core/pilot.py), the same whichever controller flies."""

    approach_height_m: float = Field(
        0.35, gt=0.0, le=3.0,
        description="height above the pad top the takeoff climbs to (plus 0.2 m clearance); over the pad "
                    "and below it the mission is in descend, else approach (m)")
    touchdown_height_m: float = Field(
        0.03, gt=0.0, le=0.3,
        description="over the pad, this close above its top and still: touchdown, motors cut (m)")


class TrackerConfig(_Section):
    """The EKF-PID target tracker (the paper's baseline, made honest and strong)."""

    process_noise: float = Field(0.5, gt=0.0, description="white acceleration noise of the pad (m/s^2)")
    measurement_noise_m: float = Field(0.002, gt=0.0, description="mocap position noise (m)")
    approach_height_m: float = Field(0.35, gt=0.0, le=3.0,
                                     description="height above the pad the tracker lines up at (m); the "
                                                 "mission's own (takeoff, approach/descend) is landing.approach_height_m")
    capture_radius_m: float = Field(0.06, gt=0.0, le=0.5, description="horizontal error that allows descent (m)")
    descent_speed_mps: float = Field(0.35, gt=0.0, le=2.0)
    lead_time_s: float = Field(0.05, ge=0.0, le=2.0,
                               description="predict the pad this far ahead (s): mocap latency + control period")


class PolicyConfig(_Section):
    """Settings for a learned policy; the action scale and observation bounds come from the model file
    (its touchdown height is the mission's: landing.touchdown_height_m)."""

    model_path: str | None = Field(None, description="default model when --policy gives none")


class AssuranceConfig(_Section):
    """Runtime assurance (simplex): the envelope a learned policy flies in, checked every control
    tick (core/assurance.py); leaving it hands the flight to the EKF-PID tracker for good.
    Defaults: the shipped policy's peaks on the nominal drone (8 landings, tools-free measurement
    in README) are 17 deg, 70 deg/s, 1.3 m/s and 0.47 m.  The tilt-rate limit is what decides
    whether a drone that cannot follow the policy is saved: a heavy drone with weak propellers and
    150 ms motors starts an attitude oscillation that grows by itself past about 100 deg/s; handed
    over at 120 deg/s it flipped in 4 of 40 development episodes (seeds 101, 202), at 80 in 1 of 80
    (seeds 101-404), at 75 in none of 80.  75 deg/s costs hand-overs of landings the policy would
    have made (43 of 400 nominal ones at seed 1; the tracker then lands them).  Setpoint jumps are
    checked only above setpoint_jump_min_height_m: with a laggy, noisy mocap the policy's setpoint
    moves 0.6-1.1 m between decisions in its last 0.4 m over the pad (and it lands), which handed
    over 11 of 20 such landings at seed 7."""

    enabled: bool = Field(True, description="check the envelope when a learned policy flies "
                                            "(--assurance off on eval/fly --dry-run turns it off)")
    max_tilt_deg: float = Field(30.0, gt=0.0, le=90.0, description="estimated tilt from level (deg)")
    max_tilt_rate_dps: float = Field(75.0, gt=0.0, le=5000.0,
                                     description="roll/pitch rate, norm of the horizontal angular velocity (deg/s)")
    max_speed_mps: float = Field(2.0, gt=0.0, le=20.0, description="estimated speed (m/s)")
    max_setpoint_jump_m: float = Field(0.7, gt=0.0, le=10.0,
                                       description="largest change of the policy's setpoint between two ticks (m), "
                                                   "checked while the drone is higher than "
                                                   "setpoint_jump_min_height_m above the pad top")
    setpoint_jump_min_height_m: float = Field(0.5, ge=0.0, le=10.0,
                                              description="below this height above the pad top (m) setpoint jumps "
                                                          "are not checked: the policy's last corrections over the "
                                                          "pad move its setpoint 0.6-1.1 m between decisions with "
                                                          "a laggy, noisy mocap, and it lands; the attitude checks "
                                                          "still guard that part")
    cone_slope: float = Field(0.3, ge=0.0, le=10.0,
                              description="height above the pad top (m) required per metre of horizontal "
                                          "offset beyond the pad edge + cone_margin_m: the drone must not be "
                                          "low while far from the pad")
    cone_margin_m: float = Field(0.1, ge=0.0, le=5.0, description="offset beyond the pad edge with no height "
                                                                   "requirement (m)")


class ControllerConfig(_Section):
    tracker: TrackerConfig = TrackerConfig()
    policy: PolicyConfig = PolicyConfig()
    assurance: AssuranceConfig = AssuranceConfig()


class FlightConfig(_Section):
    """A whole flight or evaluation scenario."""

    name: str = ""
    description: str = ""
    scenario: Literal["spl", "lmpl", "cmpl", "ctl", "custom"] = "custom"
    episode_s: float = Field(20.0, gt=0.0, le=600.0, description="time cap for the landing (s)")
    control_rate_hz: float = Field(
        100.0, le=500.0,
        description=f"setpoint rate (Hz); at least {MIN_SETPOINT_RATE_HZ:g}, so the firmware's commander "
                    "watchdog never levels the drone between setpoints (firmware/watchdogs.py)")
    firmware_params: str | None = Field(None, description="firmware_params/*.yaml applied before flight")
    pad: PadConfig = PadConfig()
    drone: DroneStartConfig = DroneStartConfig()
    wind: WindConfig = WindConfig()
    mocap: MocapConfig = MocapConfig()
    volume: VolumeConfig = VolumeConfig()
    safety: SafetyConfig = SafetyConfig()
    landing: LandingConfig = LandingConfig()
    controller: ControllerConfig = ControllerConfig()

    @field_validator("control_rate_hz")
    @classmethod
    def _rate(cls, v: float) -> float:
        if v < MIN_SETPOINT_RATE_HZ:
            raise ValueError(
                f"must be at least {MIN_SETPOINT_RATE_HZ:g} Hz: the firmware's commander levels the drone after "
                f"{COMMANDER_WDT_STABILIZE_S * 1000:.0f} ms without a setpoint, and a stream must carry "
                f"{SETPOINTS_PER_STABILIZE_WINDOW} setpoints in that time to ride out lost packets")
        return v

    @model_validator(mode="after")
    def _budget_fits_the_period(self) -> "FlightConfig":
        budget = self.safety.controller_budget_s
        if budget is not None and budget > 1.0 / self.control_rate_hz:
            raise ValueError(f"safety.controller_budget_s {budget:g} s is longer than the control period "
                             f"({1.0 / self.control_rate_hz:g} s at control_rate_hz {self.control_rate_hz:g})")
        return self

    @property
    def controller_budget_s(self) -> float:
        """The time (s) one controller call may take in a tick: the flight file's, or its default."""
        return controller_budget_s(self.safety, self.control_rate_hz)


def controller_budget_s(safety: SafetyConfig, control_rate_hz: float) -> float:
    """The time (s) one controller call may take in a tick: safety.controller_budget_s, or by
    default CONTROLLER_BUDGET_SHARE of the control period."""
    budget = safety.controller_budget_s
    return budget if budget is not None else CONTROLLER_BUDGET_SHARE / control_rate_hz


@dataclass(frozen=True, slots=True)
class MissionConfig:
    """What the mission core (the Pilot) needs from a flight, and nothing only the simulator uses.

    Built from a validated flight by `from_flight`; `drone_body`/`pad_body` are the mocap rigid
    bodies, `control_rate_hz` the setpoint rate (Hz), `pad_size_m` the pad's edge (m), `episode_s`
    the time cap on the landing (s)."""

    safety: SafetyConfig = SafetyConfig()
    volume: VolumeConfig = VolumeConfig()
    landing: LandingConfig = LandingConfig()
    drone_body: str = "cf1"
    pad_body: str = "pad"
    control_rate_hz: float = 100.0
    pad_size_m: float = 0.5
    episode_s: float = 20.0

    @classmethod
    def from_flight(cls, flight: FlightConfig) -> "MissionConfig":
        return cls(safety=flight.safety, volume=flight.volume, landing=flight.landing,
                   drone_body=flight.mocap.drone_body, pad_body=flight.mocap.pad_body,
                   control_rate_hz=flight.control_rate_hz, pad_size_m=flight.pad.size_m,
                   episode_s=flight.episode_s)

    @property
    def controller_budget_s(self) -> float:
        """The time (s) one controller call may take in a tick (see `controller_budget_s`)."""
        return controller_budget_s(self.safety, self.control_rate_hz)


#: Keys that moved, and where they live now: an old flight file is told where to write them.
MOVED_KEYS = {
    ("controller", "tracker", "touchdown_height_m"):
        "landing.touchdown_height_m (one touchdown height for every controller)",
    ("controller", "policy", "touchdown_height_m"):
        "landing.touchdown_height_m (one touchdown height for every controller)",
}


def _moved_key_errors(doc: dict[str, Any], source: str) -> list[str]:
    errors = []
    for path, now_at in MOVED_KEYS.items():
        node: Any = doc
        for part in path:
            node = node.get(part, _MISSING) if isinstance(node, dict) else _MISSING
        if node is not _MISSING:
            errors.append(f"{source}: {'.'.join(path)}: this key has moved; write it as {now_at}")
    return errors


_MISSING = object()


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The schema section that owns the key at `loc` (for listing the allowed keys)."""
    model: type[BaseModel] = FlightConfig
    for part in loc:
        field = model.model_fields.get(part) if isinstance(part, str) else None
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return model if part == loc[-1] else None
        model = field.annotation
    return model


def _describe(err: dict[str, Any]) -> str:
    loc = tuple(err["loc"])
    where = shorten(".".join(str(p) for p in loc)) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        owner = _model_at(loc)
        allowed = ", ".join(owner.model_fields) if owner else "?"
        return f"{where}: unknown key; allowed keys here: {allowed}"
    if kind == "literal_error":
        expected = err.get("ctx", {}).get("expected", "")
        return f"{where}: {clip(err['input'])} is not allowed; allowed values: {expected}"
    msg = err["msg"].removeprefix("Value error, ")
    if kind == "finite_number":
        msg = "must be a finite number (.inf and .nan are not allowed)"
    return f"{where}: {msg} (got {clip(err.get('input'))})"


def parse_flight(doc: Any, source: str = "<flight>") -> FlightConfig:
    """Validate an already-loaded YAML document; errors name `source` and each key path."""
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise FlightConfigError(f"{source}: a flight file must be a YAML mapping, got {type(doc).__name__}")
    moved = _moved_key_errors(doc, source)
    if moved:
        raise FlightConfigError("\n".join(moved))
    try:
        return FlightConfig.model_validate(doc)
    except ValidationError as exc:
        errors = exc.errors()
        lines = [f"{source}: {_describe(e)}" for e in errors[:MAX_ERROR_LINES]]
        if len(errors) > MAX_ERROR_LINES:
            lines.append(f"{source}: ... and {len(errors) - MAX_ERROR_LINES} more problems")
        raise FlightConfigError("\n".join(lines)) from None


def resolve_flight_path(name_or_path: str) -> Path:
    """A path as given, or a shipped flight by name (`spl`, `flights/spl.yaml`) wherever installed."""
    found = resolve_user_or_shipped(FLIGHTS_FOLDER, name_or_path)
    if found is not None:
        return found
    known = ", ".join(shipped_names(FLIGHTS_FOLDER))
    raise FlightConfigError(f"no flight file {clip(name_or_path)}" + (f"; shipped scenarios: {known}" if known else ""))


def load_flight(name_or_path: str | Path) -> FlightConfig:
    """Read and validate a flight file (or a shipped scenario name); raise FlightConfigError."""
    path = resolve_flight_path(str(name_or_path))
    try:
        doc = load_yaml_file(path, "flight file")
    except YamlFileError as exc:
        raise FlightConfigError(str(exc)) from None
    cfg = parse_flight(doc, str(path))
    model = cfg.drone.model
    if model is not None and model.endswith((".yaml", ".yml")) and not Path(model).is_absolute():
        beside = path.parent / model   # a drone file named relative to the flight file
        if beside.exists():
            cfg = cfg.model_copy(update={"drone": cfg.drone.model_copy(update={"model": str(beside.resolve())})})
    if cfg.firmware_params is not None:
        # the set it names must exist and be valid now, not when a simulator or a drone is set up
        from lander_hil.firmware.params import ParamError, load_param_file

        try:
            load_param_file(cfg.firmware_params)
        except ParamError as exc:
            raise FlightConfigError(f"{path}: firmware_params: {exc}") from None
    if not cfg.name:
        cfg = cfg.model_copy(update={"name": path.stem})
    return cfg
