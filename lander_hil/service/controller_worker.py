"""The controller runs in its own thread, so a slow or hung controller cannot freeze the ground station.

A thread running a TorchScript graph (or any C code) cannot be stopped, so nothing here tries to:
the worker is a daemon thread that owns the controller, the control loop hands it one call at a
time and waits at most the call's budget for the answer.  What that means for the drone (hold the
tick, land without the controller) is the Pilot's decision (core/pilot.py `finish_tick`); this
module only runs the call and says when it was asked.  While a call is outstanding no new one is
started, and an answer that comes after its budget is dropped (it was computed from an old state).

Overrun or busy machine: the budget is wall-clock (the loop cannot wait longer), but whether a late
call is the controller's fault is judged by the CPU time it used (its thread's CPU clock): more than
the budget is an overrun; less means other processes had the cores (a loaded machine), which holds
the tick without counting against the controller.  A call that never returns is caught by its wall
time anyway (Pilot: controller_fault_hold_s).

Cost: the hand-over between two threads is two futex wake-ups, ~50 us at the median on this
project's loaded 2-core machine, more under load (tools/bench_service.py: compute p50 +0.06 ms).
So the controllers this package knows to do bounded work with no I/O and no torch graph (the
EKF-PID tracker, a policy on the numpy path: `runs_inline`) are called on the loop itself by
`InlineController`, with the same budget accounting: a call that took longer than its budget
counts as an overrun and holds its tick, exactly as a late answer from the worker does.  Anything
that could block (a TorchScript graph, your own MODULE:FACTORY controller, subclasses of ours)
runs in the worker.

A call still running `DEPRIORITISE_AFTER_S` after it was asked is broken, and a hung graph keeps a
core busy for ever: its thread is then moved to the lowest scheduling priority (nice 19, Linux
threads have their own), so it cannot starve the control loop, the mocap and cflib's threads on a
small machine.  It gets its priority back if it ever returns (where the OS allows raising it again).

A worker still busy when the flight ends is left behind; `any_stuck()` tells the command to end
the process at once (`os._exit`) instead of letting the interpreter's shutdown wait on, or tear
down, a library still running in that thread.
"""

from __future__ import annotations

import os
import threading
import time
import weakref
from typing import Any, Callable

__all__ = ["ControllerWorker", "InlineController", "ControllerAnswer", "any_stuck", "runs_inline",
           "controller_runner"]

_workers: "weakref.WeakSet[ControllerWorker]" = weakref.WeakSet()

#: A call outstanding this long (s) has its thread moved to the lowest priority (see above).
DEPRIORITISE_AFTER_S = 0.1
LOWEST_PRIORITY_NICE = 19

#: (setpoint, error, late_since, overran): see Pilot.finish_tick.
ControllerAnswer = tuple[Any, "BaseException | None", "float | None", bool]


