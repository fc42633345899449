"""Landing judgement and metrics: one module for eval, dry runs and real flights.

The judge reads a trace of timestamped drone and pad states (simulation truth in eval, mocap in
dry runs and real flights), the motor-cut flag per sample and the mission's events, and returns a
`LandingResult`.  Definitions (README-ready):

**Success** — all of: the motors were cut at or before the time cap (`episode_s` after the
mission start); at the end of the trace the drone is resting on the pad's top face: its centre
inside the top face's edges (``|dx|, |dy| <= half size`` in the pad frame, x/y world axes, since
the pad does not yaw), its height above the top face within ``[-0.01, REST_HEIGHT_MAX_M]``, its
velocity relative to the pad below `REST_REL_SPEED_MPS` (it rides along), upright (tilt below
`UPRIGHT_TILT_RAD`); where the trace carries contact flags (simulation), the drone also touches
the pad; and no crash (tilt never above `CRASH_TILT_RAD` while flying).

**Precision** — horizontal distance (m) between the drone's centre and the pad's top-face centre
at the touchdown: the first sample with the motors cut.  Reported for landings that touched down
on the pad (successful ones in the tables).

**Velocity correlation** (the paper's Table III) — Pearson correlation between the drone's and
the pad's horizontal velocity, over every sample from the start of the trace to the motor cut
(exclusive; the whole trace if the motors were never cut), with the x and y series concatenated
into one sample set (so a pad moving along y counts as much as one moving along x, and a single
coefficient says how well the drone follows the pad in the horizontal plane).  It is undefined
(NaN, reported as n/a) when either series has a standard deviation below `MIN_VELOCITY_STD_MPS`,
e.g. a static pad in simulation.  Vertical velocity is left out: the drone's descent would
dominate it.

**Touchdown speed** — how fast (m/s) the drone was coming down onto the pad, relative to it, when
it reached it: minus the drone-minus-pad vertical velocity at the sample before the first one with
its centre over the top face and less than `CONTACT_HEIGHT_M` above it, or (where the trace has
contact flags) touching the pad; None if it never reached the pad.  A drone that comes into that
band slowly and is cut there is measured as it came in, not by the centimetre it then drops with
its motors off.  A learned policy that
arrives at 0.5-0.8 m/s is what bounces and flips a drone with little thrust to spare
(docs/robustness/failure-mechanisms.md); the EKF-PID tracker arrives at about 0.1 m/s.

**Time to land** — motor-cut time minus mission start (s).  **Peak tilt** — largest angle (rad)
between the drone's z axis and world up before the motor cut.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import numpy as np

from lander_hil.types import tilt_from_quat

__all__ = ["EpisodeTrace", "WorldFacts", "LandingResult", "judge_episode", "velocity_correlation",
           "REST_HEIGHT_MAX_M", "UPRIGHT_TILT_RAD", "CRASH_TILT_RAD", "CONTACT_HEIGHT_M", "touchdown_speed"]

#: Highest drone-centre height above the pad top (m) that counts as sitting on it.
REST_HEIGHT_MAX_M = 0.06
#: Largest drone-minus-pad speed (m/s) that counts as resting on the pad (riding along).
REST_REL_SPEED_MPS = 0.15
#: Tilt (rad) below which a resting drone is upright.
UPRIGHT_TILT_RAD = math.radians(30.0)
#: Tilt (rad) that means a crash while flying (the firmware's tumble detector uses ~60 deg).
CRASH_TILT_RAD = math.radians(60.0)
#: Without contact flags (real flights), a drone centre this close above the pad top (m), over it,
#: has reached the pad (the default touchdown band; the centre rests about 0.015 m above the top).
CONTACT_HEIGHT_M = 0.03
#: Below this standard deviation (m/s) a velocity series is constant: no correlation is defined.
MIN_VELOCITY_STD_MPS = 1e-3
#: The final state is averaged over this many trailing samples (noise in mocap traces).
REST_SAMPLES = 5


@dataclass
class EpisodeTrace:
    """Time series of one landing (arrays of N samples; world frame, SI units).

    drone_position/pad_position (N, 3) m — the pad's is its top-face centre; drone_velocity,
    pad_velocity (N, 3) m/s; drone_orientation (N, 4) quaternions (x, y, z, w); motors_cut (N,)
    bool; on_pad_contact (N,) bool or None where no contact sensing exists (real flights).
    """

    t: np.ndarray
    drone_position: np.ndarray
    drone_velocity: np.ndarray
    drone_orientation: np.ndarray
    pad_position: np.ndarray
    pad_velocity: np.ndarray
    motors_cut: np.ndarray
    on_pad_contact: np.ndarray | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    mission_start: float | None = None

    def __post_init__(self) -> None:
        n = len(self.t)
        shapes = {"drone_position": (n, 3), "drone_velocity": (n, 3), "drone_orientation": (n, 4),
                  "pad_position": (n, 3), "pad_velocity": (n, 3), "motors_cut": (n,)}
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name))
            if arr.shape != shape:
                raise ValueError(f"trace.{name} has shape {arr.shape}, expected {shape}")
        if self.on_pad_contact is not None and np.asarray(self.on_pad_contact).shape != (n,):
            raise ValueError("trace.on_pad_contact must have one flag per sample")
        if n == 0:
            raise ValueError("an empty trace cannot be judged")


@dataclass(frozen=True)
class WorldFacts:
    """What the judge must know about the world: pad size (m) and the time cap (s)."""

    pad_half_size_m: float
    episode_s: float


@dataclass
class LandingResult:
    success: bool
    outcome: str                       # one sentence: why it succeeded or failed
    precision_m: float | None          # touchdown distance to the pad centre (m)
    touchdown_offset_m: tuple[float, float] | None
    time_to_land_s: float | None
    velocity_correlation: float        # NaN when undefined (static pad)
    peak_tilt_rad: float
    final_offset_m: tuple[float, float] | None
    crashed: bool
    touchdown_speed_mps: float | None = None   # downwards, relative to the pad, on reaching it

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


def velocity_correlation(drone_velocity: np.ndarray, pad_velocity: np.ndarray) -> float:
    """Pearson r of horizontal velocities, x and y pooled (see the module docstring); NaN if undefined."""
    dv = np.asarray(drone_velocity, float)[:, :2].T.ravel()
    pv = np.asarray(pad_velocity, float)[:, :2].T.ravel()
    if dv.size < 3 or dv.std() < MIN_VELOCITY_STD_MPS or pv.std() < MIN_VELOCITY_STD_MPS:
        return math.nan
    return float(np.corrcoef(dv, pv)[0, 1])


def touchdown_speed(trace: EpisodeTrace, pad_half_size_m: float) -> float | None:
    """The drone's downward speed relative to the pad (m/s) on reaching it (module docstring)."""
    rel = np.asarray(trace.drone_position, float) - np.asarray(trace.pad_position, float)
    reached = ((np.abs(rel[:, 0]) <= pad_half_size_m) & (np.abs(rel[:, 1]) <= pad_half_size_m)
               & (rel[:, 2] < CONTACT_HEIGHT_M))
    if trace.on_pad_contact is not None:
        reached |= np.asarray(trace.on_pad_contact, bool)   # a hit on the pad's edge or side counts too
    if not reached.any():
        return None
    first = max(int(np.argmax(reached)) - 1, 0)
    rel_vz = float(np.asarray(trace.drone_velocity, float)[first, 2] - np.asarray(trace.pad_velocity, float)[first, 2])
    return -rel_vz


