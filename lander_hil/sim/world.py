"""The simulated world: a Crazyflie 2.x, the moving landing cube and the floor, on pybullet.

One pybullet physics client per `World` (DIRECT, or GUI when asked), so several worlds can live in
one process (parallel evaluation, tests).  Deterministic for a seed: the pad path, the wind and
the impeller draw from generators seeded from it, and `reset` rebuilds the pybullet scene.

Per physics step the drone gets ONE external force (world frame, at the centre of mass) and ONE
torque (body frame) that sum everything: rotor thrust kf·rpm², ground effect, rotor drag, wind
and the impeller; yaw torque is ±km·rpm² per rotor (layout and spin directions in
crazyflie_model.py).  Motor speeds follow the commands through the drone model's thrust map
(`drones/*.yaml`: the CF2.0 PWM map or the CF2.1 force map, with battery sag where the model has
it: the rig hands the firmware's battery voltage to `battery_v`) and a first-order lag with the
model's spin-up and spin-down time constants.  The drone
state is read once after each `stepSimulation` and cached, so one step costs five pybullet calls
for the drone (force, torque, step, pose, velocity) plus one for a moving pad (1.2 on average).

Ground effect (gym-pybullet-drones' model): each prop's thrust is raised by
`gnd_eff_coeff · (r_prop / 4h)²`, h = the prop's height above the surface under it (the pad's top
face when the prop is over the pad, the floor otherwise), clipped below at the model's clip height
(≈ 3.8 cm) and ignored above `GROUND_EFFECT_MAX_H_M` (< 0.2 % there) or when the drone is upside
down.

The pad is a heavy (1 t) dynamic box, not a static one: its velocity is set every step from the
path (`pad_paths.py`: the path's displacement over that step), so the contact solver sees a moving
surface and friction carries a drone resting on it (a static body moved by teleporting would slide
away under it).  pybullet's integration of that velocity puts the cube where the path is at the end
of the step; its pose is also set from the path once per control step, which bounds what a landing
drone's push can move it (measured: < 1e-7 m).  Its gravity drop over one step is pre-compensated,
it does not rotate, and it does not collide with the floor (CTL moves it vertically).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, replace

from lander_hil.config.flight import FlightConfig
from lander_hil.types import IDENTITY_QUAT, Quat, Vec3, quat_from_euler
from lander_hil.sim.crazyflie_model import (GRAVITY_MPS2, MOTOR_LAYOUT, MOTOR_YAW_SIGN, RPM_TO_RADPS,
                                            CrazyflieModel, load_model)
from lander_hil.sim.pad_paths import PadPath
from lander_hil.sim.quiet_pybullet import import_pybullet
from lander_hil.sim.wind import Impeller, PaperWind

pb = import_pybullet()   # without its "pybullet build time" banner on stderr

#: Lowest physics rate accepted (Hz): below it the attitude loop and contacts misbehave.
MIN_PHYSICS_HZ = 240.0
#: Above this prop height (m) the ground effect is ignored (its gain is < 0.2 % there).
GROUND_EFFECT_MAX_H_M = 0.5
#: Coulomb friction of the drone's feet and the pad / floor (rubbery pad, plastic feet).
FRICTION = 1.0
PAD_MASS_KG = 1000.0
_RPM_TO_RADPS = RPM_TO_RADPS
#: Emptied headless physics clients kept for reuse within this process (see World.close).
_POOL: list[int] = []
_POOL_MAX = 4
_apply_force, _apply_torque, _step_simulation = pb.applyExternalForce, pb.applyExternalTorque, pb.stepSimulation
_get_pose, _get_velocity = pb.getBasePositionAndOrientation, pb.getBaseVelocity
_reset_pose, _reset_velocity = pb.resetBasePositionAndOrientation, pb.resetBaseVelocity
_WORLD_FRAME, _LINK_FRAME = pb.WORLD_FRAME, pb.LINK_FRAME
_NO_ROTATION, _ZERO3 = (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)
assert MOTOR_YAW_SIGN == (-1.0, 1.0, -1.0, 1.0) and MOTOR_LAYOUT == ((1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)), \
    "World.step hard-codes the CF2 motor layout and spin directions"


@dataclass(frozen=True, slots=True)
class RigidState:
    """A rigid body's state in the world frame."""

    position: Vec3  # m
    orientation: Quat  # (x, y, z, w)
    velocity: Vec3  # m/s
    angular_velocity: Vec3  # rad/s, world frame


