"""Runtime assurance: a policy that destabilises the drone is caught, and the tracker lands it.

The destabilising policy (tests/fault_policies.py BangBang) throws its setpoint from side to side
at the period that resonates with a heavy drone with weak propellers and slow (150 ms) motors:
alone it flips that drone upside down.  Inside the flight's envelope it must be caught before
the drone tilts past STATED_TILT_DEG, in the eval loop and in a dry run.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fault_policies import BangBang
from fly_harness import fly
from lander_hil.config.flight import load_flight
from lander_hil.core.assurance import HANDOVER_EVENT, AssuredController, assured, with_assurance
from lander_hil.config.flight import AssuranceConfig
from lander_hil.core.controllers import PolicyController, TrackerController
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.types import PositionSetpoint
from lander_hil.types import tilt_from_quat
from lander_hil.evaluation.judge import WorldFacts, judge_episode
from lander_hil.evaluation.runner import episode_seed, run_episode_in_rig
from lander_hil.sim.rig import SimRig
from lander_hil.sim.variation import AirframeVariation

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
#: The promise: a destabilising policy is handed over before the drone tilts past this.
STATED_TILT_DEG = 45.0
HEAVY_WEAK_SLOW = AirframeVariation(mass_factor=1.3, kf_factor=0.92, motor_tau_up_s=0.15, motor_tau_down_s=0.15)


def _eval_episode(controller, flight):  # noqa: ANN001, ANN202
    rig = SimRig(flight, episode_seed(1, "spl", 0), airborne_start=True)
    HEAVY_WEAK_SLOW.apply(rig.world)
    try:
        run = run_episode_in_rig(rig, flight, controller)
        return run, judge_episode(run.trace, WorldFacts(rig.world.pad_half_size_m, flight.episode_s))
    finally:
        rig.close()


def test_destabilising_policy_flips_the_drone_alone_and_is_caught_inside_the_envelope() -> None:
    flight = load_flight("spl")
    _, alone = _eval_episode(PolicyController(BangBang()), flight)
    assert alone.peak_tilt_rad > math.radians(90), "the fault policy must be dangerous without assurance"

    run, guarded = _eval_episode(assured(PolicyController(BangBang()), flight), flight)
    handovers = [e for e in run.events if e["kind"] == HANDOVER_EVENT]
    assert len(handovers) == 1 and "tracker flies from here" in handovers[0]["reason"]
    assert guarded.peak_tilt_rad < math.radians(STATED_TILT_DEG)
    assert guarded.success, guarded.outcome                    # the tracker landed it

    # with only the attitude checks (no setpoint-jump or cone check) it is still caught in time
    cfg = flight.controller.assurance.model_copy(update={"max_setpoint_jump_m": 10.0, "cone_slope": 0.0})
    ctl = AssuredController(PolicyController(BangBang()), TrackerController(flight.controller.tracker), cfg,
                            pad_half_size_m=flight.pad.size_m / 2)
    run, late = _eval_episode(ctl, flight)
    assert ctl.handover is not None and ctl.handover.data["check"] in ("tilt", "tilt rate")
    tilt_at_handover = max(tilt_from_quat(q) for t, q in zip(run.trace.t, run.trace.drone_orientation)
                           if t <= ctl.handover.t)
    assert tilt_at_handover < math.radians(STATED_TILT_DEG)
    assert late.success, late.outcome        # caught at the tilt-rate limit the tracker still recovers


def test_a_good_policy_is_never_handed_over_and_off_means_off() -> None:
    from lander_hil.policy.model_file import SHIPPED_MODEL_PATH, load_policy

    flight = load_flight("lmpl")
    policy = load_policy(SHIPPED_MODEL_PATH)
    rig = SimRig(flight, episode_seed(0, "lmpl", 0), airborne_start=True)
    try:
        run = run_episode_in_rig(rig, flight, assured(PolicyController(policy), flight))
    finally:
        rig.close()
    assert HANDOVER_EVENT not in [e["kind"] for e in run.events]
    assert isinstance(assured(PolicyController(policy), with_assurance(flight, "off")), PolicyController)


@pytest.mark.slow
def test_dry_run_hands_a_destabilising_policy_to_the_tracker_and_lands(tmp_path: Path) -> None:
    # the real-time loop of `fly` (sim over CRTP + VRPN) on the nominal drone: the policy's first
    # side-to-side throw of its setpoint at the approach height is outside the envelope
    run = fly(tmp_path, "--flight", "spl", "--controller", "fault_policies:destabilising_assured", extra_path=TESTS)
    handover = run.first(HANDOVER_EVENT)
    assert "left the envelope" in handover["reason"] and handover["data"]["check"] == "setpoint jump"
    body = load_flight("spl").mocap.drone_body
    tilts = [tilt_from_quat((r["qx"], r["qy"], r["qz"], r["qw"])) for r in run.log.rows("mocap") if r["body"] == body]
    assert tilts and max(tilts) < math.radians(STATED_TILT_DEG)
    assert run.log.summary["assurance_handovers"] == 1
    assert run.rc == 0, run.output[-2000:]


class _Fixed:
    """A controller that returns the setpoint it is told to (for sans-I/O checks of the envelope)."""

    def __init__(self, name: str, x: float = 0.0) -> None:
        self.name, self.x = name, x

    def reset(self) -> None:
        pass

    def command(self, now, drone, pad):  # noqa: ANN001, ANN201
        return PositionSetpoint(self.x, 0.0, 1.0, 0.0)


def _estimate(t: float, roll_rate_dps: float = 0.0, z: float = 1.0, x: float = 0.0) -> DroneEstimate:
    return DroneEstimate(t, (x, 0.0, z), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0),
                         (math.radians(roll_rate_dps), 0.0, 0.0), t)


_PAD = PadEstimate(0.0, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)


def test_the_default_envelope_hands_over_past_75_deg_s_of_tilt_rate_and_the_tracker_flies_from_then() -> None:
    # a heavy drone with weak propellers and slow motors oscillates past ~100 deg/s by itself once it
    # passes ~80: the default limit must catch it before (handed over at 80-120 it flipped)
    cfg = AssuranceConfig()
    assert cfg.max_tilt_rate_dps == 75.0
    ctl = AssuredController(_Fixed("policy", 0.3), _Fixed("tracker", -0.2), cfg, pad_half_size_m=0.15)
    assert ctl.command(0.00, _estimate(0.00, 74.0), _PAD).x == 0.3 and not ctl.handed_over
    assert ctl.command(0.01, _estimate(0.01, 76.0), _PAD).x == -0.2
    assert ctl.handed_over and ctl.active == "tracker"
    assert ctl.handover is not None and ctl.handover.data == {"check": "tilt rate", "value": 76.0, "limit": 75.0,
                                                              "unit": "deg/s"}
    assert [e.kind for e in ctl.drain_events()] == [HANDOVER_EVENT]
    assert ctl.command(0.02, _estimate(0.02, 0.0), _PAD).x == -0.2     # for good, even once calm again
    assert ctl.drain_events() == []


def test_setpoint_jumps_hand_over_high_above_the_pad_but_not_in_the_last_corrections_over_it() -> None:
    # with 30 ms mocap latency and 3 mm noise the shipped policy's setpoint moves 0.6-1.1 m between
    # decisions in its last 0.4 m over the pad, and it lands: no reason to hand over there
    cfg = AssuranceConfig()
    assert (cfg.max_setpoint_jump_m, cfg.setpoint_jump_min_height_m) == (0.7, 0.5)
    low = _PAD.position[2] + 0.4
    policy = _Fixed("policy", 0.0)
    ctl = AssuredController(policy, _Fixed("tracker"), cfg, pad_half_size_m=0.15)
    for i, x in enumerate((0.0, 0.55, -0.55, 0.5)):
        policy.x = x
        ctl.command(0.01 * i, _estimate(0.01 * i, z=low), _PAD)
    assert not ctl.handed_over
    policy.x = -0.3                                   # 0.8 m, with the drone 0.6 m above the pad
    ctl.command(0.04, _estimate(0.04, z=low + 0.2), _PAD)
    assert ctl.handed_over and ctl.handover.data["check"] == "setpoint jump"
    assert ctl.handover.data["value"] == pytest.approx(0.8)


def test_a_rate_spike_while_the_drone_touches_down_on_the_pad_is_not_a_hand_over() -> None:
    # contact with the pad top shakes the rate estimate in the ticks before the motor cut (eval seed 1,
    # CTL: 77-83 deg/s 30-40 ms before the cut); off the pad, or higher, the same rate hands over
    flight = load_flight("ctl")
    top, touchdown = _PAD.position[2], flight.landing.touchdown_height_m
    ctl = assured(PolicyController(BangBang()), flight)
    ctl.primary, ctl.fallback = _Fixed("policy", 0.0), _Fixed("tracker")    # sans-I/O stand-ins
    ctl.command(0.00, _estimate(0.00, 200.0, z=top + touchdown / 2), _PAD)
    assert not ctl.handed_over
    ctl.command(0.01, _estimate(0.01, 200.0, z=top + 2 * touchdown), _PAD)
    assert ctl.handed_over and ctl.handover.data["check"] == "tilt rate"


def test_a_drone_handed_over_below_the_approach_cone_may_close_in_but_not_sink_deeper() -> None:
    # a takeoff beside a distant pad hands the policy a drone below the cone (3.6 m away, slope 0.3
    # beyond the pad edge + margin: 1.0 m over the pad top needed; it is 0.2 m lower): that is where
    # the policy was given the drone, not its doing
    cfg = AssuranceConfig()
    top = _PAD.position[2]
    start_x = 3.6
    need = cfg.cone_slope * (start_x - 0.15 - cfg.cone_margin_m)
    z0 = top + need - 0.2                                # 0.2 m below the cone at the hand-over
    ctl = AssuredController(_Fixed("policy"), _Fixed("tracker"), cfg, pad_half_size_m=0.15)
    t, x, z = 0.0, start_x, z0
    for _ in range(200):                                 # level flight towards the pad at 1 m/s, 5 mm noise
        ctl.command(t, _estimate(t, x=x, z=z + 0.005 * math.sin(40 * t)), _PAD)
        t, x = t + 0.01, x - 0.01
    assert not ctl.handed_over                           # closing in: the deficit only shrinks
    for _ in range(100):                                 # then sinking at 1 m/s, still outside the cone
        ctl.command(t, _estimate(t, x=x, z=z), _PAD)
        t, z = t + 0.01, z - 0.01
        if ctl.handed_over:
            break
    assert ctl.handed_over and ctl.handover.data["check"] == "height below the approach cone"
    # a drone handed over inside the cone has no allowance at all: below it is outside at once
    strict = AssuredController(_Fixed("policy"), _Fixed("tracker"), cfg, pad_half_size_m=0.15)
    strict.command(0.0, _estimate(0.0, x=start_x, z=top + need + 0.05), _PAD)
    assert not strict.handed_over
    strict.command(0.01, _estimate(0.01, x=start_x, z=top + need - 0.01), _PAD)
    assert strict.handed_over and strict.handover.data["limit"] == 0.0