def judge_episode(trace: EpisodeTrace, world: WorldFacts) -> LandingResult:
    """Judge one landing from its trace (module docstring: exact definitions)."""
    t = np.asarray(trace.t, float)
    cut = np.asarray(trace.motors_cut, bool)
    dpos = np.asarray(trace.drone_position, float)
    ppos = np.asarray(trace.pad_position, float)
    quats = np.asarray(trace.drone_orientation, float)
    start = trace.mission_start if trace.mission_start is not None else float(t[0])
    cut_idx = int(np.argmax(cut)) if cut.any() else None
    flying = slice(0, cut_idx if cut_idx is not None else len(t))
    tilts = np.array([tilt_from_quat(q) for q in quats])
    peak_tilt = float(tilts[flying].max()) if tilts[flying].size else float(tilts[0])
    crashed = peak_tilt > CRASH_TILT_RAD
    corr = velocity_correlation(trace.drone_velocity[flying], trace.pad_velocity[flying]) \
        if (cut_idx is None or cut_idx > 2) else math.nan

    precision = offset = time_to_land = None
    if cut_idx is not None:
        rel = dpos[cut_idx, :2] - ppos[cut_idx, :2]
        offset = (float(rel[0]), float(rel[1]))
        precision = float(math.hypot(*rel))
        time_to_land = float(t[cut_idx] - start)

    tail = slice(max(0, len(t) - REST_SAMPLES), len(t))
    rel_end = (dpos[tail] - ppos[tail]).mean(axis=0)
    rel_v_end = (np.asarray(trace.drone_velocity, float)[tail] - np.asarray(trace.pad_velocity, float)[tail]).mean(axis=0)
    final_offset = (float(rel_end[0]), float(rel_end[1]))
    half = world.pad_half_size_m
    arrival = touchdown_speed(trace, half)

    def result(success: bool, outcome: str) -> LandingResult:
        return LandingResult(success, outcome, precision, offset, time_to_land, corr, peak_tilt,
                             final_offset, crashed, arrival)

    if cut_idx is None:
        return result(False, "motors never cut: no touchdown within the trace")
    if crashed:
        return result(False, f"crash: tilted {math.degrees(peak_tilt):.0f} deg in flight")
    if time_to_land is not None and time_to_land > world.episode_s + 1e-9:
        return result(False, f"landed after the {world.episode_s:g} s time cap ({time_to_land:.1f} s)")
    if not cut[-1]:
        return result(False, "motors running again after the cut")
    if abs(rel_end[0]) > half or abs(rel_end[1]) > half:
        where = "on the floor" if dpos[-1, 2] < ppos[-1, 2] - 0.05 else "outside the pad's edges"
        return result(False, f"missed the pad: came to rest {where} "
                             f"({final_offset[0]:+.2f}, {final_offset[1]:+.2f}) m from its centre")
    if not -0.01 <= rel_end[2] <= REST_HEIGHT_MAX_M:
        return result(False, f"not resting on the pad top: {rel_end[2]:+.3f} m above it")
    if float(np.linalg.norm(rel_v_end)) > REST_REL_SPEED_MPS:
        return result(False, f"still moving relative to the pad ({np.linalg.norm(rel_v_end):.2f} m/s)")
    if tilts[-1] > UPRIGHT_TILT_RAD:
        return result(False, f"not upright at rest: tilted {math.degrees(tilts[-1]):.0f} deg")
    if trace.on_pad_contact is not None and not bool(np.asarray(trace.on_pad_contact)[tail].any()):
        return result(False, "no contact with the pad at the end")
    return result(True, f"landed on the pad {precision:.3f} m from its centre")


def summarise(values: Sequence[float]) -> dict[str, float | int | None]:
    """mean / median / p95 / std / min / max / n of the finite values (None when there are none)."""
    arr = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "std": None, "min": None, "max": None}
    return {"n": int(arr.size), "mean": float(arr.mean()), "median": float(np.median(arr)),
            "p95": float(np.percentile(arr, 95)),
            "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0,
            "min": float(arr.min()), "max": float(arr.max())}