class WorldError(ValueError):
    """A world that cannot be built as asked (rate, start pose)."""


class World:
    """pybullet scene with the drone, the landing cube and the floor; `step` advances one physics step.

    After every `reset` and `step` the drone's true state is also held as pybullet's own plain
    tuples, for hot paths that must not allocate (the rig's physics loop): `raw_pos` (m),
    `raw_orn` (x, y, z, w), `raw_vel` (m/s, world), `raw_avel` (rad/s, world).  Read them, never
    assign them; `drone_state()` is the same as a RigidState, `drone_raw()` as one tuple.
    """

    raw_pos: tuple[float, float, float]
    raw_orn: tuple[float, float, float, float]
    raw_vel: tuple[float, float, float]
    raw_avel: tuple[float, float, float]

    def __init__(self, flight: FlightConfig, seed: int, *, physics_hz: float = 500.0, gui: bool = False,
                 model: CrazyflieModel | None = None) -> None:
        if not (math.isfinite(physics_hz) and physics_hz >= MIN_PHYSICS_HZ):
            raise WorldError(f"physics_hz must be at least {MIN_PHYSICS_HZ:g} Hz, got {physics_hz!r}")
        self.flight = flight
        self.physics_hz = float(physics_hz)
        self.dt = 1.0 / self.physics_hz
        self._g_dt = GRAVITY_MPS2 * self.dt  # the pad's gravity pre-compensation per step (m/s)
        #: Battery voltage (V) the rotor model sees; None = nominal (the rig sets it each step for a
        #: drone model whose thrust depends on it).
        self.battery_v: float | None = None
        #: Per-motor thrust multipliers M1..M4 (None: all 1); see `set_motor_thrust_factors`.
        self._motor_thrust_factors: tuple[float, float, float, float] | None = None
        # the drone model (default: the flight's drone.model, else cf2); the setter derives the
        # per-step constants
        self.model = model if model is not None else load_model(flight.drone.model)
        self.pad_half_size_m = flight.pad.size_m / 2.0
        self.gui = gui
        self._client = _POOL.pop() if (_POOL and not gui) else pb.connect(pb.GUI if gui else pb.DIRECT)
        if self._client < 0:
            raise WorldError("pybullet could not open a physics client" + (" (GUI needs a display)" if gui else ""))
        self._steps_per_control = max(1, round(self.physics_hz / flight.control_rate_hz))
        self.t = 0.0
        self.reset(seed)

    # ---------------------------------------------------------------- set-up
    def reset(self, seed: int, drone_position: Vec3 | None = None, *, drone_yaw_rad: float = 0.0,
              motors_spinning: bool = False, upside_down: bool = False) -> None:
        """Rebuild the scene for `seed`: pad at its start, drone at `drone_position` (m, default
        resting on the floor at the origin), level, at yaw `drone_yaw_rad`, at rest.
        `motors_spinning` starts the rotors at hover speed (an airborne start); `upside_down` lays it
        on its back (fault injection: a drone put down the wrong way up)."""
        c = self._client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0.0, 0.0, -GRAVITY_MPS2, physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=self.dt, deterministicOverlappingPairs=1, physicsClientId=c)
        if self.gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=c)
        self.seed = seed
        self.t = 0.0
        self._step_count = 0
        seeds = random.Random(seed)
        path_seed, wind_seed, imp_seed = (seeds.getrandbits(32) for _ in range(3))
        size = self.flight.pad.size_m
        sx, sy = self.flight.pad.start_xy_m
        self.path = PadPath(self.flight.pad.path, (sx, sy, size / 2.0), path_seed)
        self.wind = PaperWind(self.flight.wind, wind_seed)
        self.impeller = Impeller(self.flight.wind.impeller, imp_seed)
        self.wind_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)

        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.floor_id = pb.createMultiBody(0.0, plane, physicsClientId=c)
        half = self.pad_half_size_m
        box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(half, half, half), physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=(half, half, half), rgbaColor=(0.85, 0.1, 0.1, 1.0),
                                   physicsClientId=c) if self.gui else -1
        self._pad_moves = self.flight.pad.path.kind != "static"
        self.pad_id = pb.createMultiBody(PAD_MASS_KG if self._pad_moves else 0.0, box, vis, (self.path.x, self.path.y, self.path.z),
                                         physicsClientId=c)
        self.drone_id = pb.loadURDF(self.model.urdf_path, (0.0, 0.0, 1.0), flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                    physicsClientId=c)
        m = self.model  # mass and inertia from the drone model (the URDF gives the geometry)
        pb.changeDynamics(self.drone_id, -1, mass=m.mass_kg, localInertiaDiagonal=(m.ixx, m.iyy, m.izz),
                          physicsClientId=c)
        pb.setCollisionFilterPair(self.pad_id, self.floor_id, -1, -1, 0, physicsClientId=c)
        for body in (self.floor_id, self.pad_id, self.drone_id):
            pb.changeDynamics(body, -1, lateralFriction=FRICTION, restitution=0.0, linearDamping=0.0,
                              angularDamping=0.0, physicsClientId=c)
        if drone_position is None:
            drone_position = Vec3(0.0, 0.0, 0.0)
            rest = True
        else:
            rest = False
        x, y, z = (float(v) for v in drone_position)
        if rest or z < self.model_half_height_m:
            z = self.surface_height(x, y) + self.model_half_height_m
        if not all(math.isfinite(v) for v in (x, y, z, drone_yaw_rad)):
            raise WorldError(f"drone start pose must be finite, got {(x, y, z)} yaw {drone_yaw_rad}")
        roll = math.pi if upside_down else 0.0
        pb.resetBasePositionAndOrientation(self.drone_id, (x, y, z), quat_from_euler(roll, 0.0, drone_yaw_rad),
                                           physicsClientId=c)
        hover = self.model.hover_rpm if motors_spinning else 0.0
        self.rpm = [hover, hover, hover, hover]
        self._place_pad()
        self._read_drone()

    model_half_height_m = 0.0125  # half the collision cylinder's length (cf2x.urdf)

    @property
    def model(self) -> CrazyflieModel:
        """The airframe constants in use (the drone model; replaceable for domain randomisation:
        the rotor model follows at the next step, mass/inertia must be changed in pybullet too)."""
        return self._model

    @model.setter
    def model(self, m: CrazyflieModel) -> None:
        self._model = m
        self._lag_alpha = 1.0 - math.exp(-self.dt / m.motor_tau_up_s)
        self._lag_alpha_down = 1.0 - math.exp(-self.dt / m.motor_tau_down_s)
        # the plain PWM map (no battery dependence) is inlined in `step`; others call target_rpm
        self._plain_pwm = m.thrust_map == "pwm_rpm_quadratic" and m.voltage_reference_v is None
        self._props = tuple((sx * m.prop_offset_m, sy * m.prop_offset_m) for sx, sy in MOTOR_LAYOUT)
        self._ge_clip = m.ground_effect_clip_m
        self._ge_k = m.gnd_eff_coeff * (m.prop_radius_m / 4.0) ** 2
        # everything `step` reads from the model, in one tuple (one attribute load per step)
        self._step_consts = (self._lag_alpha, self._lag_alpha_down, m.pwm_to_rpm_a, m.pwm_to_rpm_b, m.kf,
                             m.kf_linear, m.km, m.prop_offset_m, m.drag_coeff_xy, m.drag_coeff_z, self._ge_clip,
                             self._ge_k)

    def surface_height(self, x: float, y: float) -> float:
        """Height (m) of the surface under (x, y): the pad's top face over the pad, else the floor."""
        p = self.path
        h = self.pad_half_size_m
        if abs(x - p.x) <= h and abs(y - p.y) <= h:
            return p.z + h
        return 0.0

    def _place_pad(self) -> None:
        p = self.path
        c = self._client
        pb.resetBasePositionAndOrientation(self.pad_id, (p.x, p.y, p.z), (0.0, 0.0, 0.0, 1.0), physicsClientId=c)
        pb.resetBaseVelocity(self.pad_id, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), physicsClientId=c)

    def _read_drone(self) -> None:
        c = self._client
        self.raw_pos, self.raw_orn = pb.getBasePositionAndOrientation(self.drone_id, physicsClientId=c)
        self.raw_vel, self.raw_avel = pb.getBaseVelocity(self.drone_id, physicsClientId=c)

    # ---------------------------------------------------------------- stepping
    def step(self, motor_pwm: tuple[int, int, int, int]) -> None:
        """Advance one physics step with the four 16-bit motor commands (M1..M4)."""
        # hot path (500 Hz): plain floats, the model's constants unpacked from one tuple, the rest
        # of the rotation matrix only where the ground effect needs it, the per-prop ground effect
        # and the pad's motion unrolled inline
        n = self._step_count
        control_step = n % self._steps_per_control == 0
        if control_step:
            self.wind_force_n = self.wind.control_step()
            self.impeller.control_step(self.dt * self._steps_per_control)
        n += 1
        self._step_count = n
        a, ad, ra, rb, kf, kf1, km, o, cdxy, cdz, ge_clip, ge_k = self._step_consts
        # motor lag: first order on rpm towards the commanded speed, exact discretisation, the
        # spin-up constant while speeding up and the spin-down one while slowing down
        rpm = self.rpm
        p1, p2, p3, p4 = motor_pwm
        w1, w2, w3, w4 = rpm
        if self._plain_pwm:
            c1 = ra * p1 + rb if p1 > 0 else 0.0
            c2 = ra * p2 + rb if p2 > 0 else 0.0
            c3 = ra * p3 + rb if p3 > 0 else 0.0
            c4 = ra * p4 + rb if p4 > 0 else 0.0
        else:
            target, vbat = self._model.target_rpm, self.battery_v
            c1 = target(p1, vbat); c2 = target(p2, vbat); c3 = target(p3, vbat); c4 = target(p4, vbat)
        w1 = w1 + (c1 - w1) * (a if c1 >= w1 else ad)
        w2 = w2 + (c2 - w2) * (a if c2 >= w2 else ad)
        w3 = w3 + (c3 - w3) * (a if c3 >= w3 else ad)
        w4 = w4 + (c4 - w4) * (a if c4 >= w4 else ad)
        rpm[0] = w1; rpm[1] = w2; rpm[2] = w3; rpm[3] = w4
        s1 = w1 * w1; s2 = w2 * w2; s3 = w3 * w3; s4 = w4 * w4
        # the body z axis in the world (third column of the rotation matrix), from the cached quaternion
        qx, qy, qz, qw = self.raw_orn
        r02 = 2.0 * (qx * qz + qy * qw); r12 = 2.0 * (qy * qz - qx * qw); r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        pos = self.raw_pos
        px, py, pz = pos
        t1 = kf * s1; t2 = kf * s2; t3 = kf * s3; t4 = kf * s4
        if kf1:
            t1 += kf1 * w1; t2 += kf1 * w2; t3 += kf1 * w3; t4 += kf1 * w4
        gains = self._motor_thrust_factors
        if gains is not None:  # per-motor asymmetry / battery sag (domain randomisation)
            t1 *= gains[0]; t2 *= gains[1]; t3 *= gains[2]; t4 *= gains[3]
        path = self.path
        half = self.pad_half_size_m
        pad_x, pad_y, pad_z = path.x, path.y, path.z
        pad_top = pad_z + half
        # ground effect under each prop (pad top or floor), only near a surface and upright; props
        # at (±o, ±o) in the body frame (MOTOR_LAYOUT): M1 (+, -), M2 (-, -), M3 (-, +), M4 (+, +)
        if r22 > 0.0 and (pz < GROUND_EFFECT_MAX_H_M or pz - pad_top < GROUND_EFFECT_MAX_H_M):
            # the rest of the rotation matrix (body -> world), scaled by the prop offset
            a00 = (1.0 - 2.0 * (qy * qy + qz * qz)) * o; a01 = 2.0 * (qx * qy - qz * qw) * o
            a10 = 2.0 * (qx * qy + qz * qw) * o; a11 = (1.0 - 2.0 * (qx * qx + qz * qz)) * o
            a20 = 2.0 * (qx * qz - qy * qw) * o; a21 = 2.0 * (qy * qz + qx * qw) * o
            h = pz + a20 - a21  # M1
            if abs(px + a00 - a01 - pad_x) <= half and abs(py + a10 - a11 - pad_y) <= half:
                h -= pad_top
            if h < GROUND_EFFECT_MAX_H_M:
                if h < ge_clip:
                    h = ge_clip
                t1 *= 1.0 + ge_k / (h * h)
            h = pz - a20 - a21  # M2
            if abs(px - a00 - a01 - pad_x) <= half and abs(py - a10 - a11 - pad_y) <= half:
                h -= pad_top
            if h < GROUND_EFFECT_MAX_H_M:
                if h < ge_clip:
                    h = ge_clip
                t2 *= 1.0 + ge_k / (h * h)
            h = pz - a20 + a21  # M3
            if abs(px - a00 + a01 - pad_x) <= half and abs(py - a10 + a11 - pad_y) <= half:
                h -= pad_top
            if h < GROUND_EFFECT_MAX_H_M:
                if h < ge_clip:
                    h = ge_clip
                t3 *= 1.0 + ge_k / (h * h)
            h = pz + a20 + a21  # M4
            if abs(px + a00 + a01 - pad_x) <= half and abs(py + a10 + a11 - pad_y) <= half:
                h -= pad_top
            if h < GROUND_EFFECT_MAX_H_M:
                if h < ge_clip:
                    h = ge_clip
                t4 *= 1.0 + ge_k / (h * h)
        thrust = t1 + t2 + t3 + t4
        tau_x = o * (-t1 - t2 + t3 + t4)
        tau_y = o * (-t1 + t2 + t3 - t4)
        tau_z = km * (-s1 + s2 - s3 + s4)  # MOTOR_YAW_SIGN: M1, M3 CCW (-z); M2, M4 CW (+z)
        # thrust along the body z axis, rotor drag proportional to the summed rotor speed (rad/s):
        # F_body = (cxy v_bx, cxy v_by, thrust + cz v_bz) with v_b = R^T v, cxy = -cd_xy omega,
        # cz = -cd_z omega; in the world R F_body = cxy v + (thrust + (cz - cxy) v_bz) z_body
        vx, vy, vz = self.raw_vel
        omega_sum = (w1 + w2 + w3 + w4) * _RPM_TO_RADPS
        cxy = -cdxy * omega_sum
        along = thrust + (cdxy - cdz) * omega_sum * (r02 * vx + r12 * vy + r22 * vz)
        wfx, wfy, wfz = self.wind_force_n
        fx = cxy * vx + along * r02 + wfx
        fy = cxy * vy + along * r12 + wfy
        fz = cxy * vz + along * r22 + wfz
        imp = self.impeller
        if imp.enabled:
            jet = imp.force(px - pad_x, py - pad_y, pz - pad_top)
            if jet is not None:
                fx += jet[0]; fy += jet[1]; fz += jet[2]
        c = self._client
        d = self.drone_id
        _apply_force(d, -1, (fx, fy, fz), pos, _WORLD_FRAME, c)  # client positional: cheaper
        _apply_torque(d, -1, (tau_x, tau_y, tau_z), _LINK_FRAME, c)
        dt = self.dt
        path.advance(dt)
        if self._pad_moves:
            # the pad moving at the path's mean velocity over this step (gravity is added to the
            # velocity before the contact solve: pre-compensated), so pybullet's integration puts it
            # where the path is next; its pose is put back on the path once per control step
            pad = self.pad_id
            if control_step:
                _reset_pose(pad, (pad_x, pad_y, pad_z), _NO_ROTATION, c)
            _reset_velocity(pad, ((path.x - pad_x) / dt, (path.y - pad_y) / dt, (path.z - pad_z) / dt + self._g_dt),
                            _ZERO3, c)
        _step_simulation(c)
        self.t = n * dt
        self.raw_pos, self.raw_orn = _get_pose(d, c)
        self.raw_vel, self.raw_avel = _get_velocity(d, c)

    # ---------------------------------------------------------------- truth
    def drone_state(self) -> RigidState:
        """The drone's true state after the last step."""
        return RigidState(Vec3(*self.raw_pos), Quat(*self.raw_orn), Vec3(*self.raw_vel), Vec3(*self.raw_avel))

    def drone_raw(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float],
                                 tuple[float, float, float], tuple[float, float, float]]:
        """The same as plain tuples (position, orientation, velocity, angular velocity): the hot path."""
        return self.raw_pos, self.raw_orn, self.raw_vel, self.raw_avel

    def pad_state(self) -> RigidState:
        """The pad's top-face centre (m) and velocity (m/s); the cube never rotates."""
        p = self.path
        return RigidState(Vec3(p.x, p.y, p.z + self.pad_half_size_m), IDENTITY_QUAT,
                          Vec3(p.vx, p.vy, p.vz), Vec3(0.0, 0.0, 0.0))

    def pad_raw(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """`pad_state` as plain tuples (top-face centre position, velocity): the hot path."""
        p = self.path
        return (p.x, p.y, p.z + self.pad_half_size_m), (p.vx, p.vy, p.vz)

    @property
    def hover_thrust_fraction(self) -> float:
        """This drone's weight over its full thrust now (nominal CF2: 0.45): how little it has to
        spare for braking.  The body's mass as pybullet has it (`scale_airframe` scales it there, not
        in the model), the rotors' thrust with their per-motor factors (asymmetry, battery sag)."""
        mass_kg = pb.getDynamicsInfo(self.drone_id, -1, physicsClientId=self._client)[0]
        factors = self._motor_thrust_factors
        gain = 1.0 if factors is None else sum(factors) / 4.0
        return mass_kg * GRAVITY_MPS2 / (self.model.max_thrust_n * gain)

    def drone_on_pad(self) -> bool:
        """True when the drone touches the pad (any contact point after the last step)."""
        return bool(pb.getContactPoints(self.drone_id, self.pad_id, physicsClientId=self._client))

    def drone_on_floor(self) -> bool:
        """True when the drone touches the floor."""
        return bool(pb.getContactPoints(self.drone_id, self.floor_id, physicsClientId=self._client))

    def scale_airframe(self, *, mass_factor: float = 1.0, kf_factor: float = 1.0) -> None:
        """Make this drone heavier/lighter and its rotors stronger/weaker than its model file
        (domain randomisation, centred on the chosen drone): the pybullet body's mass and the
        force a motor command produces (`CrazyflieModel.scaled`).  The firmware emulation is not
        told, as a real drone's controller is not."""
        for name, f in (("mass_factor", mass_factor), ("kf_factor", kf_factor)):
            if not (math.isfinite(f) and 0.5 <= f <= 2.0):
                raise ValueError(f"{name} must be between 0.5 and 2, got {f!r}")
        model = self.model
        pb.changeDynamics(self.drone_id, -1, mass=model.mass_kg * mass_factor, physicsClientId=self._client)
        if model.thrust_map == "pwm_rpm_quadratic":
            self.model = replace(model, kf=model.kf * kf_factor, kf_linear=model.kf_linear * kf_factor)
        else:
            self.model = model.scaled(thrust_factor=kf_factor)

    def vary_dynamics(self, *, motor_tau_up_s: float | None = None, motor_tau_down_s: float | None = None,
                      rotor_drag_factor: float = 1.0) -> None:
        """Give this drone other motor time constants (s) and rotor drag (x the model's) than its
        model file: domain randomisation over the spread of real airframes (slow motors, big
        propellers).  The firmware emulation is not told, as a real drone's controller is not."""
        m = self.model
        up = m.motor_tau_up_s if motor_tau_up_s is None else motor_tau_up_s
        down = m.motor_tau_down_s if motor_tau_down_s is None else motor_tau_down_s
        for name, v, lo, hi in (("motor_tau_up_s", up, 0.005, 1.0), ("motor_tau_down_s", down, 0.005, 1.0),
                                ("rotor_drag_factor", rotor_drag_factor, 0.0, 10.0)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be between {lo:g} and {hi:g}, got {v!r}")
        self.model = replace(m, motor_tau_up_s=up, motor_tau_down_s=down,
                             drag_coeff_xy=m.drag_coeff_xy * rotor_drag_factor,
                             drag_coeff_z=m.drag_coeff_z * rotor_drag_factor)

    def set_motor_thrust_factors(self, factors: tuple[float, float, float, float] | None) -> None:
        """Multiply each rotor's thrust (M1..M4) by a factor from the next step on (None: all 1):
        per-motor asymmetry (worn or mismatched propellers and motors) and battery sag of a drone
        without battery compensation.  May be called between any two steps."""
        if factors is not None:
            f = tuple(float(v) for v in factors)
            if len(f) != 4 or not all(math.isfinite(v) and 0.3 <= v <= 1.5 for v in f):
                raise ValueError(f"motor thrust factors must be four numbers in [0.3, 1.5], got {factors!r}")
            factors = f  # type: ignore[assignment]
        self._motor_thrust_factors = factors  # type: ignore[assignment]

    @property
    def motor_rpm(self) -> tuple[float, float, float, float]:
        """Current rotor speeds M1..M4 (rpm), after the motor lag."""
        return tuple(self.rpm)  # type: ignore[return-value]

    @property
    def physics_client(self) -> int:
        """The pybullet client id this world steps (-1 once closed): for tools that time bare pybullet."""
        return self._client

    def close(self) -> None:
        """Release the physics client (idempotent).  A headless client is emptied and kept for the
        next World in this process: connecting costs ~25 ms, as much as a few seconds of simulation."""
        if self._client >= 0:
            c, self._client = self._client, -1
            try:
                if not self.gui and len(_POOL) < _POOL_MAX:
                    pb.resetSimulation(physicsClientId=c)
                    _POOL.append(c)
                else:
                    pb.disconnect(physicsClientId=c)
            except pb.error:
                pass

    def __del__(self) -> None:  # a World dropped without close() must not leak its client
        try:
            self.close()
        except Exception:
            pass
