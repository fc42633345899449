"""The simulation rig: World + FirmwareEmulator + SimulatedMocap stepped together in lockstep.

Everything that runs the simulation (the eval runner, the gym env, `lander-hil sim`) drives a
`SimRig`; nothing else steps pybullet.  Per physics step: the firmware sees the true state and
returns motor commands, the world steps, the mocap captures a frame when one is due, and (with
`estimator_source="mocap"`) each drone frame reaches the firmware's estimator `LINK_LATENCY_S`
after the ground station received it, as extpose over the radio would (CrazySim does the same).
"""

from __future__ import annotations

import math
import random
from collections import deque
from typing import Literal, Mapping

from lander_hil.config.flight import FlightConfig
from lander_hil.types import IDENTITY_QUAT, MocapSample, Vec3
from lander_hil.firmware.params import load_param_file
from lander_hil.sim.crazyflie_model import load_model
from lander_hil.sim.firmware import FirmwareEmulator
from lander_hil.sim.mocap_model import SimulatedMocap
from lander_hil.sim.world import World

#: Radio latency (s) from the ground station to the drone's estimator (Crazyradio PA: 2-5 ms).
LINK_LATENCY_S = 0.004


def resolve_firmware_params(name_or_path: str) -> dict[str, float | int]:
    """A `firmware_params/*.yaml` set by path or by shipped name (`mocap_pid_kalman`), validated."""
    return load_param_file(name_or_path)


def draw_start_pose(flight: FlightConfig, seed: int) -> tuple[Vec3, float]:
    """Seeded start position (m) and yaw (rad): flight.drone ranges relative to the pad's top centre."""
    rng = random.Random(seed)
    d = flight.drone
    h = rng.uniform(*d.height_above_pad_m)
    r = rng.uniform(*d.horizontal_distance_m)
    bearing = rng.uniform(-math.pi, math.pi)
    yaw = rng.uniform(*d.yaw_rad)
    px, py = flight.pad.start_xy_m
    top = flight.pad.size_m
    return Vec3(px + r * math.cos(bearing), py + r * math.sin(bearing), top + h), yaw


class SimRig:
    """A simulated Crazyflie in its world, with the mocap that watches it."""

    def __init__(self, flight: FlightConfig, seed: int, *, physics_hz: float = 500.0, gui: bool = False,
                 airborne_start: bool | None = None, firmware_params: Mapping[str, float] | None = None,
                 estimator_source: Literal["mocap", "extpose"] = "mocap", firmware: str = "emulator",
                 start_upside_down: bool = False) -> None:
        if estimator_source not in ("mocap", "extpose"):
            raise ValueError(f"estimator_source must be 'mocap' or 'extpose', got {estimator_source!r}")
        self.flight = flight
        self.seed = seed
        self.estimator_source = estimator_source
        self.airborne_start = flight.drone.start_airborne if airborne_start is None else bool(airborne_start)
        if firmware_params is None and flight.firmware_params:
            firmware_params = resolve_firmware_params(flight.firmware_params)
        seeds = random.Random(seed)
        world_seed, fw_seed, mocap_seed, start_seed = (seeds.getrandbits(32) for _ in range(4))
        #: The drone model flown (flight.drone.model, default cf2; `--drone` sets it).
        self.model = load_model(flight.drone.model)
        self.world = World(flight, world_seed, physics_hz=physics_hz, gui=gui, model=self.model)
        # the battery: the flight file's capacity when it gives one, else the drone model's
        capacity_mah = (flight.drone.sim_battery_capacity_mah if "sim_battery_capacity_mah" in flight.drone.model_fields_set
                        else self.model.battery_capacity_mah)
        self.firmware = FirmwareEmulator(firmware_params, seed=fw_seed, battery_capacity_ah=capacity_mah / 1000.0,
                                         controller=firmware)
        # the firmware's hover thrust for an airborne start: this drone's hover command
        self.firmware.hover_thrust_pwm = self.model.hover_command
        self.mocap = SimulatedMocap(flight.mocap, mocap_seed)
        self.start_position, self.start_yaw_rad = draw_start_pose(flight, start_seed)
        x, y, z = self.start_position
        if self.airborne_start:
            self.world.reset(world_seed, self.start_position, drone_yaw_rad=self.start_yaw_rad, motors_spinning=True)
            self.firmware.initialise_hovering(0.0, self.world.drone_state())
        else:
            # start_upside_down: fault injection, a grounded drone put down on its back (tumbled)
            self.world.reset(world_seed, Vec3(x, y, 0.0), drone_yaw_rad=self.start_yaw_rad,
                             upside_down=start_upside_down)
        self.dt = self.world.dt
        self._steps = 0
        self._target_steps = 0
        self._to_estimator: deque[tuple[float, MocapSample]] = deque()
        self.t = 0.0

    def advance(self, duration_s: float) -> list[MocapSample]:
        """Run the whole physics steps that fit in `duration_s` (s, carried over between calls);
        return the mocap samples that became available meanwhile, oldest first."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"advance() needs a finite duration >= 0 s, got {duration_s!r}")
        self._target_steps = int(math.floor((self._target_steps * self.dt + duration_s) / self.dt + 1e-6))
        world, fw, mocap = self.world, self.firmware, self.mocap
        dt = self.dt
        feed = self.estimator_source == "mocap"
        drone_body = self.flight.mocap.drone_body
        to_est = self._to_estimator
        half = world.pad_half_size_m
        out: list[MocapSample] = []
        steps, target = self._steps, self._target_steps
        update, step = fw.update_raw, world.step
        # a drone whose thrust depends on the battery sees the firmware's battery voltage
        sag = self.model.uses_battery
        # Per physics step only the firmware and the world run; the mocap's capture, its deliveries
        # and the link's deliveries to the estimator are all "due at time T" events, so the loop
        # waits for the earliest of them (the same steps as testing each one every step).
        next_event = self._next_event()
        while steps < target:
            # the world's truth after the last step, its plain tuples (World.raw_*: no call, no allocation)
            if sag:
                world.battery_v = fw.log_value("pm.vbat")
            step(update(steps * dt, world.raw_pos, world.raw_orn, world.raw_vel, world.raw_avel))
            steps += 1
            t = steps * dt
            if t + 1e-9 < next_event:
                continue
            if t + 1e-9 >= mocap.next_capture_t:
                path = world.path
                mocap.capture(t, world.raw_pos, world.raw_orn, (path.x, path.y, path.z + half), IDENTITY_QUAT)
            if mocap.next_delivery_t <= t + 1e-9:
                for s in mocap.poll(t):
                    out.append(s)
                    if feed and s.body == drone_body:
                        to_est.append((s.received_at + LINK_LATENCY_S, s))
            while to_est and to_est[0][0] <= t + 1e-9:
                _, s = to_est.popleft()
                fw.external_pose(t, s.pose.position, s.pose.orientation)
            next_event = mocap.next_capture_t       # self._next_event(), inlined
            if mocap.next_delivery_t < next_event:
                next_event = mocap.next_delivery_t
            if to_est and to_est[0][0] < next_event:
                next_event = to_est[0][0]
        self._steps = steps
        self.t = steps * dt
        return out

    def _next_event(self) -> float:
        """Sim time (s) of the next mocap capture, mocap delivery or estimator delivery."""
        t = min(self.mocap.next_capture_t, self.mocap.next_delivery_t)
        if self._to_estimator and self._to_estimator[0][0] < t:
            t = self._to_estimator[0][0]
        return t

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> "SimRig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
