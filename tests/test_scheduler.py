"""The 100 Hz schedule: absolute deadlines (no drift), missed cycles counted, phase lock to mocap."""

from __future__ import annotations

import asyncio
import random
import time

import pytest

from lander_hil.service.scheduler import FixedRateScheduler
from lander_hil.service.timing import RollingStats, TimingMonitor, format_timing


class FakeClock:
    """A clock whose sleeps overshoot like a loaded machine's (deterministic per seed)."""

    def __init__(self, seed: int = 1, overshoot_s: float = 0.0009) -> None:
        self.t = 100.0
        self.rng = random.Random(seed)
        self.overshoot_s = overshoot_s
        self.stall_next_s = 0.0

    def __call__(self) -> float:
        return self.t

    async def sleep(self, dt: float) -> None:
        if dt <= 0:
            self.t += 2e-6  # one pass through the event loop
            return
        self.t += dt + self.rng.uniform(0, self.overshoot_s) + self.stall_next_s
        self.stall_next_s = 0.0


def run(coro):  # noqa: ANN001, ANN201
    return asyncio.run(coro)


def test_ticks_stay_on_the_absolute_grid_despite_sleep_overshoot() -> None:
    clock = FakeClock()
    sched = FixedRateScheduler(100.0, clock=clock, sleep=clock.sleep)

    async def go() -> list:
        return [await sched.next_tick() for _ in range(6000)]  # one minute at 100 Hz

    ticks = run(go())
    assert [t.index for t in ticks] == list(range(6000))
    assert all(t.missed == 0 for t in ticks)
    # never early, never far late, and tick 5999 is due exactly 59.99 s after tick 0
    assert all(0 <= t.woke_at - t.deadline < 1e-4 for t in ticks)
    assert ticks[-1].deadline - ticks[0].deadline == pytest.approx(59.99, abs=1e-9)


def test_a_stall_skips_deadlines_and_counts_them_missed() -> None:
    clock = FakeClock(overshoot_s=0.0)
    sched = FixedRateScheduler(100.0, clock=clock, sleep=clock.sleep)

    async def go() -> list:
        out = [await sched.next_tick() for _ in range(10)]
        clock.t += 0.035  # the loop was blocked for 35 ms after tick 9 (due 100.09 s)
        out += [await sched.next_tick() for _ in range(5)]
        return out

    ticks = run(go())
    after = ticks[10]
    # at 100.125 s deadlines 10, 11 and 12 have passed: 12 runs at once, 10 and 11 are missed
    assert after.missed == 2 and sched.missed_total == 2
    assert after.index == 12  # back on the grid, not three ticks in a burst
    assert [t.index for t in ticks[10:]] == [12, 13, 14, 15, 16]
    assert ticks[11].woke_at - ticks[11].deadline < 1e-4


def test_phase_lock_puts_ticks_just_after_mocap_frames() -> None:
    sched = FixedRateScheduler(100.0, start=0.0, lock_lag_s=0.0003)
    first_frame = 0.0037  # frames arrive 3.7 ms into each period, with 0.2 ms of jitter
    rng = random.Random(3)
    for k in range(2000):
        sched.lock_to(first_frame + k * 0.01 + rng.uniform(-1e-4, 1e-4))
    # the nearest deadline is 0.3 ms after where frames arrive, within the jitter
    phase = (sched.deadline(5000) - first_frame) % 0.01
    assert phase == pytest.approx(0.0003, abs=1.5e-4)


def test_real_event_loop_keeps_period_without_drift() -> None:
    """On the real clock: 100 ticks span 0.99 s; a sleep(period) loop would drift by ~100 wake-up errors."""
    sched = FixedRateScheduler(100.0)

    async def go() -> list:
        return [await sched.next_tick() for _ in range(100)]

    ticks = run(go())
    assert all(t.woke_at >= t.deadline for t in ticks)
    total_missed = sum(t.missed for t in ticks)
    span = ticks[-1].woke_at - ticks[0].woke_at
    assert span == pytest.approx(0.99 + total_missed * 0.0, abs=0.02)


