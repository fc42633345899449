"""`lander-hil identify`: known drones flown in lockstep simulation (the dry run's log format) are
recovered from their flight logs: thrust scale or mass within 5 %, motor time constant within
20 %, horizontal drag within 30 % (issue 12's bounds).  Each log is ~13 s of simulated flight
(about 2 s to make and 1 s to fit).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from lander_hil.cli import main
from lander_hil.config.drone import load_drone, varied_drone_doc
from lander_hil.identification.excite import fly_identification_log
from lander_hil.sim.crazyflie_model import load_model


def _truth(tmp_path: Path, base: str, *, thrust: float = 1.0, mass: float = 1.0, tau_s: float, drag: float) -> Path:
    """`base` with a stronger/weaker thrust, another mass, motor time constant and drag."""
    doc = varied_drone_doc(base, thrust=thrust, mass=mass, tau_s=tau_s, drag=drag)
    p = tmp_path / "truth.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


@pytest.mark.parametrize("base, thrust, tau_s, drag", [("cf2", 0.92, 0.11, 1.6), ("cf21_mocap", 1.06, 0.09, 0.6)])
def test_identify_recovers_thrust_scale_motor_time_constant_and_drag(tmp_path, capsys, base, thrust, tau_s, drag):
    truth = load_model(_truth(tmp_path, base, thrust=thrust, tau_s=tau_s, drag=drag))
    log = fly_identification_log(tmp_path / "log", drone=str(tmp_path / "truth.yaml"), seed=5)
    out = tmp_path / "mine.yaml"
    assert main(["identify", str(log), "--out", str(out), "--base", base, "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "R²" in printed and "residual RMS" in printed and "thrust scale" in printed
    fitted = load_model(out)
    if truth.thrust_map == "pwm_rpm_quadratic":
        assert fitted.kf == pytest.approx(truth.kf, rel=0.05)
    else:
        assert fitted.max_force_per_motor_n == pytest.approx(truth.max_force_per_motor_n, rel=0.05)
    assert fitted.motor_tau_up_s == pytest.approx(tau_s, rel=0.20)
    assert fitted.drag_coeff_xy == pytest.approx(truth.drag_coeff_xy, rel=0.30)
    d = load_drone(out)
    assert "lander-hil identify" in d.sources["motor_time_constant"] and "lander-hil identify" in d.sources["rotor_drag"]


def test_identify_fits_the_mass_when_asked(tmp_path):
    """A drone 12 % heavier than its base (markers, a bigger battery) with the base's rotors:
    --fit-mass recovers the mass within 5 %."""
    truth = load_model(_truth(tmp_path, "cf2", mass=1.12, tau_s=0.08, drag=1.0))
    log = fly_identification_log(tmp_path / "log", drone=str(tmp_path / "truth.yaml"), seed=6)
    out = tmp_path / "heavy.yaml"
    assert main(["identify", str(log), "--out", str(out), "--base", "cf2", "--fit-mass", "--quiet"]) == 0
    fitted = load_model(out)
    assert fitted.mass_kg == pytest.approx(truth.mass_kg, rel=0.05)
    assert fitted.kf == load_model("cf2").kf


def test_identify_refuses_a_log_without_motor_commands(tmp_path, capsys):
    """A log without motors.csv (old software, a drone without the motor log variables) is refused
    with a line that says what is missing; nothing is written."""
    log = fly_identification_log(tmp_path / "log", drone="cf2", seed=1)
    (log / "motors.csv").unlink()
    out = tmp_path / "x.yaml"
    assert main(["identify", str(log), "--out", str(out), "--quiet"]) == 2
    assert "no motors.csv" in capsys.readouterr().err and not out.exists()
