"""The one trace recorder: rows per tick from a truth source, the judge's trace at the end."""

from __future__ import annotations

import tracemalloc

import numpy as np

from lander_hil.config.flight import load_flight
from lander_hil.core.control_step import control_tick
from lander_hil.core.controllers import TrackerController
from lander_hil.core.pilot import Pilot
from lander_hil.evaluation.judge import WorldFacts, judge_episode
from lander_hil.evaluation.trace import TRACE_CHUNK_ROWS, PilotEstimates, TraceRecorder

from pointmass_drone import PointMassRig


class _PointMassPort:
    """The point-mass drone as a DronePort (no telemetry)."""

    def __init__(self, rig):
        self.rig = rig

    def send_setpoint(self, now, sp):
        self.rig.command_position(now, sp.x, sp.y, sp.z)

    def send_stop(self, now):
        self.rig.command_stop(now)

    send_emergency_stop = send_stop

    def telemetry(self, now):
        return None


class _CountingSource:
    """Rows whose every value says which tick it is (fresh tuples each tick, as estimates are)."""

    has_contact = True

    def row(self, now, motors_off):
        i = float(now)
        return (now, (i, i + 1, i + 2), (i, -i, 0.5 * i), (0.0, 0.0, 0.0, 1.0), (i, 0.0, 0.5), (1.0, 0.0, 0.0),
                motors_off, int(now) % 2 == 0)


def test_rows_packed_in_chunks_come_back_exactly_as_recorded():
    rec, n = TraceRecorder(_CountingSource()), 2 * TRACE_CHUNK_ROWS + 17
    for i in range(n):
        rec.record(float(i), i >= n - 5)
    tr = rec.trace([{"kind": "x"}], 3.0)
    i = np.arange(n, dtype=float)
    assert len(rec) == n and tr.t.tolist() == i.tolist()
    np.testing.assert_array_equal(tr.drone_position, np.stack([i, i + 1, i + 2], axis=1))
    np.testing.assert_array_equal(tr.drone_velocity, np.stack([i, -i, 0.5 * i], axis=1))
    assert tr.drone_orientation.shape == (n, 4) and tr.pad_position[-1].tolist() == [n - 1, 0.0, 0.5]
    assert tr.motors_cut.sum() == 5 and tr.motors_cut[-5:].all()
    assert tr.on_pad_contact.tolist() == [k % 2 == 0 for k in range(n)]
    assert tr.events == [{"kind": "x"}] and tr.mission_start == 3.0


def test_a_long_flight_costs_about_8_bytes_a_value():
    # a 10-minute flight at 100 Hz: 60000 rows of 19 values
    rec = TraceRecorder(_CountingSource())
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for i in range(60_000):
            rec.record(float(i), False)
        held = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert held / 60_000 < 250, f"{held / 60_000:.0f} bytes a tick"


def test_pilot_estimates_judge_a_point_mass_landing_from_what_the_mocap_saw():
    flight = load_flight("spl")
    pilot = Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=True)
    rig = PointMassRig()
    port = _PointMassPort(rig)
    rec = TraceRecorder(PilotEstimates(pilot))
    rec.record(0.0, False)                  # before any tick: no estimates, no mission: no row
    assert len(rec) == 0
    cut = False
    while not pilot.state.finished and rig.t < 30.0:
        for s in rig.advance(0.01):
            pilot.on_mocap(s)
        decision = control_tick(pilot, port, rig.t)
        cut = cut or decision.stop_motors
        rec.record(rig.t, cut)
    tr = rec.trace([e.as_dict() for e in pilot.events], pilot.mission_start)
    assert tr.on_pad_contact is None                 # nothing senses contact in a real flight
    assert tr.t[0] >= pilot.mission_start and len(tr.t) == len(rec)
    assert tr.drone_position[-1].tolist() == list(pilot.drone.position)
    result = judge_episode(tr, WorldFacts(pad_half_size_m=flight.pad.size_m / 2, episode_s=flight.episode_s))
    assert result.success, result.outcome
    offset = next(e for e in pilot.events if e.kind == "motor_cut").data["offset_m"]
    assert abs(result.precision_m - float(np.hypot(*offset))) < 0.01