def test_invalid_rate_is_refused() -> None:
    with pytest.raises(ValueError, match="positive number of Hz"):
        FixedRateScheduler(0.0)


def test_latency_counts_each_drone_frame_once_and_ages_follow_bodies() -> None:
    mon = TimingMonitor(0.01, "cf1", ("cf1", "pad"))
    mon.on_mocap("cf1", 1.0000)
    mon.on_mocap("pad", 0.9950)
    t1 = mon.on_tick(deadline=1.0003, woke_at=1.0003, sent_at=1.0005)
    assert t1.latency_s == pytest.approx(0.0005)
    assert t1.ages_s["pad"] == pytest.approx(0.0055)
    t2 = mon.on_tick(deadline=1.0103, woke_at=1.0104, sent_at=1.0106)  # no new frame: no latency
    assert t2.latency_s is None and t2.period_s == pytest.approx(0.0101)
    mon.on_tick(deadline=1.0403, woke_at=1.0403, sent_at=1.0404, missed=2)
    s = mon.summary()
    assert s["missed_cycles"] == 2 and s["ticks"] == 3
    assert s["latency_p99_ms"] == pytest.approx(0.5)
    assert s["jitter_max_ms"] == pytest.approx(0.1)  # the period after a missed cycle is not jitter
    assert "missed cycles 2 of 3" in format_timing(s)


def test_rolling_stats_memory_is_bounded() -> None:
    st = RollingStats(capacity=1000)
    for i in range(10_000):
        st.add(float(i))
    assert st.values().size == 1000 and st.count == 10_000 and st.max == 9999.0
    assert st.percentile(0) == 9000.0


def test_drift_counts_missed_periods_and_removes_the_phase_lock_shift() -> None:
    mon = TimingMonitor(0.01, "cf1", ("cf1", "pad"))
    wakes = [0.0, 0.01, 0.02, 0.05, 0.06]  # two deadlines missed before 0.05
    for i, w in enumerate(wakes):
        mon.on_tick(deadline=w, woke_at=w, sent_at=w, missed=2 if i == 3 else 0)
    assert mon.drift_s() == pytest.approx(0.0, abs=1e-12)
    # a grid moved 0.3 ms later by the phase lock is not drift
    mon.on_tick(deadline=0.0703, woke_at=0.0703, sent_at=0.0703)
    assert mon.drift_s(phase_shift_s=0.0003) == pytest.approx(0.0, abs=1e-12)
    assert mon.summary(0.0003)["drift_ms"] == pytest.approx(0.0, abs=1e-6)


def _grid_phase(sched: FixedRateScheduler, frame_phase: float) -> float:
    """Where the grid's ticks fall after the source's nominal frame times (s)."""
    return (sched.deadline(10_000) - frame_phase) % 0.01


def test_phase_lock_follows_a_steady_mocap_clock_with_an_offset() -> None:
    """A real mocap's 100 Hz runs on its own crystal (here 300 ppm slow): the ticks stay just after it."""
    sched = FixedRateScheduler(100.0, start=0.0, lock_lag_s=0.0003)
    rng = random.Random(5)
    period = 0.01 * (1 + 300e-6)
    for k in range(3000):
        sched.lock_to(0.0061 + k * period + rng.gauss(0.0, 30e-6))
    assert sched.locked and sched.lock_losses == 0
    nominal_next = 0.0061 + 3000 * period
    lead = (sched.deadline(round((nominal_next - sched.origin) / 0.01)) - nominal_next)
    assert lead == pytest.approx(0.0003, abs=6e-5)


def test_phase_lock_ignores_late_frames_of_a_jittery_source() -> None:
    """84 % of frames on time, 16 % delayed 1-9 ms by a loaded sender: the late ones do not drag the grid."""
    sched = FixedRateScheduler(100.0, start=0.0, lock_lag_s=0.0003)
    rng = random.Random(7)
    phases, errors = [], []
    for k in range(4000):
        late = rng.random() < 0.16
        arrival = 0.0042 + k * 0.01 + (rng.uniform(0.001, 0.009) if late else rng.gauss(0.0, 50e-6))
        errors.append((late, sched.lock_to(arrival)))
        if k > 500:
            phases.append(_grid_phase(sched, 0.0042))
    assert sched.locked
    # the grid holds still: every tick within 0.15 ms of 0.3 ms after the on-time frames
    # (a lock that follows every frame wanders 0.07..0.58 ms here)
    assert min(phases) > 0.00015 and max(phases) < 0.00045
    # on-time frames are on the lock; late ones are told apart
    tail = errors[1000:]
    assert all(sched.on_lock(e) for late, e in tail if not late)
    assert sum(sched.on_lock(e) for late, e in tail if late) < 0.05 * len(tail)


