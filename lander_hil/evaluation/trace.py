"""The one trace recorder: a row per control tick for the judge (evaluation/judge.py).

Eval, the gymnasium env and a flight's end-of-flight summary all record their trace here; only the
source of the truth differs:

* `WorldTruth`: the simulated world's own state (eval, env), with pad-contact flags;
* `PilotEstimates`: the Pilot's mocap estimates (a real flight or a dry run: what the mocap saw),
  rows only from the mission start, no contact flags (nothing senses contact on real hardware).

Rows are kept as plain tuples of what the source already holds (no per-tick conversions) and are
packed into float arrays every `TRACE_CHUNK_ROWS` rows, so a long flight costs 8 bytes a value
(19 values, 152 bytes a tick: 0.9 MiB a minute at 100 Hz) and the packing costs what building the
arrays once at the end would.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from lander_hil.evaluation.judge import EpisodeTrace

__all__ = ["TraceRecorder", "TruthSource", "WorldTruth", "PilotEstimates", "CONTACT_QUERY_MARGIN_M",
           "TRACE_CHUNK_ROWS"]

#: Contact with the pad is only asked of pybullet when the drone's centre is within this distance (m)
#: of the pad's top face (vertically) or edges (horizontally): the airframe's collision cylinder has a
#: 0.06 m radius, so beyond it there cannot be a contact point and the flag is False without the call.
CONTACT_QUERY_MARGIN_M = 0.25
#: Rows kept as tuples before they are packed into arrays (bounds a long flight's memory).
TRACE_CHUNK_ROWS = 1024

#: One row: (t, drone position, drone velocity, drone orientation (x, y, z, w), pad top-face centre,
#: pad velocity, motors cut, on-pad contact).
TraceRow = tuple[float, Any, Any, Any, Any, Any, bool, bool]


class TruthSource(Protocol):
    """Where the recorder reads each tick's truth from."""

    #: Whether rows carry a real contact flag (False: the trace's on_pad_contact is None).
    has_contact: bool

    def row(self, now: float, motors_off: bool) -> TraceRow | None:
        """This tick's row, or None when there is nothing to record yet."""
        ...


class WorldTruth:
    """The simulated world's truth (sim/world.py's World): the eval and env source."""

    __slots__ = ("world", "_margin")
    has_contact = True

    def __init__(self, world: Any) -> None:
        self.world = world
        self._margin = world.pad_half_size_m + CONTACT_QUERY_MARGIN_M

    def row(self, now: float, motors_off: bool) -> TraceRow:
        world = self.world
        pos, orn, vel, _ = world.drone_raw()
        pp, pv = world.pad_raw()
        m = self._margin
        contact = (pos[2] - pp[2] < CONTACT_QUERY_MARGIN_M and abs(pos[0] - pp[0]) < m
                   and abs(pos[1] - pp[1]) < m and world.drone_on_pad())
        return (now, pos, vel, orn, pp, pv, motors_off, contact)


class PilotEstimates:
    """What the Pilot's estimator made of the mocap (core/pilot.py's Pilot, after its tick): the
    source of a real flight's or a dry run's landing metrics.  No rows before the mission start or
    while either body has no estimate."""

    __slots__ = ("pilot",)
    has_contact = False

    def __init__(self, pilot: Any) -> None:
        self.pilot = pilot

    def row(self, now: float, motors_off: bool) -> TraceRow | None:
        pilot = self.pilot
        d, p = pilot.drone, pilot.pad
        if d is None or p is None or pilot.mission_start is None:
            return None
        return (now, d.position, d.velocity, d.orientation, p.position, p.velocity, motors_off, False)


def _pack(rows: list[TraceRow]) -> tuple[np.ndarray, ...]:
    t, dpos, dvel, dq, ppos, pvel, cut, contact = zip(*rows) if rows else ((),) * 8

    def arr(col: tuple, width: int) -> np.ndarray:
        return np.array(col, dtype=float).reshape(-1, width)

    return (np.array(t, dtype=float), arr(dpos, 3), arr(dvel, 3), arr(dq, 4), arr(ppos, 3), arr(pvel, 3),
            np.array(cut, dtype=bool), np.array(contact, dtype=bool))


class TraceRecorder:
    """A row per control tick from `source`, the judge's `EpisodeTrace` at the end."""

    __slots__ = ("source", "_row", "_rows", "_packed", "_count")

    def __init__(self, source: TruthSource) -> None:
        self.source = source
        self._row = source.row
        self._rows: list[TraceRow] = []
        self._packed: list[tuple[np.ndarray, ...]] = []
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def record(self, now: float, motors_off: bool) -> None:
        """This tick (`now` s): its row, with whether the motors have been cut."""
        row = self._row(now, motors_off)
        if row is None:
            return
        rows = self._rows
        rows.append(row)
        self._count += 1
        if len(rows) >= TRACE_CHUNK_ROWS:
            self._packed.append(_pack(rows))
            self._rows = []

    def trace(self, events: list[dict[str, Any]], mission_start: float | None) -> EpisodeTrace:
        """Everything recorded so far as the judge's trace, with the mission's events."""
        parts = [*self._packed, _pack(self._rows)]
        cols = [np.concatenate([p[i] for p in parts]) for i in range(8)]
        contact = cols[7] if self.source.has_contact else None
        return EpisodeTrace(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6], contact,
                            events, mission_start)
