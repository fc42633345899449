"""Record golden vectors from the Crazyflie firmware's own C controller (the `cffirmware` bindings).

    /work/venvs/cff/bin/python tools/firmware_vectors.py [--out tests/data/firmware/controller_pid.npz]

Needs the bindings (`bash tools/build_cffirmware.sh`); CI does not: it replays the file this writes
(tests/test_firmware_vectors.py).  Each scenario runs in a fresh process (the C controller keeps
file-static state) and closes the loop through a small rigid-body plant written here (CF2.1
force-linear motors, first-order motor lag, a floor): the plant only makes the inputs realistic;
the vectors are what the C code did with those inputs.  Per 1 kHz tick it records

* inputs: tick, the setpoint (7 modes, position, velocity, velocity_body, attitude, attitude rate,
  thrust), the state (position, velocity, attitude: roll, pitch with the legacy sign, yaw), the gyro;
* outputs: the desired attitude and rates, the actuator thrust (read from controller_pid.c's
  file-static variables through the shared object's symbol table), control_t's thrust/roll/pitch/
  yaw, and the four motor commands of powerDistribution + powerDistributionCap;

plus the high-level planner's takeoff and go-to (planner.c) and the sensor low-pass filters
(filter.c lpf2p at 1 kHz: gyro 80 Hz, accelerometer 30 Hz) on a scripted signal.  All values are float32 as the C code holds them.  The file records the firmware
commit and this command line.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import multiprocessing as mp
import subprocess
import sys
from pathlib import Path

import numpy as np

FIRMWARE_COMMIT = "2a18fc299d7b48cf094d26c38a79f33dec64b5d7"
TICK_HZ = 1000
#: plant (generator only): a CF2.1-like airframe
MASS_KG = 0.032
INERTIA = np.array([1.66e-5, 1.66e-5, 2.93e-5])  # kg m²
ARM_M = 0.046 / math.sqrt(2.0)
THRUST_MAX_N = 0.12
TORQUE_PER_N = 0.006
MOTOR_TAU_S = 0.03
G = 9.81

SETPOINT_FIELDS = ("modes", "position", "velocity", "velocity_body", "attitude", "attitude_rate", "thrust")


def _f32(x: float) -> float:
    return float(np.float32(x))


class Plant:
    """Rigid body driven by the four motor commands (generator only; not the project's world)."""

    def __init__(self, position=(0.0, 0.0, 0.0), yaw_deg: float = 0.0, seed: int = 0) -> None:
        self.p = np.array(position, float)
        self.v = np.zeros(3)
        h = math.radians(yaw_deg) / 2.0
        self.q = np.array([math.cos(h), 0.0, 0.0, math.sin(h)])  # w, x, y, z
        self.w = np.zeros(3)  # body rates rad/s
        self.f = np.zeros(4)
        self.rng = np.random.default_rng(seed)

    def rotation(self) -> np.ndarray:
        w, x, y, z = self.q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    def euler_deg(self) -> tuple[float, float, float]:
        r = self.rotation()
        roll = math.atan2(r[2, 1], r[2, 2])
        pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
        yaw = math.atan2(r[1, 0], r[0, 0])
        return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)

    def step(self, motors, dt: float) -> None:
        target = np.array(motors, float) / 65535.0 * THRUST_MAX_N
        self.f += (target - self.f) * (dt / MOTOR_TAU_S)
        f1, f2, f3, f4 = self.f
        torque = np.array([ARM_M * (f3 + f4 - f1 - f2), ARM_M * (f2 + f3 - f1 - f4),
                           TORQUE_PER_N * (f2 + f4 - f1 - f3)])
        wdot = (torque - np.cross(self.w, INERTIA * self.w)) / INERTIA
        self.w += wdot * dt
        rot = self.rotation()
        acc = rot @ np.array([0.0, 0.0, self.f.sum() / MASS_KG]) - np.array([0.0, 0.0, G])
        self.v += acc * dt
        self.p += self.v * dt
        wx, wy, wz = self.w
        omega = np.array([[0, -wx, -wy, -wz], [wx, 0, wz, -wy], [wy, -wz, 0, wx], [wz, wy, -wx, 0]])
        self.q += 0.5 * (omega @ self.q) * dt
        self.q /= np.linalg.norm(self.q)
        if self.p[2] <= 0.0:  # the floor: resting, level, yaw kept
            self.p[2] = 0.0
            self.v[:] = 0.0
            self.w[:2] = 0.0
            yaw = math.radians(self.euler_deg()[2])
            self.q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])

    def sense(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(position, velocity, attitude with legacy pitch, gyro deg/s) with a little sensor noise."""
        roll, pitch, yaw = self.euler_deg()
        n = self.rng.normal
        gyro = np.degrees(self.w) + n(0.0, 0.05, 3)
        return (tuple(self.p + n(0.0, 1e-4, 3)), tuple(self.v + n(0.0, 2e-3, 3)),
                (roll + n(0.0, 0.01), -(pitch + n(0.0, 0.01)), yaw), tuple(gyro))


# ----------------------------------------------------------------------------- setpoints
D, A, V = 0, 1, 2  # modeDisable, modeAbs, modeVelocity


def sp_null():
    return dict(modes=(D,) * 7)


def sp_position(x, y, z, yaw_deg):
    return dict(modes=(A, A, A, D, D, A, D), position=(x, y, z), attitude=(0.0, 0.0, yaw_deg))


def sp_velocity_world(vx, vy, vz, yawrate_dps):
    return dict(modes=(V, V, V, D, D, V, D), velocity=(vx, vy, vz), attitude_rate=(0.0, 0.0, yawrate_dps))


def sp_hover(vx, vy, yawrate_dps, z):
    return dict(modes=(V, V, A, D, D, V, D), velocity=(vx, vy, 0.0), velocity_body=True, position=(0.0, 0.0, z),
                attitude_rate=(0.0, 0.0, yawrate_dps))


def sp_rpyt(roll, pitch_legacy, yawrate_dps, thrust):
    return dict(modes=(D, D, D, A, A, V, D), attitude=(roll, pitch_legacy, 0.0),
                attitude_rate=(0.0, 0.0, yawrate_dps), thrust=float(thrust))


def sp_level_out(last):
    """supervisorOverrideSetpoint in WarningLevelOut: x/y off, roll/pitch 0, yaw rate 0, z kept."""
    s = dict(last)
    m = list(s["modes"])
    m[0] = m[1] = D
    m[3] = m[4] = A
    m[5] = V
    s["modes"] = tuple(m)
    s["attitude"] = (0.0, 0.0, s.get("attitude", (0, 0, 0))[2])
    s["attitude_rate"] = (0.0, 0.0, 0.0)
    return s


def _schedule(*phases):
    """[(t_start_s, setpoint)] → a function of time."""
    def at(t: float):
        current = phases[0][1]
        for t0, sp in phases:
            if t >= t0:
                current = sp
        return current
    return at


def _hl_schedule(cff):
    """The firmware's own planner (planner.c) at 100 Hz: takeoff to 0.6 m, a go-to with a yaw turn
    across ±180°, land; setpoints as crtp_commander_high_level.c builds them."""
    planner = cff.planner()
    cff.plan_init(planner)
    cff.plan_takeoff(planner, cff.mkvec(0, 0, 0), math.radians(170.0), 0.6, math.radians(170.0), 1.5, 0.2)
    state = {"phase": 0, "last": sp_null()}

    def at(t: float):
        if state["phase"] == 0 and t >= 2.0:
            cff.plan_go_to(planner, False, False, cff.mkvec(0.4, -0.3, 0.8), math.radians(-160.0), 1.5, t)
            state["phase"] = 1
        elif state["phase"] == 1 and t >= 3.8:
            ev = cff.plan_current_goal(planner, t)
            cff.plan_land(planner, ev.pos, ev.yaw, 0.0, ev.yaw, 1.2, t)
            state["phase"] = 2
        if t < 0.2:
            return sp_null()
        ev = cff.plan_current_goal(planner, t)
        if not cff.is_traj_eval_valid(ev):
            return state["last"]
        s = dict(modes=(A, A, A, D, D, A, D), position=(ev.pos.x, ev.pos.y, ev.pos.z),
                 velocity=(ev.vel.x, ev.vel.y, ev.vel.z), attitude=(0.0, 0.0, math.degrees(ev.yaw)),
                 attitude_rate=tuple(math.degrees(w) for w in (ev.omega.x, ev.omega.y, ev.omega.z)))
        state["last"] = s
        return s
    return at


def scenario(name: str, cff):
    """(duration s, setpoint schedule at 100 Hz, plant start) for each scenario."""
    hover = sp_position(0.0, 0.0, 0.5, 0.0)
    if name == "takeoff_position":
        return 3.0, _schedule((0.0, sp_null()), (0.3, hover)), {}
    air = {"position": (0.0, 0.0, 0.5)}
    if name == "position_steps":
        return 4.0, _schedule((0.0, hover), (0.5, sp_position(0.5, 0.0, 0.5, 0.0)),
                              (1.5, sp_position(0.5, -0.4, 0.8, 0.0)), (2.5, sp_position(0.5, -0.4, 0.8, 10.0)),
                              (3.2, sp_position(0.0, 0.0, 0.4, -30.0))), air
    if name == "yaw_across_180":
        return 3.5, _schedule((0.0, sp_position(0.0, 0.0, 0.5, 170.0)), (0.8, sp_position(0.2, 0.1, 0.5, -170.0)),
                              (2.0, sp_position(0.2, 0.1, 0.5, 178.0)), (2.8, sp_position(0.0, 0.0, 0.5, -179.0))), \
            {"position": (0.0, 0.0, 0.5), "yaw_deg": 175.0}
    if name == "velocity_world":
        return 3.5, _schedule((0.0, hover), (0.5, sp_velocity_world(0.5, 0.0, 0.0, 0.0)),
                              (1.3, sp_velocity_world(-0.3, 0.4, 0.3, 90.0)),
                              (2.3, sp_velocity_world(0.0, 0.0, -0.2, -200.0)), (3.0, hover)), air
    if name == "hover_type10":
        return 3.5, _schedule((0.0, hover), (0.4, sp_hover(0.4, 0.0, 0.0, 0.6)), (1.2, sp_hover(0.2, -0.3, 120.0, 0.7)),
                              (2.2, sp_hover(0.0, 0.0, -150.0, 0.5))), \
            {"position": (0.0, 0.0, 0.5), "yaw_deg": 150.0}
    if name == "attitude_rpyt":
        return 3.0, _schedule((0.0, hover), (0.4, sp_rpyt(0.0, 0.0, 0.0, 40000)), (0.8, sp_rpyt(10.0, 0.0, 0.0, 40000)),
                              (1.2, sp_rpyt(-5.0, 8.0, 30.0, 42000)), (1.8, sp_rpyt(0.0, -10.0, -60.0, 38000)),
                              (2.4, sp_level_out(sp_rpyt(0.0, -10.0, -60.0, 38000)))), air
    if name == "mode_changes":
        return 4.0, _schedule((0.0, hover), (0.5, sp_velocity_world(0.3, 0.0, 0.2, 0.0)),
                              (1.0, sp_hover(0.0, 0.2, 45.0, 0.6)), (1.5, sp_position(0.2, 0.2, 0.6, 20.0)),
                              (2.0, sp_level_out(sp_position(0.2, 0.2, 0.6, 20.0))), (2.5, sp_position(0.0, 0.0, 0.5, 0.0)),
                              (3.0, sp_null()), (3.3, sp_position(0.0, 0.0, 0.5, 0.0))), air
    if name == "saturated":
        return 3.0, _schedule((0.0, hover), (0.3, sp_position(0.0, 0.0, 3.0, 0.0)), (0.8, sp_rpyt(25.0, 0.0, 0.0, 64000)),
                              (1.3, sp_rpyt(-20.0, 20.0, 200.0, 65000)), (1.8, sp_position(1.5, -1.5, 1.0, 90.0)),
                              (2.4, sp_velocity_world(0.0, 0.0, -3.0, 0.0))), air
    if name == "hl_commander":
        return 5.5, _hl_schedule(cff), {"yaw_deg": 170.0}
    raise KeyError(name)


SCENARIOS = ("takeoff_position", "position_steps", "yaw_across_180", "velocity_world", "hover_type10",
             "attitude_rpyt", "mode_changes", "saturated", "hl_commander")


class Statics:
    """controller_pid.c's file-static values, read through the shared object's symbol table."""

    def __init__(self, cff) -> None:
        so = cff._cffirmware.__file__
        lib = ctypes.CDLL(so)
        syms = {}
        out = subprocess.run(["nm", so], check=True, capture_output=True, text=True).stdout
        for line in out.splitlines():
            parts = line.split()
            if len(parts) == 3:
                syms.setdefault(parts[2], int(parts[0], 16))
        base = ctypes.cast(lib.pidRoll, ctypes.c_void_p).value - syms["pidRoll"]
        # attitude_t is {uint32 timestamp; float roll, pitch, yaw}
        self.attitude_desired = (ctypes.c_float * 3).from_address(base + syms["attitudeDesired"] + 4)
        self.rate_desired = (ctypes.c_float * 3).from_address(base + syms["rateDesired"] + 4)
        self.actuator_thrust = ctypes.c_float.from_address(base + syms["actuatorThrust"])


def run_scenario(name: str) -> dict[str, np.ndarray]:
    import cffirmware as cff

    duration, schedule, start = scenario(name, cff)
    plant = Plant(start.get("position", (0.0, 0.0, 0.0)), start.get("yaw_deg", 0.0), seed=SCENARIOS.index(name))
    cff.controllerPidInit()
    statics = Statics(cff)
    control, setpoint, sensors, state = cff.control_t(), cff.setpoint_t(), cff.sensorData_t(), cff.state_t()
    uncapped, capped = cff.motors_thrust_uncapped_t(), cff.motors_thrust_pwm_t()
    rec: dict[str, list] = {k: [] for k in ("tick", "sp_modes", "sp_position", "sp_velocity", "sp_velocity_body",
                                            "sp_attitude", "sp_attitude_rate", "sp_thrust", "st_position",
                                            "st_velocity", "st_attitude", "gyro", "attitude_desired",
                                            "rate_desired", "actuator_thrust", "control_thrust", "control_rpy",
                                            "motors")}
    motors = (0, 0, 0, 0)
    sp = sp_null()
    n_ticks = int(duration * TICK_HZ)
    for i in range(n_ticks):
        tick = i + 1  # the firmware starts its stabilizerStep at 1
        t = i / TICK_HZ
        if tick % 10 == 0 or i == 0:  # setpoints change at the commander's 100 Hz
            sp = schedule(t)
        modes = sp["modes"]
        for field, m in zip(("x", "y", "z", "roll", "pitch", "yaw", "quat"), modes):
            setattr(setpoint.mode, field, m)
        pos, vel = sp.get("position", (0.0, 0.0, 0.0)), sp.get("velocity", (0.0, 0.0, 0.0))
        att, rate = sp.get("attitude", (0.0, 0.0, 0.0)), sp.get("attitude_rate", (0.0, 0.0, 0.0))
        pos, vel, att, rate = (tuple(_f32(v) for v in a) for a in (pos, vel, att, rate))
        thrust = _f32(sp.get("thrust", 0.0))
        setpoint.position.x, setpoint.position.y, setpoint.position.z = pos
        setpoint.velocity.x, setpoint.velocity.y, setpoint.velocity.z = vel
        setpoint.velocity_body = bool(sp.get("velocity_body", False))
        setpoint.attitude.roll, setpoint.attitude.pitch, setpoint.attitude.yaw = att
        setpoint.attitudeRate.roll, setpoint.attitudeRate.pitch, setpoint.attitudeRate.yaw = rate
        setpoint.thrust = thrust
        spos, svel, satt, gyro = (tuple(_f32(v) for v in a) for a in plant.sense())
        state.position.x, state.position.y, state.position.z = spos
        state.velocity.x, state.velocity.y, state.velocity.z = svel
        state.attitude.roll, state.attitude.pitch, state.attitude.yaw = satt
        sensors.gyro.x, sensors.gyro.y, sensors.gyro.z = gyro
        cff.controllerPid(control, setpoint, sensors, state, tick)
        cff.powerDistribution(control, uncapped)
        cff.powerDistributionCap(uncapped, capped)
        motors = (capped.motors.m1, capped.motors.m2, capped.motors.m3, capped.motors.m4)
        for key, value in (("tick", tick), ("sp_modes", modes), ("sp_position", pos), ("sp_velocity", vel),
                           ("sp_velocity_body", setpoint.velocity_body), ("sp_attitude", att),
                           ("sp_attitude_rate", rate), ("sp_thrust", thrust), ("st_position", spos),
                           ("st_velocity", svel), ("st_attitude", satt), ("gyro", gyro),
                           ("attitude_desired", tuple(statics.attitude_desired)),
                           ("rate_desired", tuple(statics.rate_desired)),
                           ("actuator_thrust", statics.actuator_thrust.value), ("control_thrust", control.thrust),
                           ("control_rpy", (control.roll, control.pitch, control.yaw)), ("motors", motors)):
            rec[key].append(value)
        plant.step(motors, 1.0 / TICK_HZ)
    ints = {"tick": np.int32, "sp_modes": np.int8, "sp_velocity_body": np.bool_, "control_rpy": np.int16,
            "motors": np.int32}
    return {k: np.asarray(v, dtype=ints.get(k, np.float32)) for k, v in rec.items()}


def run_filters() -> dict[str, np.ndarray]:
    """filter.c's lpf2p at the IMU's rates (1 kHz): gyro 80 Hz, accelerometer 30 Hz, on a chirp with
    steps (the sensor driver's low-pass before the estimator and the controller)."""
    import cffirmware as cff

    lib = ctypes.CDLL(cff._cffirmware.__file__)
    lib.lpf2pInit.argtypes = [ctypes.c_void_p, ctypes.c_float, ctypes.c_float]
    lib.lpf2pApply.argtypes = [ctypes.c_void_p, ctypes.c_float]
    lib.lpf2pApply.restype = ctypes.c_float
    t = np.arange(2000) / TICK_HZ
    signal = (50.0 * np.sin(2 * np.pi * (2.0 + 60.0 * t) * t) + 100.0 * (t > 0.5) - 80.0 * (t > 1.2)
              + np.random.default_rng(7).normal(0.0, 5.0, t.size)).astype(np.float32)
    out = {"filter_input": signal}
    for key, cutoff in (("gyro_80hz", 80.0), ("acc_30hz", 30.0)):
        data = (ctypes.c_float * 7)()  # lpf2pData: a1 a2 b0 b1 b2 delay1 delay2
        lib.lpf2pInit(ctypes.addressof(data), TICK_HZ, cutoff)
        out[f"filter_{key}"] = np.array([lib.lpf2pApply(ctypes.addressof(data), float(x)) for x in signal],
                                        dtype=np.float32)
    return out


def run_planner() -> dict[str, np.ndarray]:
    """planner.c at 100 Hz: a takeoff from rest to 1.0 m in 2 s, then a go-to (absolute) to
    (1.0, -0.5, 1.2) m, yaw 0.5 rad, in 1.5 s starting at 3 s: position and yaw per 10 ms."""
    import cffirmware as cff

    planner = cff.planner()
    cff.plan_init(planner)
    cff.plan_takeoff(planner, cff.mkvec(0.0, 0.0, 0.0), 0.0, 1.0, 0.0, 2.0, 0.0)
    t = np.arange(0, 500) / 100.0
    out = []
    for ti in t:
        if abs(ti - 3.0) < 1e-9:
            cff.plan_go_to(planner, False, False, cff.mkvec(1.0, -0.5, 1.2), 0.5, 1.5, 3.0)
        ev = cff.plan_current_goal(planner, float(ti))
        out.append((ev.pos.x, ev.pos.y, ev.pos.z, ev.yaw))
    return {"planner_t": t.astype(np.float32), "planner_pos_yaw": np.array(out, dtype=np.float32)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="tests/data/firmware/controller_pid.npz")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    args = ap.parse_args()
    try:
        import cffirmware  # noqa: F401
    except ImportError:
        print("error: cffirmware is not importable; build it with `bash tools/build_cffirmware.sh` and run "
              "this with that venv's python (or PYTHONPATH=<firmware>/build)", file=sys.stderr)
        return 2
    names = args.scenarios.split(",")
    arrays: dict[str, np.ndarray] = {}
    ctx = mp.get_context("spawn")  # a fresh process (fresh C statics) per scenario
    with ctx.Pool(2, maxtasksperchild=1) as pool:
        for name, rec in zip(names, pool.map(run_scenario, names, chunksize=1)):
            for k, v in rec.items():
                arrays[f"{name}/{k}"] = v
            print(f"{name}: {len(rec['tick'])} ticks, max motor {int(rec['motors'].max())}")
        arrays.update(pool.apply(run_filters))
        arrays.update(pool.apply(run_planner))
    meta = {"firmware": "bitcraze/crazyflie-firmware", "firmware_commit": FIRMWARE_COMMIT,
            "config": "make cf2_defconfig (CF2.1+, thrust battery-compensated build, no PID_FILTER_ALL)",
            "generator": "tools/firmware_vectors.py", "command": " ".join(["python", *sys.argv]),
            "scenarios": names, "tick_hz": TICK_HZ,
            "setpoint_modes_order": ["x", "y", "z", "roll", "pitch", "yaw", "quat"],
            "attitude_convention": "deg; pitch with the firmware's legacy sign (+ nose up)"}
    arrays["meta"] = np.array(json.dumps(meta))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB), firmware {FIRMWARE_COMMIT[:12]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
