"""Test helpers for the simulated Crazyflie: a fake firmware, a fake rig, a simulator in a thread,
and a bound on anything cflib does (cflib can wait for ever over UDP)."""

from __future__ import annotations

import asyncio
import threading
from typing import Any, Callable

import pytest

from lander_hil.firmware.params import check_value, defaults
from lander_hil.lab.crtp_server import RealTimeSimulator


class FakeFirmware:
    """Records every command; values for a handful of log variables; the real param table."""

    LOG_VARIABLES = {"stateEstimate.x": "float", "stateEstimate.z": "float", "pm.vbat": "float",
                     "pm.state": "int8", "supervisor.info": "uint16", "kalman.varPX": "float",
                     **{f"motor.m{i}": "uint32" for i in range(1, 5)}}

    def __init__(self) -> None:
        self.params = defaults()
        self.calls: list[tuple] = []
        self.param_writes: list[tuple[str, Any]] = []
        self.values = {"stateEstimate.x": 1.5, "stateEstimate.z": 0.25, "pm.vbat": 4.1,
                       "pm.state": 0, "supervisor.info": 0x020E, "kalman.varPX": 0.5,
                       "motor.m1": 40001, "motor.m2": 40002, "motor.m3": 40003, "motor.m4": 65535}

    def __getattr__(self, name: str):
        if name.startswith(("command_", "notify_", "external_", "emergency_", "hl_", "arm")):
            return lambda *args: self.calls.append((name, *args))
        raise AttributeError(name)

    def set_param(self, name, value):
        self.param_writes.append((name, value))
        self.params[name] = check_value(name, value)
        return self.params[name]

    def get_param(self, name):
        return self.params[name]

    def log_value(self, name):
        return self.values[name]


class FakeRig:
    """Just enough of SimRig for the CRTP shell: a clock and a firmware."""

    class world:
        dt = 0.002

    def __init__(self, firmware: Any | None = None) -> None:
        self.t = 0.0
        self.firmware = firmware or FakeFirmware()

    def advance(self, duration_s: float) -> list:
        self.t += duration_s
        return []


class SimThread:
    """A RealTimeSimulator on its own event loop thread, bound to a free loopback port."""

    def __init__(self, rig: Any, **kwargs: Any) -> None:
        self.rig = rig
        self.lines: list[str] = []
        self._kwargs = dict(crtp_port=0, announce=self.lines.append, **kwargs)
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="sim", daemon=True)
        self.sim: RealTimeSimulator | None = None

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self.sim = RealTimeSimulator(self.rig, **self._kwargs)
            self._loop.run_until_complete(self.sim.start())
        except BaseException as exc:
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_until_complete(self.sim.run())
        self._loop.close()

    def __enter__(self) -> "SimThread":
        self._thread.start()
        assert self._ready.wait(10), "simulator did not start"
        if self._error:
            raise self._error
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def uri(self) -> str:
        return self.sim.crtp.uri

    def call(self, fn: Callable[[], Any], timeout_s: float = 5.0) -> Any:
        """Run fn on the simulator's loop thread (the rig is not thread-safe) and return its value."""
        async def wrapper():
            return fn()
        return asyncio.run_coroutine_threadsafe(wrapper(), self._loop).result(timeout_s)

    def stop(self) -> None:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self.sim.stop)
            self._thread.join(10)


def bounded(fn: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """Run fn (cflib work) in a thread; fail the test instead of hanging past timeout_s."""
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # re-raised in the test thread
            box["error"] = exc
    t = threading.Thread(target=target, name=f"bounded:{what}", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        pytest.fail(f"{what} did not finish within {timeout_s} s (cflib hung?)")
    if "error" in box:
        raise box["error"]
    return box.get("value")
