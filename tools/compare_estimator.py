"""Compare the emulator's estimator with the firmware's own Kalman core on the same inputs.

    PYTHONPATH=/work/fw/crazyflie-firmware/build .venv/bin/python tools/compare_estimator.py

Needs the firmware's bindings (`bash tools/build_cffirmware.sh`).  One scripted flight, fed to both:
the firmware's kalman_core.c driven as estimator_kalman.c drives it (IMU accumulated every 1 ms,
predicted at 100 Hz, process noise every 1 ms, extpose updates, finalize, externalize; the
out-of-bounds reset of kalman_supervisor.c re-initialises the core) and
`lander_hil.sim.onboard.estimator.PositionEstimator` (predicted at 100 Hz with the same mean
acceleration, corrected with the same positions at locSrv.extPosStdDev²).  Phases:

  track    0-4 s  a smooth 3-D path, extpose at 100 Hz (1 mm noise)
  dead     4-6 s  extpose stopped: dead reckoning on an accelerometer bias of 0.05 m/s² in x
  jump     6-8 s  extpose back, 0.2 m off in x (a mocap origin shift): how fast the estimate follows
  reset    8-9 s  no extpose and a 3 g push: the velocity leaves ±10 m/s, both reset to the origin
  regain   9-11 s extpose again from σ 100 m

Prints per phase the RMS and max difference of position and velocity between the two, their
x-position standard deviations, and the time each takes to be within 1 cm of the extpose again.
"""

from __future__ import annotations

import ctypes
import math
import sys

import numpy as np

from lander_hil.sim.onboard.estimator import KALMAN_MAX_POS_M, KALMAN_MAX_VEL_MPS, PositionEstimator

G = 9.81
EXT_POS_STD_M = 0.01   # locSrv.extPosStdDev default
EXT_QUAT_STD = 4.5e-3  # locSrv.extQuatStdDev default
PHASES = (("track", 0.0, 4.0), ("dead", 4.0, 6.0), ("jump", 6.0, 8.0), ("reset", 8.0, 9.0), ("regain", 9.0, 11.0))
END_S = 11.0


def attitude_for(acc: np.ndarray) -> np.ndarray:
    """The rotation (body → world, yaw 0) of a quadrotor whose thrust gives world acceleration `acc`:
    its body z along acc + g (a quadrotor accelerates sideways only by tilting)."""
    f = acc + np.array([0.0, 0.0, G])
    zb = f / np.linalg.norm(f)
    yb = np.cross(zb, np.array([1.0, 0.0, 0.0]))
    yb /= np.linalg.norm(yb)
    xb = np.cross(yb, zb)
    return np.column_stack((xb, yb, zb))


def quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2.0, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2.0, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2.0, r[1, 0] - r[0, 1])
    return x, y, z, w


