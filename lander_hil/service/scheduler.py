"""A fixed-rate schedule for the control loop that does not drift, on asyncio.

Tick k is due at the absolute deadline `origin + k * period` on `time.monotonic()`; the loop never
sleeps "one period" (that accumulates every wake-up's error), so after an hour it is still on
the same grid.  If the loop falls more than a period behind, the deadlines it can no longer meet
are skipped and counted as missed cycles rather than run back to back.

Precision: asyncio's epoll wait has millisecond granularity, so the scheduler sleeps until
`SPIN_MARGIN_S` before the deadline and then yields to the event loop (`sleep(0)`) until the
deadline passes: mocap datagrams are still read during that time, and the wake-up lands within
tens of microseconds of the deadline.

Phase lock (optional): a mocap system delivers its frames on its own clock.  `lock_to(arrival)`
moves the grid's phase, by at most `MAX_PHASE_STEP_S` per frame, so that ticks fall
`lock_lag_s` after each drone frame arrives; the setpoint then carries a frame that is a fraction
of a millisecond old instead of up to a whole period.  The period stays fixed; only the phase
follows the mocap, and without frames the grid simply keeps its last phase.

The lock does not chase arrival noise: once `LOCK_ACQUIRE_FRAMES` frames in a row fell within
`LOCK_WINDOW_S` of the lock point the grid is *locked*, and from then on a frame further off than
that (a frame delayed by a loaded sender or network) does not move the grid at all; it is only
counted.  A steady 100 Hz mocap (clock offsets of hundreds of ppm, tens of microseconds of jitter)
is followed to within a few microseconds.  If most frames fall outside the window for a while
(`outlier_share` above `LOCK_LOST_SHARE`), the mocap's phase really moved (it was restarted) and
the lock re-acquires.  `lock_to` returns the frame's phase error so the owner can tell frames on
the lock from late ones (the timing figures report them apart).

Frame trigger (with the phase lock): waiting for a deadline after the frame is due costs that
wait in latency, and a frame a little late against the grid would wait a whole period.  With
`frame_trigger` on, the owner calls `frame_arrived()` once the Pilot has the drone's sample, and
the tick runs at once when the frame falls in its window: from `TRIGGER_EARLY_S` before the lock
point to `TRIGGER_GRACE_S` after it.  A tick whose frame has not come by then runs without it,
on the grid, so the loop keeps its 100 Hz when the mocap stalls; a frame that came before the
window (too late for the tick before) is used by this tick but does not start it.  Ticks still
follow the grid (one per period, deadlines skipped when over a period behind); only where inside
the window each one runs moves with the frames.  The wait uses no busy loop: the mocap datagram
itself wakes the event loop.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from typing import Awaitable, Callable

#: Sleep with the event loop until this long before a deadline, then yield-spin (s).
SPIN_MARGIN_S = 0.0015
#: Largest phase correction per mocap frame (s): slow enough to ride through arrival jitter.
MAX_PHASE_STEP_S = 0.0001
#: Fraction of the phase error corrected per frame.
PHASE_GAIN = 0.1
#: A frame within this of the lock point is "on the lock" and steers the grid; once locked, one
#: further off is arrival jitter and is ignored (s).
LOCK_WINDOW_S = 0.001
#: Consecutive frames within the window that make the lock (0.2 s at 100 Hz).
LOCK_ACQUIRE_FRAMES = 20
#: Share of recent frames off the window (exponential average over ~LOCK_SHARE_FRAMES frames)
#: above which the lock is declared lost and re-acquired.
LOCK_LOST_SHARE = 0.6
LOCK_SHARE_FRAMES = 100
#: This many frames in a row off the lock, all at the same phase (within LOCK_WINDOW_S of each
#: other), mean the source's phase jumped (a mocap or simulator restarted its clock): the grid
#: jumps to it at once instead of slewing there for a second with every tick off its frame.
PHASE_JUMP_FRAMES = 8
#: Frame trigger window around the lock point (s): a drone frame arriving from TRIGGER_EARLY_S
#: before to TRIGGER_GRACE_S after where frames are expected runs its tick at once; a tick whose
#: frame has not come TRIGGER_GRACE_S after the lock point runs without it.
TRIGGER_EARLY_S = 0.002
TRIGGER_GRACE_S = 0.002


@dataclass(frozen=True, slots=True)
class Tick:
    """One scheduled tick: its index on the grid, its deadline, when it woke, deadlines skipped."""

    index: int
    deadline: float
    woke_at: float
    missed: int


class FixedRateScheduler:
    """Yields ticks on absolute deadlines at `rate_hz`."""

    def __init__(self, rate_hz: float, *, start: float | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
                 spin_margin_s: float = SPIN_MARGIN_S, lock_lag_s: float = 0.0003,
                 frame_trigger: bool = False) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"scheduler rate must be a positive number of Hz, got {rate_hz!r}")
        self.period_s = 1.0 / rate_hz
        self._clock = clock
        self._sleep = sleep
        self.spin_margin_s = spin_margin_s
        self.origin = clock() if start is None else start
        self._next_index = 0
        self.missed_total = 0
        self.lock_lag_s = lock_lag_s
        self.phase_shift_total_s = 0.0
        self.locked = False
        self.outlier_share = 0.0          # recent share of frames off the lock window
        self.frames_off_lock = 0          # frames ignored while locked
        self.lock_losses = 0
        self._inliers_in_row = 0
        self._frames_seen = 0
        self._off_errors: list[float] = []  # phase errors of the frames off the lock, in a row
        self.frame_trigger = frame_trigger
        self._frame_at: float | None = None  # arrival of the drone frame not yet ticked on
        self._waiter: asyncio.Future[None] | None = None
        self.ticks_by_frame = 0            # ticks a frame ran (frame trigger)
        self.ticks_without_frame = 0       # ticks that waited out the grace without a frame

    def deadline(self, index: int) -> float:
        return self.origin + index * self.period_s

    @property
    def next_deadline(self) -> float:
        return self.deadline(self._next_index)

    def resume(self, now: float | None = None) -> None:
        """Start ticking from the next deadline after `now`, keeping the grid's phase (and lock):
        the time spent before (preflight) is neither missed cycles nor a phase shift."""
        now = self._clock() if now is None else now
        self._next_index = max(self._next_index, math.floor((now - self.origin) / self.period_s) + 1)
        self.phase_shift_total_s = 0.0
        self._frame_at = None

    def frame_arrived(self, arrival: float) -> None:
        """The drone's mocap frame that arrived at `arrival` has reached the Pilot (frame
        trigger): wake the tick if the frame is in its window."""
        self._frame_at = arrival
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def trigger_window(self, index: int) -> tuple[float, float]:
        """(opens, closes) on the clock: the frame-trigger window of tick `index` (s)."""
        lock_point = self.deadline(index) - self.lock_lag_s
        return lock_point - TRIGGER_EARLY_S, lock_point + TRIGGER_GRACE_S

    def ready(self, index: int, now: float) -> tuple[bool, float]:
        """Frame trigger, sans-I/O: may tick `index` run at `now`?  If not, until when to wait
        for a frame before asking again (s, on the clock).

        Only a frame that arrived inside the window starts the tick: a late frame of the tick
        before (which ran without it) is used by this tick but does not start it early, or the
        next on-time frame would find its tick gone and wait a whole period.
        """
        opens, closes = self.trigger_window(index)
        if now >= closes or self._frame_in_window(index):
            return True, now
        return False, closes

    def _frame_in_window(self, index: int) -> bool:
        at = self._frame_at
        return at is not None and at >= self.trigger_window(index)[0]

    async def next_tick(self) -> Tick:
        """Wait for the next deadline (skipping any already more than a period in the past)."""
        now = self._clock()
        index = self._next_index
        missed = 0
        # more than a whole period late: skip to the latest deadline not in the future
        behind = int((now - self.deadline(index)) / self.period_s)
        if behind >= 1:
            missed = behind
            index += behind
        if self.frame_trigger:
            by_frame = await self._wait_for_frame(index)
            if by_frame:
                self.ticks_by_frame += 1
            else:
                self.ticks_without_frame += 1
        else:
            deadline = self.deadline(index)
            wait = deadline - now - self.spin_margin_s
            if wait > 0:
                await self._sleep(wait)
            while self._clock() < self.deadline(index):  # the deadline may move (phase lock)
                await self._sleep(0)
        woke = self._clock()
        self._next_index = index + 1
        self.missed_total += missed
        self._frame_at = None
        return Tick(index, self.deadline(index), woke, missed)

    async def _wait_for_frame(self, index: int) -> bool:
        """Sleep on the event loop until tick `index` may run; True if a frame started it."""
        loop = asyncio.get_running_loop()
        while True:
            now = self._clock()
            go, until = self.ready(index, now)   # the window moves with the phase lock
            if go:
                return self._frame_in_window(index)
            waiter = loop.create_future()
            self._waiter = waiter
            timer = loop.call_later(max(0.0, until - now), _resolve, waiter)
            try:
                await waiter
            finally:
                timer.cancel()
                self._waiter = None

    def on_lock(self, error: float) -> bool:
        """A frame with this `lock_to` error is on time for its tick: inside the trigger window
        (frame trigger), else within LOCK_WINDOW_S before the lock point and no later than the
        tick's deadline.  A frame off the lock waits for a later tick."""
        if self.frame_trigger:
            return -TRIGGER_EARLY_S <= error <= TRIGGER_GRACE_S
        return -LOCK_WINDOW_S <= error <= self.lock_lag_s

    def lock_to(self, arrival: float) -> float:
        """Steer the grid so ticks fall `lock_lag_s` after frames arriving like this one.

        Returns the frame's phase error (s): its arrival + `lock_lag_s` minus the nearest deadline,
        in (-period/2, period/2]; 0 for a frame exactly on the lock, > lock_lag_s for one that
        arrived after the tick it was meant for.
        """
        target = arrival + self.lock_lag_s
        k = round((target - self.origin) / self.period_s)
        error = target - self.deadline(k)
        if not self._frames_seen:
            # the first frame sets the phase at once (slewing from an arbitrary phase takes ~0.5 s)
            self._frames_seen = 1
            self.origin += error
            self.phase_shift_total_s += error
            return 0.0
        self._frames_seen += 1
        inside = abs(error) <= LOCK_WINDOW_S
        a = 1.0 / LOCK_SHARE_FRAMES
        self.outlier_share += a * ((0.0 if inside else 1.0) - self.outlier_share)
        self._off_errors = [] if inside else [*self._off_errors[-(PHASE_JUMP_FRAMES - 1):], error]
        if len(self._off_errors) == PHASE_JUMP_FRAMES and \
                max(self._off_errors) - min(self._off_errors) <= LOCK_WINDOW_S:
            jump = sorted(self._off_errors)[PHASE_JUMP_FRAMES // 2]
            self.origin += jump
            self.phase_shift_total_s += jump
            self._off_errors = []
            if self.locked:
                self.lock_losses += 1
            self.locked, self._inliers_in_row = False, 0
            return error
        if self.locked:
            if not inside:
                self.frames_off_lock += 1
                if self.outlier_share > LOCK_LOST_SHARE:
                    self.locked, self._inliers_in_row = False, 0
                    self.lock_losses += 1
                return error
        else:
            self._inliers_in_row = self._inliers_in_row + 1 if inside else 0
            if self._inliers_in_row >= LOCK_ACQUIRE_FRAMES:
                self.locked = True
                self.outlier_share = 0.0
        step = max(-MAX_PHASE_STEP_S, min(MAX_PHASE_STEP_S, PHASE_GAIN * error))
        self.origin += step
        self.phase_shift_total_s += step
        return error


def _resolve(waiter: "asyncio.Future[None]") -> None:
    if not waiter.done():
        waiter.set_result(None)