class ControllerWorker:
    """Runs `controller.command(now, drone, pad)` in a daemon thread with a per-call deadline."""

    def __init__(self, controller: Any, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.controller = controller
        self._clock = clock
        self._go = threading.Lock()     # released by the loop: a call is ready
        self._done = threading.Lock()   # released by the worker: the answer is ready
        self._go.acquire()
        self._done.acquire()
        self._args: tuple[float, Any, Any] | None = None
        self._result: Any = None
        self._error: BaseException | None = None
        self._asked_at: float | None = None   # `now` of the outstanding call; None when idle
        self._asked_clock = 0.0                # and the clock when it was handed over
        self._cpu_start: float | None = None   # the worker's CPU clock when it began the call
        self._closed = False
        self._lowered = False
        self.calls = 0
        self.late_answers = 0           # answers that came after their budget (dropped)
        self.longest_s = 0.0            # longest call that answered in time (s)
        name = getattr(controller, "name", "") or type(controller).__name__
        self._thread = threading.Thread(target=self._serve, name=f"controller {name}", daemon=True)
        self._thread.start()
        try:
            self._cpu_clock: int | None = time.pthread_getcpuclockid(self._thread.ident)  # type: ignore[arg-type]
        except (AttributeError, OSError):
            self._cpu_clock = None
        _workers.add(self)

    def _serve(self) -> None:
        command = self.controller.command
        while True:
            self._go.acquire()
            args = self._args
            if args is None:
                return
            self._cpu_start = time.thread_time()
            try:
                self._result, self._error = command(*args), None
            except BaseException as exc:  # noqa: BLE001 - handed to the Pilot, which holds then lands
                self._result, self._error = None, exc
            self._done.release()

    @property
    def busy(self) -> bool:
        """A call is still running (it overran its budget and has not come back)."""
        if self._asked_at is None:
            return False
        if self._done.acquire(blocking=False):
            self._asked_at = None       # it came back late: its answer is stale, dropped
            self.late_answers += 1
            if self._lowered:
                self._lowered = not self._set_nice(0)
            return False
        if not self._lowered and self._clock() - self._asked_clock >= DEPRIORITISE_AFTER_S:
            self._lowered = self._set_nice(LOWEST_PRIORITY_NICE)
        return True

    def _set_nice(self, nice: int) -> bool:
        """Set the worker thread's own nice value (Linux: per thread); False where not allowed."""
        tid = self._thread.native_id
        if tid is None or not hasattr(os, "setpriority"):
            return False
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:
            return False
        return True

    def ask(self, now: float, drone: Any, pad: Any, budget_s: float) -> ControllerAnswer:
        """The controller's answer for the tick at `now`, waiting at most `budget_s`.

        Returns (setpoint, None, None), (None, exception, None), or (None, None, asked_at) when no
        answer came in time: `asked_at` is `now` of this call, or of the older call still running."""
        if self._closed:
            raise RuntimeError("the controller worker is closed")
        if self.busy:
            return None, None, self._asked_at, self._cpu_used() > budget_s
        self._args = (now, drone, pad)
        self.calls += 1
        self._cpu_start = None
        started = self._clock()
        self._go.release()
        if self._done.acquire(timeout=budget_s):
            took = self._clock() - started
            if took > self.longest_s:
                self.longest_s = took
            return self._result, self._error, None, False
        self._asked_at, self._asked_clock = now, started
        return None, None, now, self._cpu_used() > budget_s

    def _cpu_used(self) -> float:
        """CPU time (s) the outstanding call has used so far (0 if it has not started)."""
        start, clock = self._cpu_start, self._cpu_clock
        if start is None:
            return 0.0
        if clock is None:
            return float("inf")      # cannot tell: count every late answer against the controller
        try:
            return time.clock_gettime(clock) - start
        except OSError:
            return float("inf")

    @property
    def stuck(self) -> bool:
        """Still inside a call (after close: one that never came back)."""
        return self.busy

    def close(self) -> None:
        """Let an idle worker thread end; a busy one is left to itself (it is a daemon)."""
        if self._closed:
            return
        self._closed = True
        if not self.busy:
            self._args = None
            self._go.release()


def any_stuck() -> bool:
    """Whether some controller call never came back (the process must not wait for it at exit)."""
    return any(w.stuck for w in list(_workers))


class InlineController:
    """Calls a controller that cannot block on the caller's thread; same `ask` as ControllerWorker."""

    stuck = False

    def __init__(self, controller: Any, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.controller = controller
        self._clock = clock
        self.calls = 0
        self.late_answers = 0
        self.longest_s = 0.0

    def ask(self, now: float, drone: Any, pad: Any, budget_s: float) -> ControllerAnswer:
        """As ControllerWorker.ask; an answer that used more than `budget_s` of CPU is an overrun
        (held); the wall time of an inline call is the OS's business (a late tick, a missed cycle)."""
        self.calls += 1
        started = time.thread_time()
        try:
            setpoint = self.controller.command(now, drone, pad)
        except Exception as exc:  # noqa: BLE001 - handed to the Pilot, which holds then lands
            return None, exc, None, False
        took = time.thread_time() - started
        if took > budget_s:
            self.late_answers += 1
            return None, None, now, True
        if took > self.longest_s:
            self.longest_s = took
        return setpoint, None, None, False

    def close(self) -> None:
        pass


def runs_inline(controller: Any) -> bool:
    """Whether `controller` is one of ours whose every call is bounded work (no loop that can hang,
    no I/O, no torch graph): the tracker, or a policy whose loader verified the numpy path.  The
    exact class, not a subclass: a subclass may do anything."""
    from lander_hil.core.controllers import PolicyController, TrackerController

    if type(controller) is TrackerController:
        return True
    return type(controller) is PolicyController and getattr(controller.policy, "uses_fast_path", False) is True


def controller_runner(controller: Any, *, clock: Callable[[], float] = time.monotonic
                      ) -> "InlineController | ControllerWorker":
    """The executor for `controller`: inline when it cannot block, else its own worker thread."""
    return InlineController(controller, clock=clock) if runs_inline(controller) else ControllerWorker(controller, clock=clock)
