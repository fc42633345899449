"""Timing figures measured all through a flight: loop period, mocap-to-setpoint latency, body ages.

Definitions (all on `time.monotonic()`, seconds; printed in ms):

* **latency**: from a drone mocap datagram's arrival (`MocapSample.received_at`) to the first
  position-setpoint datagram handed to the link after the Pilot has seen that sample.  Each
  sample counts once; a sample superseded before any tick does not count.
* **compute**: from the tick's wake-up to the setpoint handed to the link (Pilot + link call).
* **period**: between consecutive tick wake-ups; **jitter** is |period - nominal|; **lateness** is
  wake-up minus the tick's absolute deadline.
* **on the lock / off the lock** (a phase-locked flight only): a drone frame is *on the lock* when
  it arrived inside its tick's window (`FixedRateScheduler.on_lock`: with the frame trigger,
  2 ms either side of where frames are expected; the tick then runs on it at once); its latency
  shows the service's own work.  A frame *off the lock* came early or late against the mocap's
  steady clock (a jittery source: a loaded sender, the network) and waits for a later tick.
  A high overall p99 with a low on-the-lock p99 and many frames off the lock is the source's
  jitter, not the service.
* **missed cycles**: deadlines the scheduler skipped because the loop was over a period late.
* **age** of a body: now minus the arrival of its newest sample.

Memory is bounded: each figure keeps its last `RollingStats.capacity` values (about 22 minutes at
100 Hz) plus an exact count and maximum over the whole flight.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Mapping

import numpy as np

#: Values kept per figure for percentiles (2**17 = 22 min at 100 Hz, 1 MiB per figure).
DEFAULT_CAPACITY = 1 << 17
#: Ticks at each end of a flight whose median offset from the ideal grid measures drift: one
#: tick that ran late (a frame that came late) is jitter, not drift.
DRIFT_WINDOW = 100


class RollingStats:
    """The last `capacity` values of one figure, for percentiles; count and max over everything."""

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        self.capacity = capacity
        self._buf = np.empty(capacity, dtype=np.float64)
        self._n = 0
        self.count = 0
        self.max = -math.inf
        self.last = math.nan

    def add(self, value: float) -> None:
        self._buf[self._n % self.capacity] = value
        self._n += 1
        self.count += 1
        self.last = value
        if value > self.max:
            self.max = value

    def values(self) -> np.ndarray:
        return self._buf[: min(self._n, self.capacity)]

    def percentile(self, q: float) -> float:
        v = self.values()
        return float(np.percentile(v, q)) if v.size else math.nan

    def mean(self) -> float:
        v = self.values()
        return float(v.mean()) if v.size else math.nan


@dataclass(frozen=True, slots=True)
class TickTiming:
    """What the service measured for one tick (s)."""

    period_s: float | None
    lateness_s: float
    compute_s: float
    latency_s: float | None
    ages_s: Mapping[str, float | None]


class TimingMonitor:
    """Collects the service's timing figures; sans-I/O (callers pass the times)."""

    def __init__(self, nominal_period_s: float, drone_body: str, bodies: tuple[str, ...]) -> None:
        self.nominal_period_s = nominal_period_s
        self.drone_body = drone_body
        self.bodies = bodies
        self.latency = RollingStats()
        self.latency_on_lock = RollingStats()
        self.latency_off_lock = RollingStats()
        self.compute = RollingStats()
        self.period = RollingStats()
        self.jitter = RollingStats()
        self.lateness = RollingStats()
        self.missed_cycles = 0
        self.ticks = 0
        self._last_wake: float | None = None
        self._first_wake: float | None = None
        self._last_arrival: dict[str, float] = {}
        self._pending_drone_arrival: float | None = None
        self._pending_on_lock: bool | None = None
        self._first_offsets: list[float] = []          # wake - grid of the first DRIFT_WINDOW ticks
        self._last_offsets: deque[float] = deque(maxlen=DRIFT_WINDOW)

    def on_mocap(self, body: str, received_at: float, *, on_lock: bool | None = None) -> None:
        """A sample reached the Pilot (call after Pilot.on_mocap); `on_lock` for a phase-locked
        drone frame: whether it arrived on the lock (see the module docstring), else None."""
        self._last_arrival[body] = received_at
        if body == self.drone_body:
            self._pending_drone_arrival = received_at
            self._pending_on_lock = on_lock

    def ages(self, now: float) -> dict[str, float | None]:
        return {b: (now - self._last_arrival[b]) if b in self._last_arrival else None for b in self.bodies}

    def on_tick(self, *, deadline: float, woke_at: float, sent_at: float, missed: int = 0,
                setpoint_sent: bool = True) -> TickTiming:
        """One tick done: `woke_at` when the loop woke, `sent_at` after the link call returned."""
        self.ticks += 1
        self.missed_cycles += missed
        period = None
        if self._last_wake is not None:
            period = woke_at - self._last_wake
            self.period.add(period)
            if not missed:
                self.jitter.add(abs(period - self.nominal_period_s))
        self._last_wake = woke_at
        if self._first_wake is None:
            self._first_wake = woke_at
        offset = (woke_at - self._first_wake) - (self.ticks - 1 + self.missed_cycles) * self.nominal_period_s
        if len(self._first_offsets) < DRIFT_WINDOW:
            self._first_offsets.append(offset)
        self._last_offsets.append(offset)
        lateness = woke_at - deadline
        self.lateness.add(lateness)
        compute = sent_at - woke_at
        self.compute.add(compute)
        latency = None
        if setpoint_sent and self._pending_drone_arrival is not None:
            latency = sent_at - self._pending_drone_arrival
            self.latency.add(latency)
            if self._pending_on_lock is not None:
                (self.latency_on_lock if self._pending_on_lock else self.latency_off_lock).add(latency)
            self._pending_drone_arrival = None
        return TickTiming(period, lateness, compute, latency, self.ages(sent_at))

    def drift_s(self, phase_shift_s: float = 0.0) -> float:
        """How far the last ticks are from where a perfect clock puts them (s), the phase lock's
        deliberate shifts (`phase_shift_s`) taken out: ~0 for a schedule that does not drift.

        With 2 * DRIFT_WINDOW ticks or more: the median offset of the last DRIFT_WINDOW ticks
        minus that of the first; before, the last tick against the first."""
        if self._first_wake is None or self._last_wake is None:
            return math.nan
        if self.ticks >= 2 * DRIFT_WINDOW:
            return (float(np.median(self._last_offsets)) - float(np.median(self._first_offsets))
                    - phase_shift_s)
        periods = self.ticks - 1 + self.missed_cycles
        return (self._last_wake - self._first_wake) - periods * self.nominal_period_s - phase_shift_s

    def summary(self, phase_shift_s: float = 0.0) -> dict[str, float | int]:
        """The figures printed at the end of a flight and stored in summary.json (ms)."""
        ms = 1e3

        def p(stats: RollingStats, q: float) -> float:
            return round(stats.percentile(q) * ms, 3)

        locked = self.latency_on_lock.count + self.latency_off_lock.count
        return {
            "ticks": self.ticks,
            "missed_cycles": self.missed_cycles,
            "latency_p50_ms": p(self.latency, 50), "latency_p99_ms": p(self.latency, 99),
            "latency_max_ms": round(self.latency.max * ms, 3) if self.latency.count else math.nan,
            "latency_on_lock_p50_ms": p(self.latency_on_lock, 50),
            "latency_on_lock_p99_ms": p(self.latency_on_lock, 99),
            "latency_off_lock_p50_ms": p(self.latency_off_lock, 50),
            "frames_off_lock_pct": round(100.0 * self.latency_off_lock.count / locked, 2) if locked else math.nan,
            "compute_p50_ms": p(self.compute, 50), "compute_p99_ms": p(self.compute, 99),
            "period_mean_ms": round(self.period.mean() * ms, 4),
            "jitter_p50_ms": p(self.jitter, 50), "jitter_p99_ms": p(self.jitter, 99),
            "jitter_max_ms": round(self.jitter.max * ms, 3) if self.jitter.count else math.nan,
            "lateness_p99_ms": p(self.lateness, 99),
            "span_s": round((self._last_wake or 0.0) - (self._first_wake or 0.0), 3),
            "phase_shift_ms": round(phase_shift_s * ms, 3),
            "drift_ms": round(self.drift_s(phase_shift_s) * ms, 3),
        }


def format_timing(summary: Mapping[str, float | int]) -> str:
    """The timing block printed at the end of a flight, for a person at the bench."""
    s = summary
    lock = ""
    if isinstance(s.get("frames_off_lock_pct"), (int, float)) and math.isfinite(s["frames_off_lock_pct"]):
        off = s["latency_off_lock_p50_ms"]
        off_p50 = f", p50 {off:.3f} ms" if isinstance(off, (int, float)) and math.isfinite(off) else ""
        lock = (f" (frames on the phase lock: p99 {s['latency_on_lock_p99_ms']:.3f} ms; "
                f"{s['frames_off_lock_pct']:.1f} % came off it, early or late{off_p50})")
    return (f"timing: mocap->setpoint latency p50 {s['latency_p50_ms']:.3f} ms, p99 {s['latency_p99_ms']:.3f} ms{lock}; "
            f"loop period {s['period_mean_ms']:.3f} ms, jitter p99 {s['jitter_p99_ms']:.3f} ms; "
            f"compute p99 {s['compute_p99_ms']:.3f} ms; missed cycles {s['missed_cycles']} of {s['ticks']}")
