"""`sim://spl`, `sim://path/to/flight.yaml`, or `sim://` with `rig=`: the SimRig's mocap in-process.

By default the source drives the rig in real time (advances it by the elapsed wall time every
`step_s`) and delivers the SimulatedMocap's frames.  Sim times are mapped onto the local monotonic
clock at start; the simulated mocap knows its latency, so `pose.t` is the capture time and
`received_at` the simulated arrival.  With `drive=False` someone else advances the rig and hands
the samples of `rig.advance()` to `feed()`.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any, Iterable, Sequence

from lander_hil.types import MocapSample
from lander_hil.mocap.source import MocapError, MocapSource


class SimMocapSource(MocapSource):
    def __init__(self, target: str, bodies: Sequence[str], *, rig: Any = None, seed: int = 0,
                 drive: bool = True, step_s: float = 0.005, **options: object) -> None:
        super().__init__(bodies, **options)  # type: ignore[arg-type]
        if rig is None:
            from lander_hil.config.flight import FlightConfigError, load_flight
            from lander_hil.sim.rig import SimRig
            try:
                flight = load_flight(target or "spl")
            except FlightConfigError as exc:
                raise MocapError(f"sim://{target}: {exc}") from None
            rig = SimRig(flight, seed)
            self._owns_rig = True
        else:
            self._owns_rig = False
        self.rig = rig
        self.drive = drive
        self.step_s = step_s
        cfg = rig.flight.mocap
        for body in (cfg.drone_body, cfg.pad_body):
            self._announce(body)
        self._offset_s: float | None = None  # local monotonic - sim time

    def feed(self, samples: Iterable[MocapSample]) -> None:
        """Deliver samples the rig produced (sim clock), mapped onto the local monotonic clock."""
        if self._offset_s is None:
            self._offset_s = time.monotonic() - self.rig.t
        off = self._offset_s
        for s in samples:
            self._deliver(s.body, s.pose.position, s.pose.orientation, received_at=s.received_at + off,
                          source_time=s.pose.t, latency_s=s.received_at - s.pose.t,
                          known_latency_s=s.received_at - s.pose.t)

    async def _run(self) -> None:
        try:
            if not self.drive:
                await asyncio.Event().wait()
            self._offset_s = time.monotonic() - self.rig.t
            while True:
                await asyncio.sleep(self.step_s)
                behind = time.monotonic() - self._offset_s - self.rig.t
                self.feed(self.rig.advance(min(max(behind, 0.0), 0.1)))
                if behind > 0.1:  # the host cannot keep up: slow the sim rather than burst
                    self._offset_s = time.monotonic() - self.rig.t
        finally:
            if self._owns_rig:
                self.rig.close()
