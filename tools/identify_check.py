"""How well `lander-hil identify` recovers known drones: prints the true and fitted values.

For each case a drone differing from its base model (thrust or mass, motor time constant,
horizontal drag) flies the identification manoeuvre (`lander_hil.identification.excite`) in
lockstep simulation; the log is fitted against the base and the errors are printed.

    python tools/identify_check.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import yaml

from lander_hil.config.drone import varied_drone_doc
from lander_hil.identification.excite import fly_identification_log
from lander_hil.identification.fit import fit_drone
from lander_hil.identification.flight_data import flight_data_from_log
from lander_hil.sim.crazyflie_model import load_model

#: (base, thrust factor, mass factor, tau s, drag factor, fit)
CASES = (("cf2", 0.92, 1.0, 0.11, 1.6, "thrust"), ("cf2", 1.0, 1.12, 0.08, 1.0, "mass"),
         ("cf21_mocap", 1.06, 1.0, 0.09, 0.6, "thrust"), ("cf21_mocap", 1.0, 0.9, 0.15, 1.3, "mass"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3)
    args = p.parse_args()
    print(f"{'base':<11} {'fit':<6} {'seed':>4} | {'thrust/mass err':>15} | {'tau true':>8} {'tau fit':>8} {'err':>6} | "
          f"{'drag err':>8} | R² z / xy | s")
    with tempfile.TemporaryDirectory() as tmp:
        for base, thrust, mass, tau, drag, solve in CASES:
            doc = varied_drone_doc(base, thrust=thrust, mass=mass, tau_s=tau, drag=drag)
            truth_path = Path(tmp) / "truth.yaml"
            truth_path.write_text(yaml.safe_dump(doc), encoding="utf-8")
            truth = load_model(truth_path)
            for seed in range(args.seeds):
                t0 = time.perf_counter()
                log = fly_identification_log(Path(tmp) / f"log-{base}-{solve}-{seed}", drone=str(truth_path), seed=seed)
                data, _ = flight_data_from_log(log)
                fit = fit_drone(data, load_model(base), solve_for=solve)  # type: ignore[arg-type]
                if solve == "thrust":
                    err_tm = fit.thrust_scale / thrust - 1
                else:
                    err_tm = fit.mass_kg / truth.mass_kg - 1
                drag_true = truth.drag_coeff_xy
                print(f"{base:<11} {solve:<6} {seed:>4} | {err_tm * 100:+14.2f}% | {tau * 1000:7.0f}ms {fit.motor_tau_s * 1000:7.1f}ms "
                      f"{(fit.motor_tau_s / tau - 1) * 100:+5.1f}% | {(fit.drag_xy / drag_true - 1) * 100:+7.1f}% | "
                      f"{fit.vertical_r2:.3f} / {fit.horizontal_r2:.3f} | {time.perf_counter() - t0:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