def truth(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and acceleration (m/s²) of the scripted path (yaw 0, tilted to accelerate)."""
    w = np.array([1.0, 0.7, 1.3])
    amp = np.array([0.3, 0.2, 0.1])
    p = np.array([0.0, 0.0, 0.5]) + amp * np.sin(w * t)
    a = -amp * w * w * np.sin(w * t)
    if 8.0 <= t < 8.5:
        a = a + np.array([3.0 * G, 0.0, 0.0])
    return p, a


def main() -> int:
    try:
        import cffirmware as cff
    except ImportError:
        print("error: cffirmware is not importable; build it with `bash tools/build_cffirmware.sh` and put "
              "its build folder on PYTHONPATH", file=sys.stderr)
        return 2
    rng = np.random.default_rng(3)
    params = cff.kalmanCoreParams_t()
    cff.kalmanCoreDefaultParams(params)
    core = cff.kalmanCoreData_t()
    acc_sub, gyro_sub = cff.Axis3fSubSampler_t(), cff.Axis3fSubSampler_t()
    cff.axis3fSubSamplerInit(acc_sub, G)
    cff.axis3fSubSamplerInit(gyro_sub, math.pi / 180.0)
    now_ms = 1000
    cff.kalmanCoreInit(core, params, now_ms)
    floats = (ctypes.c_float * (9 + 4 + 9 + 81)).from_address(int(core.this))
    emu = PositionEstimator()
    pose = cff.poseMeasurement_t()
    pose.stdDevPos, pose.stdDevQuat = EXT_POS_STD_M, EXT_QUAT_STD
    acc_bias = np.zeros(3)
    acc_sum, acc_n = np.zeros(3), 0
    rows = []
    resets = {"c": [], "emulator": []}
    for k in range(int(END_S * 1000)):
        t = k / 1000.0
        p_true, a_true = truth(t)
        acc_bias[0] = 0.05 if t >= 4.0 else 0.0
        rot = attitude_for(a_true)
        rot_next = attitude_for(truth(t + 0.001)[1])
        m = rot.T @ rot_next  # body rates from the attitude change over the next 1 ms
        gyro_dps = np.degrees(np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0 / 0.001)
        acc_meas = a_true + acc_bias + rng.normal(0.0, 0.05, 3)   # world frame, gravity removed
        body = rot.T @ (acc_meas + np.array([0.0, 0.0, G])) / G  # what the accelerometer reads (g)
        a = cff.Axis3f()
        a.x, a.y, a.z = (float(v) for v in body)
        cff.axis3fSubSamplerAccumulate(acc_sub, a)
        gy = cff.Axis3f()
        gy.x, gy.y, gy.z = (float(v) for v in gyro_dps + rng.normal(0.0, 0.1, 3))
        cff.axis3fSubSamplerAccumulate(gyro_sub, gy)
        acc_sum += acc_meas
        acc_n += 1
        if k % 10 == 0 and k > 0:  # 100 Hz prediction
            cff.axis3fSubSamplerFinalize(acc_sub)
            cff.axis3fSubSamplerFinalize(gyro_sub)
            cff.kalmanCorePredict(core, params, acc_sub.subSample, gyro_sub.subSample, now_ms, True)
            mean = acc_sum / acc_n
            if emu.predict(mean[0], mean[1], mean[2], 0.01):
                resets["emulator"].append(t)
            acc_sum[:], acc_n = 0.0, 0
        cff.kalmanCoreAddProcessNoise(core, params, now_ms)
        has_pose = (t < 4.0 or 6.0 <= t < 8.0 or t >= 9.0) and k % 10 == 5
        if has_pose:
            meas = p_true + rng.normal(0.0, 0.001, 3) + (np.array([0.2, 0.0, 0.0]) if 6.0 <= t < 8.0 else 0.0)
            pose.x, pose.y, pose.z = (float(v) for v in meas)
            pose.quat.x, pose.quat.y, pose.quat.z, pose.quat.w = quaternion(rot)
            cff.kalmanCoreUpdateWithPose(core, pose)
            emu.correct(float(meas[0]), float(meas[1]), float(meas[2]), EXT_POS_STD_M ** 2)
        cff.kalmanCoreFinalize(core)
        state = cff.state_t()
        cff.kalmanCoreExternalizeState(core, state, cff.Axis3f())
        pc = np.array([state.position.x, state.position.y, state.position.z])
        vc = np.array([state.velocity.x, state.velocity.y, state.velocity.z])
        if np.any(np.abs(pc) > KALMAN_MAX_POS_M) or np.any(np.abs(vc) > KALMAN_MAX_VEL_MPS):
            cff.kalmanCoreInit(core, params, now_ms)  # estimator_kalman.c on !isStateWithinBounds
            resets["c"].append(t)
            cff.kalmanCoreExternalizeState(core, state, cff.Axis3f())
            pc = np.array([state.position.x, state.position.y, state.position.z])
            vc = np.array([state.velocity.x, state.velocity.y, state.velocity.z])
        ref = p_true + (np.array([0.2, 0.0, 0.0]) if 6.0 <= t < 8.0 else 0.0)
        rows.append((t, pc, vc, np.array(emu.p), np.array(emu.v), math.sqrt(max(floats[22], 0.0)),
                     math.sqrt(emu.cov_xy[0]), ref))
        now_ms += 1
    print(f"firmware kalman_core (bitcraze/crazyflie-firmware bindings) vs lander_hil PositionEstimator, "
          f"{END_S:.0f} s, 1 kHz")
    print(f"out-of-bounds resets: firmware at {', '.join(f'{t:.3f}' for t in resets['c']) or '-'} s, "
          f"emulator at {', '.join(f'{t:.3f}' for t in resets['emulator']) or '-'} s")
    print(f"{'phase':8s} {'pos diff rms':>13s} {'max':>9s} {'vel diff rms':>13s} {'max':>9s} "
          f"{'std x fw':>10s} {'std x emu':>10s} {'fw err':>8s} {'emu err':>8s}")
    for name, t0, t1 in PHASES:
        sel = [r for r in rows if t0 <= r[0] < t1]
        dp = np.array([np.linalg.norm(r[1] - r[3]) for r in sel])
        dv = np.array([np.linalg.norm(r[2] - r[4]) for r in sel])
        last = sel[-1]
        print(f"{name:8s} {np.sqrt(np.mean(dp ** 2)):11.4f} m {dp.max():7.4f} m {np.sqrt(np.mean(dv ** 2)):9.4f} m/s "
              f"{dv.max():5.3f} m/s {last[5]:8.4f} m {last[6]:8.4f} m {np.linalg.norm(last[1] - last[7]):6.4f} m "
              f"{np.linalg.norm(last[3] - last[7]):6.4f} m")
    for name, t0 in (("jump", 6.0), ("regain", 9.0)):
        for who, i in (("firmware", 1), ("emulator", 3)):
            t_in = next((r[0] - t0 for r in rows if r[0] >= t0 and np.linalg.norm(r[i] - r[7]) < 0.01), math.nan)
            print(f"  {name}: {who} within 1 cm of the extpose after {t_in:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
