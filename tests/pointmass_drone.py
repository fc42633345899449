"""A tiny stand-in for drone + firmware, so the control core is tested without pybullet.

Position setpoints go through the Crazyflie's cascade in its simplest form: the position loop
(Kp 2, velocity limit 1.1 m/s, as posCtlPid defaults) feeds a first-order velocity response
(time constant ~0.15 s, like the velocity/attitude loops), and the drone rests on the pad top or
the floor once it reaches them with motors stopped or pushed down.
"""

from __future__ import annotations

import math
import random

from lander_hil.types import IDENTITY_QUAT, MocapSample, Pose, Vec3


class PointMassRig:
    def __init__(self, drone=(1.0, 0.5, 1.5), pad=(0.0, 0.0, 0.5), pad_velocity=(0.0, 0.0, 0.0),
                 pad_half_size=0.25, tau_s=0.15, seed=0, noise_m=0.0005, latency_s=0.005):
        self.p = list(drone)
        self.v = [0.0, 0.0, 0.0]
        self.pad = list(pad)
        self.pad_v = list(pad_velocity)
        self.half = pad_half_size
        self.tau = tau_s
        self.t = 0.0
        self.sp = None
        self.stopped = False
        self.rng = random.Random(seed)
        self.noise = noise_m
        self.latency = latency_s
        self.reversal_period_s = None

    def command_position(self, now, x, y, z, yaw_deg=0.0):
        self.sp = (x, y, z)

    def command_stop(self, now):
        self.stopped = True

    def _surface(self):
        over = abs(self.p[0] - self.pad[0]) <= self.half and abs(self.p[1] - self.pad[1]) <= self.half
        return self.pad[2] if over else 0.0

    def advance(self, dt, substeps=5):
        h = dt / substeps
        for _ in range(substeps):
            self.t += h
            if self.reversal_period_s and int(self.t / self.reversal_period_s) != int((self.t - h) / self.reversal_period_s):
                self.pad_v = [-c for c in self.pad_v]
            for i in range(3):
                self.pad[i] += self.pad_v[i] * h
            surface = self._surface()
            if self.stopped and self.p[2] <= surface + 0.011:
                self.v = list(self.pad_v) if surface > 0.0 else [0.0, 0.0, 0.0]
                for i in range(3):
                    self.p[i] += self.v[i] * h
                continue
            if self.stopped:
                vcmd = [self.v[0] * 0.9, self.v[1] * 0.9, -3.0]
            elif self.sp is None:
                vcmd = [0.0, 0.0, 0.0]
            else:
                vcmd = [max(-1.1, min(1.1, 2.0 * (s - p))) for s, p in zip(self.sp, self.p)]
            for i in range(3):
                self.v[i] += (vcmd[i] - self.v[i]) * min(1.0, h / self.tau)
                self.p[i] += self.v[i] * h
            if self.p[2] <= surface + 0.01:
                self.p[2] = surface + 0.01
                on_pad = surface > 0.0
                self.v = list(self.pad_v) if on_pad else [0.0, 0.0, 0.0]
                if on_pad and self.stopped:
                    self.v = list(self.pad_v)
        stamp = self.t - self.latency
        n = lambda: self.rng.gauss(0.0, self.noise)
        return [MocapSample("cf1", Pose(stamp, Vec3(*(c + n() for c in self.p)), IDENTITY_QUAT), self.t),
                MocapSample("pad", Pose(stamp, Vec3(*(c + n() for c in self.pad)), IDENTITY_QUAT), self.t)]


def fly(pilot, rig, duration_s=20.0, dt=0.01, faults=None):
    """Run pilot and rig in lockstep; `faults(t, samples) -> samples` may drop or corrupt them."""
    decisions = []
    while rig.t < duration_s and not pilot.state.finished:
        samples = rig.advance(dt)
        if faults is not None:
            samples = faults(rig.t, samples)
        for s in samples:
            pilot.on_mocap(s)
        d = pilot.tick(rig.t)
        if d.stop_motors:
            rig.command_stop(rig.t)
        elif d.setpoint is not None:
            rig.command_position(rig.t, d.setpoint.x, d.setpoint.y, d.setpoint.z, math.degrees(d.setpoint.yaw))
        decisions.append(d)
    return decisions
