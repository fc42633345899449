"""The Lander.AI reward (paper, "Reward Function"), made concrete, as a pure function of plain states.

The paper gives the shape but not the numbers, and uses two symbols (d_target, R) for "the
distance to the target".  Our reading, with every constant in `RewardParams`:

* target: the centre of the pad's top face; ``R`` = 3-D distance drone -> target (m);
  ``h`` = drone height above the pad top (m), ``rho`` = horizontal distance to the pad centre (m).
* ``U = U_att + U_rep``, ``U_att = zeta * R**2 / 2``; ``U_rep = 0`` (the paper: future work).
* ``Delta`` (speed term) <= 0: ``-delta * max(0, |v_rel| - (v_allow0 + v_allow_per_m * R))`` with
  ``v_rel`` = drone velocity - pad velocity: the relative speed allowed shrinks as the drone nears
  the pad, so a steady descent is free and a fast arrival costs.
* The cases, checked in this order (the paper's four):

  1. ``far``      R > 2 m                                 -> tanh(gamma)
  2. ``below``    h < 0.1 m and not over the top face      -> tanh(-U - beta + Delta)
                  (the paper's beta: "edge proximity" and "below the landing pad altitude":
                  level with or below the pad top while beside it = about to hit its side or miss)
  3. ``target``   R < 0.1 m                               -> tanh(-U + Delta)
  4. ``approach`` otherwise (0.1 <= R <= 2 m)             -> tanh(alpha * closing - U + Delta)
                  The paper's tanh(alpha * (d_target - R)): we read d_target as the distance one
                  policy step earlier, so the term rewards closing in; ``closing`` is that change per
                  second (m/s), which keeps alpha independent of the policy rate.  The attractive
                  potential is kept in this band too (the paper: it "guides the drone towards its
                  landing target"), so hovering in place is never free.

* Terminal rewards (the paper does not give any; without them a per-step reward <= 0 teaches the
  agent to end episodes early by crashing, and nothing pays for actually landing):
  a landing judged successful pays, by its precision rho (m),
  ``landed_bonus_min + (landed_bonus - landed_bonus_min) * exp(-rho / landing_precision_scale_m)``
  (70 at the centre, 61 at 1 cm, 38 at 5 cm, 27 at 10 cm, 20 at the edge: steep over the first
  centimetres, where the EKF-PID tracker lands, 0.01-0.06 m, and the paper's 0.05-0.14 m); a crash, a miss, leaving the flight volume or cutting the motors off
  the pad costs ``failure_penalty``.  Running out of time (20 s) costs nothing more.
  (``landing_bonus_shape="linear"``: the first version, ``landed_bonus * (1 - 0.5 * min(1, rho /
  half_size))``, kept so that runs trained with it resume unchanged.)

* Tracking over the pad (off by default, ``track_weight = 0``): in the ``target`` and ``approach``
  cases, below ``track_height_m`` above the pad top, the argument of the tanh also gets
  ``-track_weight * (1 - h / track_height_m) * (rho / track_scale_m + |v_rel,xy| / track_speed_scale_mps)``:
  a dense price on being off-centre and not moving with the pad during the last part of the
  descent, growing linearly from nothing at the band's top (no step for the policy to hover above)
  to its full weight at touchdown.  The terminal bonus pays the same thing once, at touchdown; this
  term says it at every step of the approach, where a robust policy arrived late and still moving
  relative to a moving pad (session 11's diagnosis; tried in session 12 at 0.5 and 1.0, no gain:
  docs/robustness/robust-policy.md).
* Touchdown speed (off by default, ``touchdown_speed_cost_per_mps = 0``): a landing's bonus loses
  ``touchdown_speed_cost_per_mps * max(0, v_td - touchdown_speed_allow_mps)``, v_td the drone's
  downward speed relative to the pad on reaching it (evaluation/judge.py).  Session 20 re-flew
  every stored judging failure: nearly all of the learned policies' losses on drones with little
  thrust to spare follow a touchdown at 0.5-1.3 m/s (a bounce with the motors on, then a flip, or a
  drone still rocking when judged), and their successful landings arrive at 0.5-0.8 m/s where the
  tracker's arrive at 0.1 (docs/robustness/failure-mechanisms.md).  Nothing else in the reward
  prices the arrival: the per-step speed term is inside a tanh over a few steps, against a landing
  bonus of 120-200.  The allowance is the speed term's own ``v_allow0_mps`` (0.3 m/s).
* Late braking (off by default, ``brake_cost_per_m = 0``): over the pad's level (h >= 0) every step
  also costs ``brake_cost_per_m * max(0, v_down - (brake_allow_mps + brake_allow_per_s * h)) * dt``,
  outside the tanh, v_down the drone's downward speed relative to the pad (m/s).  The allowed
  descent shrinks with height, a glide slope: 0.5 m/s is free down to 0.1 m at the defaults, and the
  last centimetres ask for 0.1-0.2 m/s.  Session 20's terminal price on the arrival slowed the whole
  descent and paid for it in time and LMPL precision (docs/robustness/session-20-rules.md, section
  5); this one prices only the speed the drone still has where little height is left to brake in.
  A descent at a steady v (m/s) from above the slope down to height h_end pays ``brake_cost_per_m *
  (v - a(h_end))**2 / (2 * v * brake_allow_per_s)``, a(h) the allowance: at 0.45 m/s down to the
  centre's rest height (about 0.015 m), 0.023 m at the defaults, so 1000 /m costs such an arrival
  23; one that brakes to the slope from 0.09 m down pays nothing.
  Only the drones that need it pay (session 22): ``brake_free_hover_fraction`` and
  ``brake_full_hover_fraction`` ramp the price's weight with the episode's hover thrust fraction
  (weight / full thrust: 0.45 for the nominal CF2, 0.60-0.67 for the heavy, weak drones that bounce;
  not the firmware's thrust command, which hovers the nominal drone at 0.58 of its range):
  none at or below the first, in full from the second (the env works it out per episode and passes
  it as ``brake_weight``).  Both 0 (the default): every drone pays in full.  Session 21 priced every
  drone alike and each run paid 3-10 mm of nominal precision for it (session-21-rules.md).
* Time (off by default, ``time_cost_per_s = 0``): every step also costs ``time_cost_per_s * dt_s``,
  outside the tanh.  With the discount at 0.998 per 40 ms step nothing else in the reward pays for
  landing sooner, yet on LMPL it is what precision is made of: the pad first reverses 2-5 s into
  the episode and nearly every landing 0.05 m or more off-centre comes after a reversal, so a
  policy that lands 0.2 s later sees ~70 % more of them (robust-policy.md, session 12; the
  shipped robust policy's last stages train with 10 /s).  A step then costs at most
  ``1 + time_cost_per_s * dt_s``: at 10 /s and 25 Hz, 1.4, whose discounted sum over a whole 20 s
  episode (0.998 per step) is 442, still below the 500 a crash costs in the recipes that use it.

Why these numbers: zeta = 1 m^-2 with gamma = -2 makes the reward continuous at R = 2 m
(tanh(-U(2 m)) = tanh(-2)); alpha = 0.5 s/m lets closing at 1 m/s cancel the pull at 1 m; beta = 1
is as strong as the pull from 1.4 m away; the speed allowance (0.3 m/s + 0.7 /s * R) lets the drone
arrive at 0.3-0.35 m/s relative.  The failure penalty (200) is at least what any state can cost
over the discount's horizon (per-step rewards >= -1; PPO's 0.995 per 40 ms step: sum of 0.995**k =
200), so crashing is never a way out of an expensive state; any landing bonus (>= 20) makes landing beat hovering at the
target (which costs ~0 per step), and its steep part pays for precision: the first run, with the
linear bonus (50 -> 25 over the whole pad), landed in 100 % of trials after 250k steps but only
0.08-0.17 m from the centre (the tracker: 0.01-0.06 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

Case = Literal["far", "below", "target", "approach"]
Outcome = Literal["landed", "failed", "timeout"]


@dataclass(frozen=True, slots=True)
class RewardParams:
    """The reward's constants (units in the names); see the module docstring for the reasons."""

    far_distance_m: float = 2.0          # paper: d_target > 2
    near_distance_m: float = 0.1         # paper: d_target < 0.1
    gamma: float = -2.0                  # far-away penalty, tanh(gamma) per step
    alpha_s_per_m: float = 0.5           # weight of the closing speed (m/s)
    zeta_per_m2: float = 1.0             # attractive potential strength
    beta: float = 1.0                    # below / beside the pad penalty
    below_height_m: float = 0.1          # "below the pad altitude": h under this while beside the pad
    edge_margin_m: float = 0.0           # the top face counts as shrunk by this for "over the pad"
    delta_s_per_m: float = 1.0           # weight of the excess relative speed
    v_allow0_mps: float = 0.3            # relative speed allowed at the target
    v_allow_per_m: float = 0.7           # extra allowed relative speed per metre of distance (1/s)
    landed_bonus: float = 70.0           # a landing at the pad centre
    landed_bonus_min: float = 20.0       # ... far from it (the limit of the exponential)
    landing_precision_scale_m: float = 0.05
    landing_bonus_shape: Literal["exp", "linear"] = "exp"
    failure_penalty: float = 200.0
    track_weight: float = 0.0            # the tracking term's weight at touchdown (0: off)
    track_height_m: float = 0.4          # the tracking band: below this height above the pad top
    track_scale_m: float = 0.05          # horizontal error that costs one track_weight
    track_speed_scale_mps: float = 0.2   # horizontal relative speed that costs one track_weight
    time_cost_per_s: float = 0.0         # reward lost per second of flight (0: off)
    touchdown_speed_allow_mps: float = 0.3     # a landing that reaches the pad this fast or slower pays in full
    touchdown_speed_cost_per_mps: float = 0.0  # landing reward lost per m/s of touchdown speed above it (0: off)
    brake_allow_mps: float = 0.1         # downward relative speed allowed at the pad's level (late-braking price)
    brake_allow_per_s: float = 4.0       # ... plus this much per metre of height above it (m/s per m)
    brake_cost_per_m: float = 0.0        # reward lost per (m/s over the slope) x s, i.e. per m (0: off)
    brake_free_hover_fraction: float = 0.0   # drones hovering at or below this fraction of full thrust pay no brake price
    brake_full_hover_fraction: float = 0.0   # ... from this one on they pay it in full (both 0: every drone in full)

    def __post_init__(self) -> None:
        for name in ("far_distance_m", "near_distance_m", "zeta_per_m2", "below_height_m",
                     "v_allow0_mps", "landed_bonus", "landed_bonus_min", "landing_precision_scale_m",
                     "failure_penalty", "track_height_m", "track_scale_m", "track_speed_scale_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RewardParams.{name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.time_cost_per_s) and self.time_cost_per_s >= 0):
            raise ValueError(f"RewardParams.time_cost_per_s must be a number >= 0 (0: off), got {self.time_cost_per_s!r}")
        for name in ("touchdown_speed_allow_mps", "touchdown_speed_cost_per_mps", "brake_allow_mps",
                     "brake_allow_per_s", "brake_cost_per_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"RewardParams.{name} must be a number >= 0, got {v!r}")
        lo, hi = self.brake_free_hover_fraction, self.brake_full_hover_fraction
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= 1.0):
            raise ValueError("RewardParams.brake_free_hover_fraction and brake_full_hover_fraction must satisfy "
                             f"0 <= free <= full <= 1 (hover thrust fractions), got {lo!r} and {hi!r}")
        if not (math.isfinite(self.track_weight) and self.track_weight >= 0):
            raise ValueError(f"RewardParams.track_weight must be a number >= 0 (0: off), got {self.track_weight!r}")
        if self.landing_bonus_shape not in ("exp", "linear"):
            raise ValueError(f"RewardParams.landing_bonus_shape must be 'exp' or 'linear', got {self.landing_bonus_shape!r}")
        if self.landed_bonus_min > self.landed_bonus:
            raise ValueError("RewardParams.landed_bonus_min must not exceed landed_bonus")
        if self.near_distance_m >= self.far_distance_m:
            raise ValueError("RewardParams.near_distance_m must be below far_distance_m")

    def brake_weight(self, hover_fraction: float) -> float:
        """How much of the late-braking price a drone hovering at `hover_fraction` of its full
        thrust pays (0..1): 0 at or below brake_free_hover_fraction, 1 from brake_full_hover_fraction."""
        if not (math.isfinite(hover_fraction) and hover_fraction > 0):
            raise ValueError(f"a hover thrust fraction must be a positive number, got {hover_fraction!r}")
        lo, hi = self.brake_free_hover_fraction, self.brake_full_hover_fraction
        if hover_fraction >= hi:
            return 1.0
        if hover_fraction <= lo:
            return 0.0
        return (hover_fraction - lo) / (hi - lo)


@dataclass(frozen=True, slots=True)
class RewardTerms:
    """One step's reward and the parts it came from (for logs and tests)."""

    reward: float
    case: Case
    distance_m: float          # R
    height_m: float            # h, drone above the pad top
    horizontal_m: float        # rho
    potential: float           # U
    speed_term: float          # Delta (<= 0)
    closing_mps: float         # rate at which R shrinks (> 0: getting closer)
    tracking_term: float = 0.0  # the tracking band's price (<= 0; 0 outside the band or when off)
    braking_term: float = 0.0   # the late-braking price (<= 0, outside the tanh; 0 when off)


def _vec3(v: Sequence[float], what: str) -> tuple[float, float, float]:
    if len(v) != 3:
        raise ValueError(f"{what} must have 3 components (x, y, z), got {len(v)}")
    x, y, z = (float(c) for c in v)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"{what} has a non-finite component: {tuple(v)}")
    return x, y, z


