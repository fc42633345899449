"""The dry run's simulator: `lander-hil sim` as a child process on loopback, for `fly --dry-run`.

`SimulatorProcess` starts `python -m lander_hil sim --flight F --port 0 --vrpn-port 0
--extpose-only --seed N` (free ports, and the drone's estimator fed only by the extpose the
service sends, as on a real drone), reads the URIs it announces on stdout, and then copies the
rest of its output to a file (the flight log's `sim.log`).  The flight service is then started
with those URIs exactly as it would be with a real radio and mocap: it never knows.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import sys
from pathlib import Path

#: Longest wait for the simulator to announce its servers (s); pybullet and torch imports are slow
#: on a loaded machine.
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 5.0

_CRTP_RE = re.compile(r"\b(udp://[0-9.]+:\d+)")
_VRPN_RE = re.compile(r"\b(vrpn://[0-9.]+:\d+)")


class SimulatorError(RuntimeError):
    """The simulator did not start (its last output lines say why)."""


class SimulatorProcess:
    """One `lander-hil sim` child process; `await start()` returns (crtp_uri, vrpn_uri)."""

    def __init__(self, flight: str, *, seed: int = 0, output: Path | None = None,
                 host: str = "127.0.0.1", extra_args: tuple[str, ...] = ()) -> None:
        self.flight = flight
        self.seed = seed
        self.output = output
        self.host = host
        self.extra_args = extra_args
        self.proc: asyncio.subprocess.Process | None = None
        self.crtp_uri: str | None = None
        self.vrpn_uri: str | None = None
        self._drain: asyncio.Task[None] | None = None
        self._tail: list[str] = []

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def command(self) -> list[str]:
        return [sys.executable, "-m", "lander_hil", "sim", "--flight", self.flight, "--host", self.host,
                "--port", "0", "--vrpn-port", "0", "--extpose-only", "--seed", str(self.seed),
                *self.extra_args]

    async def start(self, timeout_s: float = READY_TIMEOUT_S) -> tuple[str, str]:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = await asyncio.create_subprocess_exec(
            *self.command(), stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT, env=env, start_new_session=True)
        sink = open(self.output, "a", encoding="utf-8") if self.output else None
        try:
            await asyncio.wait_for(self._read_until_ready(sink), timeout_s)
        except asyncio.TimeoutError:
            await self.stop()
            raise SimulatorError(f"the simulator did not announce its servers within {timeout_s:g} s; "
                                 f"its last output: {' | '.join(self._tail[-5:]) or '(none)'}") from None
        except SimulatorError:
            await self.stop()
            raise
        assert self.crtp_uri and self.vrpn_uri
        self._drain = asyncio.create_task(self._copy_rest(sink), name="simulator output")
        return self.crtp_uri, self.vrpn_uri

    async def _read_until_ready(self, sink: object) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        while not (self.crtp_uri and self.vrpn_uri):
            raw = await self.proc.stdout.readline()
            if not raw:
                code = await self.proc.wait()
                raise SimulatorError(f"the simulator exited (code {code}) before it was ready; its last "
                                     f"output: {' | '.join(self._tail[-5:]) or '(none)'}")
            line = raw.decode("utf-8", errors="replace").rstrip()
            self._tail = (self._tail + [line])[-20:]
            if sink is not None:
                sink.write(line + "\n")  # type: ignore[attr-defined]
            if self.crtp_uri is None and (m := _CRTP_RE.search(line)) and "Crazyflie" in line:
                self.crtp_uri = m.group(1)
            if self.vrpn_uri is None and (m := _VRPN_RE.search(line)):
                self.vrpn_uri = m.group(1)

    async def _copy_rest(self, sink: object) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        try:
            while raw := await self.proc.stdout.readline():
                if sink is not None:
                    sink.write(raw.decode("utf-8", errors="replace"))  # type: ignore[attr-defined]
                    sink.flush()  # type: ignore[attr-defined]
        finally:
            if sink is not None:
                sink.close()  # type: ignore[attr-defined]

    async def stop(self) -> int | None:
        """SIGINT (the simulator stops cleanly), then SIGKILL after STOP_TIMEOUT_S; the exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.returncode is None:
            try:
                proc.send_signal(signal.SIGINT)
                await asyncio.wait_for(proc.wait(), STOP_TIMEOUT_S)
            except ProcessLookupError:
                pass
            except asyncio.TimeoutError:
                proc.kill()
                await proc.wait()
        if self._drain is not None:
            try:
                await asyncio.wait_for(self._drain, 2.0)
            except (asyncio.TimeoutError, Exception):  # noqa: BLE001
                self._drain.cancel()
            self._drain = None
        return proc.returncode
