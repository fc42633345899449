"""The asyncio shells of the simulated Crazyflie: a CRTP-over-UDP server and the real-time runner.

`CrtpUdpServer` feeds datagrams to the sans-I/O `SimulatedCrazyflie` and sends its replies from
the bound socket to the client's latest address (cflib's socket is `connect()`ed and drops
anything else, crtp.md §0.2).  `RealTimeSimulator` advances a `SimRig` by the wall-clock time
elapsed, in slices of a few ms, and streams due log blocks after each slice.  With an
externally-driven VRPN server (`rate_hz=None`) it also wakes at the wall time at which the rig's
next mocap frame becomes available (capture + latency), advances exactly to it and publishes the
frame at that wall time, so frames leave on the rig's mocap clock, as a real mocap system sends them.
Everything runs on one event loop thread, so the rig is never touched from two threads.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any, Callable, Mapping

from lander_hil.core.types import Pose
from lander_hil.protocols.crtp.client_compat import ClientCompatBackend
from lander_hil.protocols.crtp.simulated_crazyflie import SimulatedCrazyflie

log = logging.getLogger(__name__)

#: cflib pings every 0.1 s once connected; this long a silence means the client has gone.
CLIENT_SILENCE_S = 1.0
DEFAULT_CRTP_PORT = 19850


class CrtpUdpServer(asyncio.DatagramProtocol):
    """Serve one simulated Crazyflie at udp://host:port; one client at a time, as a radio has."""

    def __init__(self, crazyflie: SimulatedCrazyflie, clock: Callable[[], float], *,
                 host: str = "127.0.0.1", port: int = DEFAULT_CRTP_PORT,
                 announce: Callable[[str], None] | None = None,
                 client_silence_s: float = CLIENT_SILENCE_S) -> None:
        self.crazyflie = crazyflie
        self._clock = clock                       # sim time (s): the `now` of the protocol
        self.host, self._requested_port = host, port
        self._announce = announce or (lambda line: log.info("%s", line))
        self._silence_s = client_silence_s
        self._transport: asyncio.DatagramTransport | None = None
        self.client: tuple[str, int] | None = None
        self._last_heard = 0.0                    # wall clock (monotonic s)
        self.connections = 0
        self.send_errors = 0

    # ------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=(self.host, self._requested_port))

    @property
    def port(self) -> int:
        if self._transport is None:
            raise RuntimeError("server not started")
        return self._transport.get_extra_info("sockname")[1]

    @property
    def uri(self) -> str:
        return f"udp://{self.host}:{self.port}"

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    # ------------------------------------------------------------ asyncio callbacks
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr != self.client:
            if self.client is not None:
                self._announce(f"client {self.client[0]}:{self.client[1]} replaced by a new one")
            self.client = addr
            self.connections += 1
            self._announce(f"client {addr[0]}:{addr[1]} connected (connection {self.connections})")
        self._last_heard = time.monotonic()
        for reply in self.crazyflie.receive_datagram(data, self._clock()):
            self._send(reply, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a vanished client: the firmware keeps flying on its own.
        self.send_errors += 1

    # ------------------------------------------------------------ called by the runner
    def _send(self, datagram: bytes, addr: tuple[str, int]) -> None:
        if self._transport is not None:
            self._transport.sendto(datagram, addr)

    def flush_logs(self) -> None:
        """Send the log blocks that are due at the current sim time to the latest client."""
        packets = self.crazyflie.due_log_packets(self._clock())
        if self.client is not None:
            for p in packets:
                self._send(p, self.client)

    def check_client(self) -> None:
        """Announce a client that has gone silent (its socket closed, its process died)."""
        if self.client is not None and time.monotonic() - self._last_heard > self._silence_s:
            self._announce(f"client {self.client[0]}:{self.client[1]} disconnected "
                           f"(silent for {self._silence_s:.1f} s; the firmware watchdogs act)")
            self.client = None


#: The kernel's sleep wakes ~0.1-0.25 ms late here (timer slack, scheduling): sleep until this
#: long before a frame's wall time, then spin the rest (s).
SPIN_TAIL_S = 0.0003


def _hold_until(t: float) -> None:
    """Block until monotonic time `t` precisely without burning a core for the whole wait.

    asyncio's selector rounds timeouts up to whole ms, so the event loop cannot release a frame
    on time; a thread sleep is precise to a few hundred us, and spinning only that tail keeps the
    CPU free for the flight service on a small machine (a 1.5 ms spin per frame on both sides
    made the two processes deschedule each other).
    """
    rest = t - time.monotonic() - SPIN_TAIL_S
    if rest > 0:
        time.sleep(rest)
    while time.monotonic() < t:
        pass


class RealTimeSimulator:
    """A SimRig in real time, served over CRTP (and VRPN when a server factory is given)."""

    SLICE_S = 0.003          # wall time between rig advances
    MAX_CATCH_UP_S = 0.05    # at most this much sim time per slice; beyond, real time is dropped
    BEHIND_WARN_S = 0.1
    #: Wake this long (s) before a mocap frame is due, compute it, and hold it until its wall time
    #: (asyncio's selector rounds timeouts up to whole ms, and a wake-up on a busy machine is late
    #: by a few hundred us more: with 1.5 ms, ~1 % of frames went out late).
    PRECISE_WAKE_S = 0.0025

    def __init__(self, rig: Any, *, host: str = "127.0.0.1", crtp_port: int = DEFAULT_CRTP_PORT,
                 announce: Callable[[str], None] | None = None,
                 vrpn_factory: Callable[[Callable[[], Mapping[str, Pose]]], Any] | None = None,
                 ) -> None:
        self.rig = rig
        self._announce = announce or (lambda line: log.info("%s", line))
        # the emulator plus the params and log variables cfclient asks for (client_compat.py)
        backend = ClientCompatBackend(rig.firmware)
        self.crazyflie = SimulatedCrazyflie(backend, param_specs=backend.param_specs)
        self.crtp = CrtpUdpServer(self.crazyflie, lambda: self.rig.t, host=host, port=crtp_port,
                                  announce=self._announce)
        self._new_poses: dict[str, Pose] = {}
        self.vrpn = vrpn_factory(self._take_new_poses) if vrpn_factory else None
        #: The VRPN server sends on our frames (rate_hz=None) rather than on its own timer.
        self._vrpn_driven = (self.vrpn is not None and getattr(self.vrpn, "rate_hz", 0.0) is None
                             and callable(getattr(self.vrpn, "publish", None)))
        self.frames_published = 0
        self._stop = asyncio.Event()
        self.behind_events = 0
        self.after_advance: list[Callable[[], None]] = []     # hooks for benchmarks

    def _take_new_poses(self) -> dict[str, Pose]:
        """The poses captured since the last VRPN cycle, each body's newest, then forgotten.

        A real mocap system sends nothing for a body it cannot see; re-sending the last pose would
        hide a dropout from the ground station (it would fly on a frozen, "fresh" pose).
        """
        fresh, self._new_poses = self._new_poses, {}
        return fresh

    async def start(self) -> None:
        await self.crtp.start()
        if self.vrpn is not None:
            await self.vrpn.start()

    def stop(self) -> None:
        self._stop.set()

    def _next_frame_t(self) -> float | None:
        """Sim time (s) at which the rig's next mocap sample becomes available, if known.

        The earliest captured-but-undelivered sample's `received_at`, else the next capture plus
        the mocap latency.
        """
        mocap = getattr(self.rig, "mocap", None)
        if mocap is None:
            return None
        pending = getattr(mocap, "_pending", None)
        if pending:
            return float(pending[0].received_at)
        next_capture = getattr(mocap, "next_capture_t", None)
        if next_capture is None:
            return None
        latency = float(getattr(getattr(mocap, "cfg", None), "latency_s", 0.0) or 0.0)
        return float(next_capture) + latency

    async def run(self) -> None:
        """Advance the rig with the wall clock until stop(); serve CRTP meanwhile.

        With an externally-driven VRPN server, each mocap frame is computed just before its wall
        time (at most `PRECISE_WAKE_S` ahead), held, and published at that wall time exactly.
        """
        dt = float(getattr(self.rig.world, "dt", 0.002))
        wall0, sim0 = time.monotonic(), self.rig.t
        last_warn = -1e9
        max_steps = int(self.MAX_CATCH_UP_S / dt + 1e-9)
        try:
            while not self._stop.is_set():
                lag = sim0 + (time.monotonic() - wall0) - self.rig.t
                if lag > self.BEHIND_WARN_S:
                    self.behind_events += 1
                    now = time.monotonic()
                    if now - last_warn > 5.0:
                        self._announce(f"warning: the simulation fell {lag * 1000:.0f} ms behind "
                                       "real time (CPU busy); dropping the backlog")
                        last_warn = now
                    wall0, sim0 = time.monotonic(), self.rig.t
                    lag = dt
                steps = int(min(lag, self.MAX_CATCH_UP_S) / dt + 1e-9)
                release_at: float | None = None
                if self._vrpn_driven:
                    frame = self._next_frame(dt, wall0, sim0)
                    if frame is not None and frame[1] - time.monotonic() <= self.PRECISE_WAKE_S \
                            and steps < frame[0] <= max_steps:
                        steps, release_at = frame[0], frame[1]   # run ahead to the frame, hold it
                if steps > 0:
                    samples = self.rig.advance(steps * dt)
                    for sample in samples:
                        self._new_poses[sample.body] = sample.pose
                    if samples and self._vrpn_driven and self.vrpn is not None:
                        if release_at is not None:
                            _hold_until(release_at)
                        self.vrpn.publish()     # bodies() = the frame(s) that just emerged
                        self.frames_published += 1
                    for hook in self.after_advance:
                        hook()
                self.crtp.flush_logs()
                self.crtp.check_client()
                await asyncio.sleep(self._sleep_s(dt, wall0, sim0))
        finally:
            await self.close()

    def _next_frame(self, dt: float, wall0: float, sim0: float) -> tuple[int, float] | None:
        """(physics steps from now, wall time) at which the rig's next mocap sample emerges."""
        frame_t = self._next_frame_t()
        if frame_t is None or not math.isfinite(frame_t):
            return None
        # the rig delivers a sample at the first whole step at or after its received_at
        t = self.rig.t
        frame_steps = max(1, math.ceil((frame_t - t) / dt - 1e-6))
        return frame_steps, wall0 + (t + frame_steps * dt - sim0)

    def _sleep_s(self, dt: float, wall0: float, sim0: float) -> float:
        """Wall time to sleep on the event loop: a slice, or less when the next mocap frame is due
        (to wake `PRECISE_WAKE_S` before it, compute it and release it on time)."""
        if not self._vrpn_driven:
            return self.SLICE_S
        frame = self._next_frame(dt, wall0, sim0)
        if frame is None:
            return self.SLICE_S
        return min(self.SLICE_S, max(0.0, frame[1] - time.monotonic() - self.PRECISE_WAKE_S))

    async def close(self) -> None:
        await self.crtp.close()
        if self.vrpn is not None:
            await self.vrpn.close()
            self.vrpn = None