def step_reward(drone_position_m: Sequence[float], drone_velocity_mps: Sequence[float],
                pad_position_m: Sequence[float], pad_velocity_mps: Sequence[float], *,
                pad_half_size_m: float, previous_distance_m: float | None, dt_s: float,
                params: RewardParams = RewardParams(), brake_weight: float = 1.0) -> RewardTerms:
    """The per-step reward for the drone's state after a policy step of `dt_s` seconds.

    `pad_position_m` is the centre of the pad's top face; `previous_distance_m` is R one step
    earlier (None on the first step: no closing term); `brake_weight` (0..1) scales the late-braking
    price (`RewardParams.brake_weight` of the episode's drone).
    """
    if not (math.isfinite(brake_weight) and 0.0 <= brake_weight <= 1.0):
        raise ValueError(f"brake_weight must be in [0, 1], got {brake_weight!r}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    if not (math.isfinite(pad_half_size_m) and pad_half_size_m > 0):
        raise ValueError(f"pad_half_size_m must be positive, got {pad_half_size_m!r}")
    px, py, pz = _vec3(drone_position_m, "drone_position_m")
    vx, vy, vz = _vec3(drone_velocity_mps, "drone_velocity_mps")
    tx, ty, tz = _vec3(pad_position_m, "pad_position_m")
    ux, uy, uz = _vec3(pad_velocity_mps, "pad_velocity_mps")
    ex, ey, ez = px - tx, py - ty, pz - tz
    horizontal = math.hypot(ex, ey)
    distance = math.sqrt(ex * ex + ey * ey + ez * ez)
    closing = 0.0 if previous_distance_m is None else (previous_distance_m - distance) / dt_s
    potential = 0.5 * params.zeta_per_m2 * distance * distance   # + U_repulsive (= 0)
    rel_speed = math.sqrt((vx - ux) ** 2 + (vy - uy) ** 2 + (vz - uz) ** 2)
    allowed = params.v_allow0_mps + params.v_allow_per_m * distance
    speed_term = -params.delta_s_per_m * max(0.0, rel_speed - allowed)
    half = pad_half_size_m - params.edge_margin_m
    over_pad = abs(ex) <= half and abs(ey) <= half
    tracking = 0.0
    if params.track_weight > 0.0 and ez < params.track_height_m:
        ramp = min(1.0, 1.0 - ez / params.track_height_m)     # 0 at the band's top, 1 at the pad top
        rel_xy = math.hypot(vx - ux, vy - uy)
        tracking = -params.track_weight * ramp * (horizontal / params.track_scale_m
                                                  + rel_xy / params.track_speed_scale_mps)

    case: Case
    if distance > params.far_distance_m:
        case, value = "far", math.tanh(params.gamma)
    elif ez < params.below_height_m and not over_pad:
        case, value = "below", math.tanh(-potential - params.beta + speed_term)
    elif distance < params.near_distance_m:
        case, value = "target", math.tanh(-potential + speed_term + tracking)
    else:
        case, value = "approach", math.tanh(params.alpha_s_per_m * closing - potential + speed_term + tracking)
    if case in ("far", "below"):
        tracking = 0.0
    braking = 0.0
    if params.brake_cost_per_m > 0.0 and brake_weight > 0.0 and ez >= 0.0:
        descent = uz - vz                                       # downward speed relative to the pad
        over_slope = descent - (params.brake_allow_mps + params.brake_allow_per_s * ez)
        braking = -params.brake_cost_per_m * brake_weight * max(0.0, over_slope) * dt_s
    value += braking - params.time_cost_per_s * dt_s
    return RewardTerms(value, case, distance, ez, horizontal, potential, speed_term, closing, tracking, braking)


def terminal_reward(outcome: Outcome, *, precision_m: float | None = None, pad_half_size_m: float,
                    params: RewardParams = RewardParams(), touchdown_speed_mps: float | None = None) -> float:
    """Extra reward when an episode ends: landed (by precision, less the price of a hard touchdown
    where `touchdown_speed_mps` is given and the price is on), failed, or timed out (0)."""
    if outcome == "landed":
        if precision_m is None or not math.isfinite(precision_m) or precision_m < 0:
            raise ValueError(f"a landing needs its precision (m, >= 0), got {precision_m!r}")
        hard = 0.0
        if params.touchdown_speed_cost_per_mps > 0.0 and touchdown_speed_mps is not None:
            if not math.isfinite(touchdown_speed_mps):
                raise ValueError(f"a landing's touchdown speed must be a number (m/s), got {touchdown_speed_mps!r}")
            hard = params.touchdown_speed_cost_per_mps * max(0.0, touchdown_speed_mps - params.touchdown_speed_allow_mps)
        if params.landing_bonus_shape == "linear":
            return params.landed_bonus * (1.0 - 0.5 * min(1.0, precision_m / pad_half_size_m)) - hard
        spread = params.landed_bonus - params.landed_bonus_min
        return params.landed_bonus_min + spread * math.exp(-precision_m / params.landing_precision_scale_m) - hard
    if outcome == "failed":
        return -params.failure_penalty
    if outcome == "timeout":
        return 0.0
    raise ValueError(f"unknown episode outcome {outcome!r}; expected 'landed', 'failed' or 'timeout'")