def test_phase_lock_reacquires_when_the_mocap_phase_jumps() -> None:
    sched = FixedRateScheduler(100.0, start=0.0, lock_lag_s=0.0003)
    for k in range(500):
        sched.lock_to(0.002 + k * 0.01)
    assert sched.locked
    for k in range(500, 2000):  # the mocap restarted: its frames now come 4 ms later in the period
        sched.lock_to(0.006 + k * 0.01)
    assert sched.locked and sched.lock_losses == 1
    assert _grid_phase(sched, 0.006) == pytest.approx(0.0003, abs=2e-5)


def test_latency_is_reported_for_frames_on_and_off_the_lock() -> None:
    mon = TimingMonitor(0.01, "cf1", ("cf1", "pad"))
    t = 1.0
    for k in range(100):
        late = k % 10 == 0  # one frame in ten missed its tick and waited for the next one
        mon.on_mocap("cf1", t + k * 0.01 - (0.0098 if late else 0.0004), on_lock=not late)
        mon.on_tick(deadline=t + k * 0.01, woke_at=t + k * 0.01, sent_at=t + k * 0.01 + 0.0001)
    s = mon.summary()
    assert s["latency_on_lock_p99_ms"] == pytest.approx(0.5)
    assert s["latency_off_lock_p50_ms"] == pytest.approx(9.9)
    assert s["frames_off_lock_pct"] == pytest.approx(10.0)
    assert s["latency_p99_ms"] > 9.0          # the overall figure includes the late frames
    assert "10.0 % came off it" in format_timing(s)


def test_frame_trigger_runs_each_tick_on_its_frame_and_keeps_the_grid_without_one() -> None:
    """Sans-I/O: a frame in its window starts the tick at once; no frame, the tick runs at the
    window's end; a frame too late for the tick before does not start the next one early."""
    from lander_hil.service.scheduler import TRIGGER_GRACE_S

    sched = FixedRateScheduler(100.0, start=0.0, lock_lag_s=0.0003, frame_trigger=True)
    opens, closes = sched.trigger_window(5)
    lock_point = sched.deadline(5) - 0.0003
    assert opens < lock_point < closes and closes - lock_point == pytest.approx(TRIGGER_GRACE_S)
    # nothing yet: wait, at most to the window's end
    assert sched.ready(5, lock_point - 0.001) == (False, closes)
    # the frame arrives 0.4 ms late: the tick runs now, not at a deadline
    sched.frame_arrived(lock_point + 0.0004)
    assert sched.ready(5, lock_point + 0.00041)[0]
    # tick 6: the frame before its window (the late one above) does not start it ...
    assert not sched.ready(6, sched.trigger_window(6)[0] + 1e-4)[0]
    # ... and without a new frame it runs at the end of its window
    assert sched.ready(6, sched.trigger_window(6)[1])[0]


