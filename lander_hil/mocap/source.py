"""The MocapSource base every backend shares: validation, per-body statistics, the sample queue.

A backend (VRPN, plain UDP, libmotioncapture, sim) only turns its input into raw numbers and
calls `_deliver()`; this module decides what reaches the pilot: non-finite values and zero-norm
quaternions are rejected (`PoseRejected`), implausible jumps are flagged (counted and logged, the
sample is still delivered: the estimator and the safety layer decide what to do with it), and
only the requested bodies are queued.  `BodyMonitor` and `WarningLimiter` are sans-I/O: they are
given `now`.

A broken or hostile mocap system must not be able to grow our memory or starve the control loop:

* the names it announces are kept in a bounded set (`MAX_ANNOUNCED_BODIES`, O(1) membership; the
  cap being hit is said once);
* warnings (jumps, rejected poses, bad datagrams) are rate-limited per body and kind: at most one
  line per `WARNING_INTERVAL_S`, saying how many were not shown;
* the consumer yields to the event loop after `MAX_SAMPLES_PER_TURN` queued samples, so a burst
  of samples never runs the control tick late by more than that much work (the backends bound
  their own work per read: one datagram, or `vrpn_client.TCP_READ_SIZE` bytes).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass
from typing import AsyncIterator, Sequence

from lander_hil.core.estimator import RateWindow
from lander_hil.types import MocapSample, Pose, PoseRejected, validated_pose

log = logging.getLogger(__name__)

#: Rate is measured over this sliding window (s).
RATE_WINDOW_S = 1.0
#: A gap between two samples longer than this many typical intervals is one dropout...
DROPOUT_INTERVALS = 3.0
#: ...and never a gap shorter than this (s): asyncio jitter on a loaded host is not a dropout.
MIN_DROPOUT_GAP_S = 0.03
#: A position step faster than this (m/s) and larger than JUMP_MIN_M is flagged as a jump.
MAX_PLAUSIBLE_SPEED_MPS = 10.0
JUMP_MIN_M = 0.10
#: At most this many announced body names are kept (a real lab has tens).
MAX_ANNOUNCED_BODIES = 256
#: At most one warning line per body and kind in this interval (s); the rest are counted.
WARNING_INTERVAL_S = 1.0
#: The sample iterator gives the event loop a turn after this many samples in a row.
MAX_SAMPLES_PER_TURN = 16


@dataclass(frozen=True, slots=True)
class BodyStats:
    """What a person at the bench needs to trust one body's stream.

    rate_hz: samples per second over the last second; age_s: since the last accepted sample
    (inf if none); count: accepted samples; dropouts: gaps longer than DROPOUT_INTERVALS typical
    intervals; jumps: implausible position steps; rejected: NaN/Inf or zero-norm quaternions;
    latency_s: local wall clock at receipt minus the source's time stamp (only meaningful when the
    clocks are synchronised, e.g. on loopback), None when the source has no time stamp.
    """

    rate_hz: float
    age_s: float
    count: int
    dropouts: int
    jumps: int
    rejected: int = 0
    latency_s: float | None = None
    last_pose: Pose | None = None


class BodyMonitor:
    """Rate, age, dropouts and jumps of one body; sans-I/O (every call takes `now`, monotonic s)."""

    def __init__(self, name: str, *, max_speed_mps: float = MAX_PLAUSIBLE_SPEED_MPS,
                 jump_min_m: float = JUMP_MIN_M) -> None:
        self.name = name
        self.max_speed_mps = max_speed_mps
        self.jump_min_m = jump_min_m
        self.count = 0
        self.dropouts = 0
        self.jumps = 0
        self.rejected = 0
        self.latency_s: float | None = None
        self.last_pose: Pose | None = None
        self._last_at: float | None = None
        self._typical_interval_s: float | None = None
        self._rate = RateWindow(RATE_WINDOW_S)      # arrival times (now), the same class as the estimator's

    def accept(self, now: float, pose: Pose, latency_s: float | None = None) -> bool:
        """Record a valid sample; return True when it is an implausible jump from the last one."""
        jump = False
        if self._last_at is not None and self.last_pose is not None:
            dt = max(now - self._last_at, 1e-6)
            gap_limit = max(MIN_DROPOUT_GAP_S, DROPOUT_INTERVALS * (self._typical_interval_s or dt))
            if self._typical_interval_s is not None and dt > gap_limit:
                self.dropouts += 1
            else:
                prev = self._typical_interval_s
                self._typical_interval_s = dt if prev is None else 0.9 * prev + 0.1 * dt
            step = math.dist(pose.position, self.last_pose.position)
            if step > self.jump_min_m and step / max(dt, 1e-3) > self.max_speed_mps:
                self.jumps += 1
                jump = True
        self.count += 1
        self.last_pose = pose
        self.latency_s = latency_s
        self._last_at = now
        self._rate.add(now)
        return jump

    def reject(self) -> None:
        self.rejected += 1

    def snapshot(self, now: float) -> BodyStats:
        age = math.inf if self._last_at is None else max(0.0, now - self._last_at)
        return BodyStats(rate_hz=self._rate.count_rate_hz(now), age_s=age, count=self.count,
                         dropouts=self.dropouts, jumps=self.jumps, rejected=self.rejected,
                         latency_s=self.latency_s, last_pose=self.last_pose)


class WarningLimiter:
    """At most one warning per key per `interval_s`; sans-I/O (`now` in monotonic s).

    `due(key, now)` returns None while the key is quiet, else the number of warnings of that key
    that were suppressed since the last one shown (0 for the first), so the line can say so.
    Memory is bounded by the number of keys, which callers keep bounded (requested bodies, kinds).
    """

    def __init__(self, interval_s: float = WARNING_INTERVAL_S) -> None:
        self.interval_s = interval_s
        self._last_shown: dict[object, float] = {}
        self._suppressed: dict[object, int] = {}

    def due(self, key: object, now: float) -> int | None:
        last = self._last_shown.get(key)
        if last is not None and now - last < self.interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return None
        self._last_shown[key] = now
        return self._suppressed.pop(key, 0)


def not_shown(suppressed: int, interval_s: float = WARNING_INTERVAL_S) -> str:
    """The tail of a rate-limited warning line: '' or '; 41 more not shown in the last 1 s'."""
    return f"; {suppressed} more not shown in the last {interval_s:g} s" if suppressed else ""


class MocapError(RuntimeError):
    """A mocap source that cannot run (bad URI, unreachable system): the message says why."""


_CLOSED = object()


class MocapSource:
    """Async context manager yielding MocapSample for the requested bodies, whatever the backend.

    Subclasses implement `_run()` (connect, read, reconnect; call `_deliver()` per pose) and may
    set `announced_bodies`.  The queue holds at most `queue_size` samples; when the consumer lags,
    the oldest are dropped (the newest pose matters for control) and counted in `queue_overflows`.
    """

    def __init__(self, bodies: Sequence[str], *, queue_size: int = 1024,
                 max_speed_mps: float = MAX_PLAUSIBLE_SPEED_MPS) -> None:
        if not bodies:
            raise MocapError("no bodies requested: give the rigid-body names, e.g. cf1,pad")
        self.bodies = list(dict.fromkeys(bodies))
        self._announced: dict[str, None] = {}
        #: Names announced after MAX_ANNOUNCED_BODIES were kept (not stored, only counted).
        self.announced_overflow = 0
        self.warnings = WarningLimiter()
        self.queue_overflows = 0
        self._monitors = {b: BodyMonitor(b, max_speed_mps=max_speed_mps) for b in self.bodies}
        self._queue: asyncio.Queue[object] = asyncio.Queue(maxsize=queue_size)
        self._task: asyncio.Task[None] | None = None
        self._error: BaseException | None = None
        self._closed = False

    # --- for subclasses --------------------------------------------------------------------
    async def _run(self) -> None:
        raise NotImplementedError

    @property
    def announced_bodies(self) -> list[str]:
        """Names the mocap system has published, in the order first seen (at most MAX_ANNOUNCED_BODIES)."""
        return list(self._announced)

    def _announce(self, name: str) -> None:
        if name in self._announced:
            return
        if len(self._announced) < MAX_ANNOUNCED_BODIES:
            self._announced[name] = None
            return
        self.announced_overflow += 1
        if self.announced_overflow == 1:
            log.warning("mocap: more than %d body names announced (now %r): keeping the first %d, counting the "
                        "rest; is something publishing a new name per frame?", MAX_ANNOUNCED_BODIES, name[:64],
                        MAX_ANNOUNCED_BODIES)

    def announced_summary(self, limit: int = 20) -> str:
        """The announced names for a message: 'cf1, pad', '... and 7 more', or why there are none."""
        names = self.announced_bodies
        if not names:
            return "(none: is the mocap system streaming to us?)"
        more = len(names) - limit + self.announced_overflow
        shown = ", ".join(n if len(n) <= 64 else n[:64] + "..." for n in names[:limit])
        return shown + (f" and {more} more" if more > 0 else "")

    def _warn(self, kind: str, body: str, now: float, message: str, *args: object) -> None:
        """A rate-limited warning: one line per (kind, body) per WARNING_INTERVAL_S at most."""
        suppressed = self.warnings.due((kind, body), now)
        if suppressed is not None:
            log.warning(message + "%s", *args, not_shown(suppressed, self.warnings.interval_s))

    def _deliver(self, body: str, position: Sequence[float], orientation: Sequence[float], *,
                 received_at: float, source_time: float | None = None, latency_s: float | None = None,
                 known_latency_s: float = 0.0) -> MocapSample | None:
        """Validate one raw pose and queue it; `received_at` is local monotonic (s).

        pose.t = received_at - known_latency_s (what the source knows of its own latency).
        Returns the queued sample, or None when it was rejected or not requested.
        """
        monitor = self._monitors.get(body)
        if monitor is None:
            return None
        try:
            pose = validated_pose(received_at - known_latency_s, tuple(position), tuple(orientation))
        except PoseRejected as exc:
            monitor.reject()
            self._warn("rejected", body, received_at, "mocap %s: pose rejected (%d so far): %s", body,
                       monitor.rejected, exc)
            return None
        if monitor.accept(received_at, pose, latency_s):
            self._warn("jump", body, received_at, "mocap %s: implausible jump to %s (%d jumps so far)", body,
                       tuple(round(p, 3) for p in pose.position), monitor.jumps)
        sample = MocapSample(body, pose, received_at, source_time)
        if self._queue.full():
            self._queue.get_nowait()
            self.queue_overflows += 1
        self._queue.put_nowait(sample)
        return sample

    # --- public ----------------------------------------------------------------------------
    def stats(self, now: float | None = None) -> dict[str, BodyStats]:
        """Per requested body; `now` defaults to time.monotonic()."""
        t = time.monotonic() if now is None else now
        return {b: m.snapshot(t) for b, m in self._monitors.items()}

    async def __aenter__(self) -> "MocapSource":
        self._task = asyncio.create_task(self._guarded_run(), name=f"mocap {type(self).__name__}")
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def _guarded_run(self) -> None:
        try:
            await self._run()
        except asyncio.CancelledError:
            raise
        except BaseException as exc:  # surfaces to the consumer through the iterator
            self._error = exc
            log.error("mocap source stopped: %s", exc)
        finally:
            self._finish()

    def _finish(self) -> None:
        if self._queue.full():
            self._queue.get_nowait()
        self._queue.put_nowait(_CLOSED)

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None

    def __aiter__(self) -> AsyncIterator[MocapSample]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[MocapSample]:
        in_a_row = 0
        while True:
            if self._queue.empty():
                in_a_row = 0
            elif in_a_row >= MAX_SAMPLES_PER_TURN:
                in_a_row = 0
                await asyncio.sleep(0)  # a burst: let the control tick and the sockets have a turn
            item = await self._queue.get()
            in_a_row += 1
            if item is _CLOSED:
                self._queue.put_nowait(_CLOSED)  # later iterators end too
                if self._error is not None:
                    raise MocapError(str(self._error)) from self._error
                return
            assert isinstance(item, MocapSample)
            yield item
