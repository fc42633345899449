"""The asyncio shells of the simulated Crazyflie: a CRTP-over-UDP server and the real-time runner.

`CrtpUdpServer` feeds datagrams to the sans-I/O `SimulatedCrazyflie` and sends its replies from
the bound socket to the client's latest address (cflib's socket is `connect()`ed and drops
anything else, crtp.md §0.2).  It serves one ground station at a time: while the current client
has been heard within `CLIENT_SILENCE_S`, datagrams from any other address are held unanswered
(counted and announced once per sender), so a second `lander-hil fly` or cflib script cannot
reconfigure or command a drone another one flies; cflib then never completes its connect, and
`CrazyflieLink.connect` times out saying the drone never answered.  Once the current client has
been silent that long (its process ended or hangs), or its socket is closed, the next sender is
served (see `CrtpUdpServer`).  `RealTimeSimulator` advances a `SimRig` by the wall-clock time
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
from collections import deque
from typing import Any, Callable, Mapping

from lander_hil.lab import DEFAULT_CRTP_PORT
from lander_hil.types import Pose
from lander_hil.protocols.crtp.client_compat import ClientCompatBackend
from lander_hil.protocols.crtp.simulated_crazyflie import SimulatedCrazyflie

log = logging.getLogger(__name__)

#: A client is active while it sends (`lander-hil fly` streams extpose and setpoints at 100 Hz from
#: its connect to its end; plain cflib scripts ping every 0.1 s): this long a silence (s) means it
#: has gone, and only then is another sender served.
CLIENT_SILENCE_S = 1.0
#: A waiting sender's datagrams are kept this long (s) and replayed when it is served: cflib never
#: resends over UDP, so a connect that started while the previous client was closing must not lose
#: its first request; anything older is stale (that client gave up or must not act on old commands).
WAITING_REPLAY_S = 2.0
#: Bounds on what waiting senders can make the simulator hold (a flood stays small and quiet).
MAX_WAITING_SENDERS = 4
MAX_WAITING_DATAGRAMS = 64
#: Least time (s) between two probes of the current client (see `_probe_client`).
PROBE_PERIOD_S = 0.1


class CrtpUdpServer(asyncio.DatagramProtocol):
    """Serve one simulated Crazyflie at udp://host:port to one ground station at a time.

    While the current client has been heard within `client_silence_s`, datagrams from any other
    address are held unanswered (a second ground station can neither command nor configure the
    drone; its cflib connect gets no answer and times out).  The current client is let go after
    that silence, or at once when its socket is gone (an empty probe datagram, which cflib ignores,
    comes back as ICMP port-unreachable); the earliest waiting sender is then served, its recent
    datagrams replayed in order.
    """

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
        self.refused_datagrams = 0                # held from other senders while a client is active
        # sender -> [(monotonic receive time, datagram)], in arrival order of the senders
        self._waiting: dict[tuple[str, int], deque[tuple[float, bytes]]] = {}
        self._last_probe = -math.inf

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
        heard = time.monotonic()
        if addr != self.client:
            if self.client is not None and heard - self._last_heard <= self._silence_s:
                self._hold(addr, data, heard)
                return
            if self.client is not None:
                self._release(f"silent for {heard - self._last_heard:.1f} s")
            self._waiting.pop(addr, None)
            self._serve(addr)
        self._last_heard = heard
        self._handle(data, addr)

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        for reply in self.crazyflie.receive_datagram(data, self._clock()):
            self._send(reply, addr)

    def _serve(self, addr: tuple[str, int]) -> None:
        self.client = addr
        self.connections += 1
        self._announce(f"client {addr[0]}:{addr[1]} connected (connection {self.connections})")

    def _hold(self, addr: tuple[str, int], data: bytes, heard: float) -> None:
        """Keep a second sender's datagram unanswered; say so once per sender."""
        self.refused_datagrams += 1
        queue = self._waiting.get(addr)
        if queue is None:
            for stale in [a for a, q in self._waiting.items() if heard - q[-1][0] > WAITING_REPLAY_S]:
                del self._waiting[stale]
            if len(self._waiting) >= MAX_WAITING_SENDERS:
                return
            queue = self._waiting[addr] = deque(maxlen=MAX_WAITING_DATAGRAMS)
            current = self.client
            assert current is not None
            self._announce(f"client {addr[0]}:{addr[1]} refused: {current[0]}:{current[1]} is connected "
                           f"(one ground station at a time; another is served once it has been silent "
                           f"for {self._silence_s:.1f} s or has closed its socket)")
        queue.append((heard, data))
        self._probe_client(heard)

    def _probe_client(self, now: float) -> None:
        """An empty datagram to the current client: cflib ignores it, a closed socket answers ICMP."""
        if self.client is not None and now - self._last_probe >= PROBE_PERIOD_S:
            self._last_probe = now
            self._send(b"", self.client)

    def _release(self, why: str) -> None:
        client, self.client = self.client, None
        if client is not None:
            self._announce(f"client {client[0]}:{client[1]} disconnected ({why}; the firmware "
                           "watchdogs act)")

    def _serve_waiting(self) -> None:
        """After a release: serve the earliest waiting sender that is still recent, replaying."""
        now = time.monotonic()
        while self.client is None and self._waiting:
            addr = next(iter(self._waiting))
            recent = [d for t, d in self._waiting.pop(addr) if now - t <= WAITING_REPLAY_S]
            if not recent:
                continue
            self._serve(addr)
            self._last_heard = now
            for data in recent:
                self._handle(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable: on loopback only the current client is ever sent to, so its socket
        # is closed (its process ended); let it go now rather than after the silence.
        self.send_errors += 1
        if isinstance(exc, ConnectionRefusedError) and self.client is not None:
            self._release("its socket is closed")
            self._serve_waiting()

    # ------------------------------------------------------------ called by the runner
    def _send(self, datagram: bytes, addr: tuple[str, int]) -> None:
        if self._transport is not None:
            self._transport.sendto(datagram, addr)

    def flush_logs(self) -> None:
        """Send the log blocks that are due at the current sim time to the current client."""
        packets = self.crazyflie.due_log_packets(self._clock())
        if self.client is not None:
            for p in packets:
                self._send(p, self.client)

    def check_client(self) -> None:
        """Let go of a client that has gone silent (its process died or hangs); serve the next."""
        if self.client is not None and time.monotonic() - self._last_heard > self._silence_s:
            self._release(f"silent for {self._silence_s:.1f} s")
        if self.client is None and self._waiting:
            self._serve_waiting()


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
        mocap = getattr(self.rig, "mocap", None)    # a rig without mocap (CRTP only) has none
        if mocap is None:
            return None
        return float(mocap.next_frame_t())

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
                    if frame is not None and steps >= frame[0]:
                        # behind real time (a busy CPU): run to the frame that is due and publish it
                        # now, the next one on the next turn, so that every frame goes out on its
                        # own and none is folded into a later one
                        steps = frame[0]
                    elif frame is not None and frame[1] - time.monotonic() <= self.PRECISE_WAKE_S \
                            and frame[0] <= max_steps:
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
