"""The controller deadline without a drone: the Pilot's decisions on late answers, and the worker thread."""

import threading
import time

import pytest

from lander_hil.config.flight import load_flight, parse_flight
from lander_hil.core.controllers import TrackerController
from lander_hil.core.events import MissionState
from lander_hil.core.pilot import Pilot
from lander_hil.service.controller_worker import ControllerWorker

from pointmass_drone import PointMassRig


def _fly_split(pilot, rig, answer, duration_s=20.0, dt=0.01):
    """Drive the Pilot as the flight service does (begin_tick / finish_tick); `answer(now)` plays the
    executor: a setpoint, ("late", asked_at), ("waited", asked_at) (late on a busy machine) or ("error", exc)."""
    decisions = []
    while rig.t < duration_s and not pilot.state.finished:
        for s in rig.advance(dt):
            pilot.on_mocap(s)
        now = rig.t
        if pilot.begin_tick(now):
            got = answer(now)
            if isinstance(got, tuple) and got[0] in ("late", "waited"):
                d = pilot.finish_tick(now, late_since=got[1], overran=got[0] == "late")
            elif isinstance(got, tuple):
                d = pilot.finish_tick(now, error=got[1])
            else:
                d = pilot.finish_tick(now, got)
        else:
            d = pilot.finish_tick(now)
        if d.stop_motors:
            rig.command_stop(now)
        elif d.setpoint is not None:
            rig.command_position(now, d.setpoint.x, d.setpoint.y, d.setpoint.z)
        decisions.append(d)
    return decisions


def _pilot(**safety):
    flight = parse_flight({"scenario": "spl", "safety": safety}) if safety else load_flight("spl")
    return Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=True)


def test_the_split_tick_flies_exactly_like_the_inline_tick():
    inline, split = _pilot(), _pilot()
    rig_a, rig_b = PointMassRig(), PointMassRig()
    from pointmass_drone import fly
    a = fly(inline, rig_a)
    b = _fly_split(split, rig_b, lambda now: split.controller.command(now, split.drone, split.pad))
    assert [d.setpoint for d in a] == [d.setpoint for d in b]
    assert inline.touchdown_where == split.touchdown_where == "pad"


def test_one_overrun_holds_that_tick_only():
    pilot, rig = _pilot(), PointMassRig()
    late_at = []

    def answer(now):
        if 1.0 <= now < 1.01 and not late_at:
            late_at.append(now)
            return ("late", now)                 # this call missed its budget, then answered
        return pilot.controller.command(now, pilot.drone, pilot.pad)

    decisions = _fly_split(pilot, rig, answer)
    i = next(i for i, d in enumerate(decisions) if any(e.kind == "controller_overrun" for e in d.events))
    assert decisions[i].setpoint == decisions[i - 1].setpoint        # held the last setpoint
    assert "tracker did not answer within its 5.0 ms budget" in decisions[i].events[0].reason
    assert pilot.touchdown_where == "pad" and "controller_overruns" not in [e.kind for e in pilot.events]


def test_repeated_overruns_land_without_the_controller():
    pilot, rig = _pilot(controller_overruns_to_land=3), PointMassRig()
    asked = []

    def answer(now):
        if now >= 1.0:                               # every call from now on misses its budget
            asked.append(now)
            return ("late", now)
        return pilot.controller.command(now, pilot.drone, pilot.pad)

    _fly_split(pilot, rig, answer)
    kinds = [e.kind for e in pilot.events]
    land = next(e for e in pilot.events if e.kind == "controller_overruns")
    assert "overran its 5.0 ms budget 3 times in 1 s" in land.reason
    assert len(asked) == 3                            # never asked again once landing
    assert kinds.index("controller_overruns") < kinds.index("motor_cut") and rig.stopped


def test_a_call_that_never_returns_lands_after_the_fault_hold():
    pilot, rig = _pilot(controller_fault_hold_s=0.3), PointMassRig()
    hung_since = []

    def answer(now):
        if now >= 1.0:
            hung_since.append(hung_since[0] if hung_since else now)
            return ("late", hung_since[0])           # the same call, still running
        return pilot.controller.command(now, pilot.drone, pilot.pad)

    decisions = _fly_split(pilot, rig, answer)
    hung = next(e for e in pilot.events if e.kind == "controller_hung")
    assert hung.t - hung_since[0] == pytest.approx(0.3, abs=0.011)
    overruns = [e for e in pilot.events if e.kind == "controller_overrun"]
    assert len(overruns) == 1                         # one late call counts once
    held = [d.setpoint for d in decisions if d.state is MissionState.APPROACH and d.setpoint][-1]
    assert held is not None and pilot.touchdown_at is not None


