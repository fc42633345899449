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
from lander_hil.core.controllers import PolicyController, TrackerController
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
    assert late.success, late.outcome        # caught at 120 deg/s the tracker still recovers (at 180 it cannot)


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
    # side-to-side throw of its setpoint is outside the envelope
    run = fly(tmp_path, "--flight", "spl", "--controller", "fault_policies:destabilising_assured", extra_path=TESTS)
    handover = run.first(HANDOVER_EVENT)
    assert "left the envelope" in handover["reason"] and handover["data"]["check"] == "setpoint jump"
    body = load_flight("spl").mocap.drone_body
    tilts = [tilt_from_quat((r["qx"], r["qy"], r["qz"], r["qw"])) for r in run.log.rows("mocap") if r["body"] == body]
    assert tilts and max(tilts) < math.radians(STATED_TILT_DEG)
    assert run.log.summary["assurance_handovers"] == 1
    assert run.rc == 0, run.output[-2000:]