def test_frame_trigger_on_a_real_event_loop_ticks_on_frames_then_on_the_grid() -> None:
    """Frames every 10 ms make ticks within a fraction of a ms of each frame; when the frames stop
    the loop keeps ticking at 100 Hz (the Pilot, not the scheduler, acts on stale mocap)."""
    sched = FixedRateScheduler(100.0, frame_trigger=True)
    frames: list[float] = []

    async def mocap(n: int) -> None:
        loop = asyncio.get_running_loop()
        t0 = time.monotonic() + 0.0043           # an arbitrary phase against the grid
        for k in range(n):
            await asyncio.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
            arrival = time.monotonic()
            frames.append(arrival)
            sched.lock_to(arrival)
            sched.frame_arrived(arrival)
        assert loop.is_running()

    async def go() -> list:
        task = asyncio.create_task(mocap(150))
        ticks = [await sched.next_tick() for _ in range(200)]   # the last 50 have no frames
        await task
        return ticks

    ticks = run(go())
    by_frame = ticks[30:140]                       # after the lock settled, before frames stop
    waits = []
    for t in by_frame:
        before = [f for f in frames if f <= t.woke_at]
        waits.append(t.woke_at - before[-1])
    waits.sort()
    assert waits[len(waits) // 2] < 0.0005        # a tick runs right after its frame
    assert sched.ticks_by_frame >= 140 and sched.ticks_without_frame >= 45
    # without frames: still one tick per period on the grid, none skipped
    tail = ticks[160:]
    periods = [b.woke_at - a.woke_at for a, b in zip(tail, tail[1:])]
    assert sum(periods) / len(periods) == pytest.approx(0.01, abs=0.0005)
    assert [t.index for t in tail] == list(range(tail[0].index, tail[0].index + len(tail)))


def test_resume_keeps_the_lock_and_does_not_count_preflight_as_missed() -> None:
    sched = FixedRateScheduler(100.0, start=0.0, lock_lag_s=0.0003)
    for k in range(50):
        sched.lock_to(0.0042 + k * 0.01)
    assert sched.locked
    phase = _grid_phase(sched, 0.0042)
    sched.resume(now=3.0)                           # takeoff 2.5 s after the last frame
    assert sched.next_deadline > 3.0 and sched.next_deadline - 3.0 <= 0.01
    assert sched.missed_total == 0 and sched.phase_shift_total_s == 0.0
    assert sched.locked and _grid_phase(sched, 0.0042) == pytest.approx(phase)


def test_phase_lock_jumps_to_a_restarted_mocap_within_ten_frames() -> None:
    """A source whose clock restarted (its frames all 4 ms later now) is followed after
    PHASE_JUMP_FRAMES frames, not after a second of ticks without their frames."""
    from lander_hil.service.scheduler import PHASE_JUMP_FRAMES

    sched = FixedRateScheduler(100.0, start=0.0, lock_lag_s=0.0003, frame_trigger=True)
    for k in range(100):
        sched.lock_to(0.002 + k * 0.01)
    errors = [sched.lock_to(0.006 + k * 0.01) for k in range(100, 100 + PHASE_JUMP_FRAMES + 2)]
    assert all(not sched.on_lock(e) for e in errors[:PHASE_JUMP_FRAMES - 1])
    assert all(sched.on_lock(e) for e in errors[PHASE_JUMP_FRAMES:])
    assert sched.lock_losses == 1


def test_drift_over_a_long_flight_is_not_moved_by_one_late_last_tick() -> None:
    mon = TimingMonitor(0.01, "cf1", ("cf1", "pad"))
    rng = random.Random(2)
    for k in range(1000):
        w = 5.0 + k * 0.01 + rng.uniform(0, 2e-4)
        if k == 999:
            w += 0.0017          # the last tick waited out the frame grace
        mon.on_tick(deadline=w, woke_at=w, sent_at=w)
    assert abs(mon.drift_s()) < 5e-5
    # a grid that really runs slow (100 ppm) is drift
    slow = TimingMonitor(0.01, "cf1", ("cf1", "pad"))
    for k in range(1000):
        w = 5.0 + k * 0.01 * (1 + 1e-4)
        slow.on_tick(deadline=w, woke_at=w, sent_at=w)
    assert slow.drift_s() == pytest.approx(9e-4, rel=0.05)


def test_timing_line_has_no_nan_when_every_frame_was_on_the_lock() -> None:
    mon = TimingMonitor(0.01, "cf1", ("cf1", "pad"))
    for k in range(10):
        t = 1.0 + k * 0.01
        mon.on_mocap("cf1", t, on_lock=True)
        mon.on_tick(deadline=t, woke_at=t, sent_at=t + 0.0002)
    line = format_timing(mon.summary())
    assert "0.0 % came off it" in line and "nan" not in line