def test_answers_late_only_because_the_machine_is_busy_hold_but_never_land():
    pilot, rig = _pilot(controller_overruns_to_land=3), PointMassRig()

    def answer(now):
        if 1.0 <= now < 1.5 and int(now * 100) % 2:       # every other call, for half a second
            return ("waited", now)
        return pilot.controller.command(now, pilot.drone, pilot.pad)

    _fly_split(pilot, rig, answer)
    kinds = [e.kind for e in pilot.events]
    assert "controller_late" in kinds and "controller_overrun" not in kinds
    assert "controller_overruns" not in kinds and pilot.touchdown_where == "pad"
    assert pilot.controller_waits >= 20


class _Sleepy:
    name = "sleepy"

    def __init__(self):
        self.delay_s = 0.0
        self.release = threading.Event()

    def command(self, now, drone, pad):
        if self.delay_s < 0:
            self.release.wait()
        time.sleep(max(self.delay_s, 0.0))
        return ("setpoint", now)


def test_the_worker_answers_in_time_reports_late_calls_and_never_blocks_longer_than_the_budget():
    ctl = _Sleepy()
    worker = ControllerWorker(ctl)
    assert worker.ask(1.0, None, None, 0.5) == (("setpoint", 1.0), None, None, False)
    ctl.delay_s = -1                                   # blocked (no CPU used) until released
    t0 = time.monotonic()
    assert worker.ask(2.0, None, None, 0.02) == (None, None, 2.0, False)   # late, but not its CPU
    assert worker.ask(2.01, None, None, 0.02) == (None, None, 2.0, False)  # still the old call: no wait
    assert time.monotonic() - t0 < 0.5 and worker.stuck
    ctl.delay_s = 0.0
    ctl.release.set()
    time.sleep(0.05)
    assert worker.ask(3.0, None, None, 0.5) == (("setpoint", 3.0), None, None, False)   # the late one dropped
    assert worker.late_answers == 1 and not worker.stuck
    worker.close()


def test_the_worker_hands_back_the_controllers_exception():
    class Boom:
        def command(self, now, drone, pad):
            raise ZeroDivisionError("boom")
    worker = ControllerWorker(Boom())
    answer, error, late, _ = worker.ask(1.0, None, None, 0.5)
    assert answer is None and isinstance(error, ZeroDivisionError) and late is None
    worker.close()


def test_only_controllers_that_cannot_block_run_inline_and_they_overrun_like_the_others(tmp_path):
    from fault_controllers import raising
    from lander_hil.core.controllers import PolicyController
    from lander_hil.policy.model_file import SHIPPED_MODEL_PATH, load_policy
    from lander_hil.service.controller_worker import (ControllerWorker, InlineController,
                                                      controller_runner, runs_inline)

    flight = load_flight("spl")
    tracker = TrackerController(flight.controller.tracker)
    assert runs_inline(tracker) and runs_inline(PolicyController(load_policy(SHIPPED_MODEL_PATH)))
    assert not runs_inline(raising(flight)) and not runs_inline(_Sleepy())   # a subclass, your own
    worker = controller_runner(_Sleepy())
    assert isinstance(worker, ControllerWorker)
    worker.close()
    busy = _Busy()
    inline = InlineController(busy)
    assert inline.ask(1.0, None, None, 0.005) == (("setpoint", 1.0), None, None, False)
    busy.cpu_s = 0.01                                  # 10 ms of CPU: over a 5 ms budget
    assert inline.ask(2.0, None, None, 0.005) == (None, None, 2.0, True)


def test_a_worker_call_computing_past_its_budget_is_an_overrun():
    busy = _Busy()
    busy.cpu_s = 0.2
    worker = ControllerWorker(busy)
    _, _, late, overran = worker.ask(1.0, None, None, 0.005)
    assert late == 1.0                                 # (it may not have had 5 ms of CPU yet)
    time.sleep(0.05)
    _, _, late, overran = worker.ask(1.01, None, None, 0.005)
    assert late == 1.0 and overran                     # busy with the same call, well past 5 ms of CPU
    worker.close()


class _Busy:
    name = "busy"
    cpu_s = 0.0

    def command(self, now, drone, pad):
        until = time.thread_time() + self.cpu_s
        while time.thread_time() < until:
            pass
        return ("setpoint", now)
