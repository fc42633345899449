"""CPU cost of one FirmwareEmulator physics-rate update (the simulated drone's onboard loop).

    taskset -c 0 python tools/bench_firmware.py [--controller emulator|cffirmware] [--physics-hz 500] [--reference]

Hovers on a position setpoint refreshed at 100 Hz, as eval's episodes do, and prints the best of 5
runs of 5000 updates in µs of CPU per update (each update runs the 1 kHz stabilizer ticks up to its
time: 2 at 500 Hz physics).  `cffirmware` needs the firmware's bindings (tools/build_cffirmware.sh).
`--reference` times the per-module reference path (`FirmwareEmulator(fused=False)`) instead of the
fused hot path the simulator runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lander_hil.sim.firmware import FirmwareEmulator  # noqa: E402
from lander_hil.sim.world import RigidState  # noqa: E402
from lander_hil.types import Vec3  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--controller", default="emulator", choices=("emulator", "cffirmware"))
    ap.add_argument("--physics-hz", type=float, default=500.0)
    ap.add_argument("--updates", type=int, default=5000)
    ap.add_argument("--reference", action="store_true", help="the per-module reference path (fused=False)")
    args = ap.parse_args()
    fw = FirmwareEmulator(seed=1, controller=args.controller, fused=not args.reference)
    pos, orn, zero = (0.0, 0.0, 0.5), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)
    fw.initialise_hovering(0.0, RigidState(Vec3(*pos), orn, Vec3(*zero), Vec3(*zero)))
    dt = 1.0 / args.physics_hz
    per_setpoint = max(1, round(args.physics_hz / 100.0))
    now, best = 0.0, float("inf")
    for _ in range(5):
        t0 = time.process_time()
        for i in range(args.updates):
            now += dt
            if i % per_setpoint == 0:
                fw.command_position(now, 0.1, 0.0, 0.5, 0.0)
            fw.update_raw(now, pos, orn, zero, zero)
        best = min(best, (time.process_time() - t0) / args.updates)
    path = "reference" if args.reference else "fused"
    print(f"FirmwareEmulator(controller={args.controller!r}, {path} path) at {args.physics_hz:g} Hz physics: "
          f"{best * 1e6:.1f} us CPU per update (best of 5 x {args.updates})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
