"""A simulated motion-capture system: the drone's and the pad's poses with a real system's faults.

Frames are captured at `MocapConfig.rate_hz` on the simulation clock.  Each frame gets Gaussian
position noise (σ `position_noise_m` per axis) and a small random rotation (σ
`orientation_noise_rad` per axis), and becomes available `latency_s` after capture.  A frame of a
body is lost with probability `drop_probability`; inside a `dropouts` window `[start_s, duration_s]`
the DRONE body is not seen at all (the pad stays tracked).  `MocapSample.pose.t` is the capture
time, `received_at` = capture time + latency.  Deterministic for a seed.
"""

from __future__ import annotations

import math
import random
from collections import deque

import numpy as np

from lander_hil.config.flight import MocapConfig
from lander_hil.types import MocapSample, Quat, Vec3, new_mocap_sample
from lander_hil.sim.world import RigidState

_new_tuple = tuple.__new__   # Vec3 / Quat without the NamedTuple's Python-level __new__ (hot path)


class SimulatedMocap:
    """Captures poses at the mocap rate; `poll(now)` returns those whose latency has elapsed."""

    def __init__(self, cfg: MocapConfig, seed: int) -> None:
        self.cfg = cfg
        self._rng = random.Random(seed)
        # standard normals drawn in blocks (numpy, seeded): ~20x cheaper per value than random.gauss
        self._np_rng = np.random.default_rng(seed)
        self._normals: list[float] = []
        self._normal_i = 0
        self.period_s = 1.0 / cfg.rate_hz
        self.next_capture_t = 0.0
        self._frame = 0
        self._pending: deque[MocapSample] = deque()
        #: `received_at` (s) of the oldest captured, undelivered sample; inf when none waits.
        #: The rig's physics loop reads it to call `poll` only when a sample is due.
        self.next_delivery_t = math.inf
        self.frames_captured = 0
        self.frames_dropped = 0

    def in_dropout(self, t: float) -> bool:
        """True inside a configured dropout window (s) of the drone body."""
        for start, dur in self.cfg.dropouts:
            if start <= t < start + dur:
                return True
        return False

    def _measure(self, body: str, t: float, state_pos: tuple[float, float, float],
                 state_orn: tuple[float, float, float, float]) -> MocapSample:
        cfg = self.cfg
        sp, so = cfg.position_noise_m, cfg.orientation_noise_rad
        i = self._normal_i
        normals = self._normals
        if i + 6 > len(normals):
            normals = self._normals = self._np_rng.standard_normal(6 * 512).tolist()
            i = 0
        self._normal_i = i + 6
        n1, n2, n3, n4, n5, n6 = normals[i:i + 6]
        x, y, z = state_pos
        if sp > 0.0:
            x += n1 * sp; y += n2 * sp; z += n3 * sp
        qx, qy, qz, qw = state_orn
        if so > 0.0:
            # q_noise = small rotation (ex, ey, ez) rad, applied in the world frame: q' = dq * q
            ex, ey, ez = n4 * so * 0.5, n5 * so * 0.5, n6 * so * 0.5
            dw = math.sqrt(max(0.0, 1.0 - ex * ex - ey * ey - ez * ez))
            if qx == 0.0 and qy == 0.0 and qz == 0.0 and qw == 1.0:
                qx, qy, qz, qw = ex, ey, ez, dw  # dq * identity (the pad's pose), the same numbers
            else:
                qx, qy, qz, qw = (dw * qx + ex * qw + ey * qz - ez * qy,
                                  dw * qy - ex * qz + ey * qw + ez * qx,
                                  dw * qz + ex * qy - ey * qx + ez * qw,
                                  dw * qw - ex * qx - ey * qy - ez * qz)
            n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        return new_mocap_sample(body, t, _new_tuple(Vec3, (x, y, z)), _new_tuple(Quat, (qx, qy, qz, qw)),
                                t + cfg.latency_s)

    def observe(self, now: float, drone: RigidState, pad: RigidState) -> None:
        """Offer the true states at time `now` (s); a frame is captured when one is due."""
        if now + 1e-9 < self.next_capture_t:
            return
        self.capture(now, drone.position, drone.orientation, pad.position, pad.orientation)

    def capture(self, now: float, drone_pos: tuple[float, float, float], drone_orn: tuple[float, float, float, float],
                pad_pos: tuple[float, float, float], pad_orn: tuple[float, float, float, float]) -> None:
        """`observe` with plain tuples (the rig's hot path); captures unconditionally."""
        self._frame += 1
        self.next_capture_t = self._frame * self.period_s
        if self.next_capture_t <= now:  # started late (rig reset at t > 0): catch up
            self._frame = int(now / self.period_s) + 1
            self.next_capture_t = self._frame * self.period_s
        self.frames_captured += 1
        cfg = self.cfg
        rnd = self._rng.random
        if not (cfg.dropouts and self.in_dropout(now)) and not (cfg.drop_probability and rnd() < cfg.drop_probability):
            self._pending.append(self._measure(cfg.drone_body, now, drone_pos, drone_orn))
        else:
            self.frames_dropped += 1
        if not (cfg.drop_probability and rnd() < cfg.drop_probability):
            self._pending.append(self._measure(cfg.pad_body, now, pad_pos, pad_orn))
        if self._pending:
            self.next_delivery_t = self._pending[0].received_at

    def poll(self, now: float) -> list[MocapSample]:
        """Samples whose `received_at` ≤ now (s), oldest first."""
        out: list[MocapSample] = []
        pending = self._pending
        while pending and pending[0].received_at <= now + 1e-9:
            out.append(pending.popleft())
        self.next_delivery_t = pending[0].received_at if pending else math.inf
        return out

    def next_frame_t(self) -> float:
        """Sim time (s) at which the next sample becomes available: the oldest waiting sample's
        `received_at`, else the next capture plus the latency."""
        if self._pending:
            return self._pending[0].received_at
        return self.next_capture_t + self.cfg.latency_s
