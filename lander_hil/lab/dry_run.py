"""The dry run's simulator: the simulated lab as a child process on loopback, for `fly --dry-run`.

`SimulatorProcess` starts the lab's own entry point, `python -m lander_hil.lab` (lab/serve.py),
with the arguments of its `LabSettings`: free ports (0) and the drone's estimator fed only by the
extpose the service sends, as on a real drone.  It reads the URIs the lab announces on stdout
(`serve.CRAZYFLIE_LINE`, `serve.VRPN_LINE`), and then copies the rest of its output to a file (the
flight log's `sim.log`).  The flight service is then started with those URIs exactly as it would
be with a real radio and mocap: it never knows.  A child process, not a task: the lab's real-time
loop then never shares the GIL with the flight's control loop.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import sys
from pathlib import Path

from lander_hil.lab.serve import CRAZYFLIE_LINE, VRPN_LINE, LabSettings

#: Longest wait for the simulator to announce its servers (s); pybullet and torch imports are slow
#: on a loaded machine.
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 5.0

#: The URIs in the lab's announcements (the text before `{uri}` in its line, then the URI).
_CRTP_RE = re.compile(re.escape(CRAZYFLIE_LINE.split("{uri}")[0]) + r"(udp://[0-9.]+:\d+)")
_VRPN_RE = re.compile(re.escape(VRPN_LINE.split("{uri}")[0]) + r"(vrpn://[0-9.]+:\d+)")


class SimulatorError(RuntimeError):
    """The simulator did not start (its last output lines say why)."""


class SimulatorProcess:
    """One simulated-lab child process; `await start()` returns (crtp_uri, vrpn_uri)."""

    def __init__(self, flight: str, *, seed: int = 0, output: Path | None = None,
                 host: str = "127.0.0.1", drone: str | None = None, firmware: str = "emulator") -> None:
        #: what the child serves: free ports, the estimator fed by the client's extpose only
        self.settings = LabSettings(flight=flight, drone=drone, seed=seed, host=host, crtp_port=0, vrpn_port=0,
                                    extpose_only=True, firmware=firmware)
        self.output = output
        self.proc: asyncio.subprocess.Process | None = None
        self.crtp_uri: str | None = None
        self.vrpn_uri: str | None = None
        self._drain: asyncio.Task[None] | None = None
        self._tail: list[str] = []

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def command(self) -> list[str]:
        """The child's command line: this interpreter, the lab's entry point, the settings."""
        return [sys.executable, "-m", "lander_hil.lab", *self.settings.argv()]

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
            if self.crtp_uri is None and (m := _CRTP_RE.search(line)):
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
