"""Drone models as data (drones/*.yaml): the schema, the shipped models, the rotor maps, --drone.

Each test says what a user relies on.  Simulations are a few seconds of lockstep flight.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from lander_hil.config.drone import (PHYSICAL_FIELDS, DroneConfigError, load_drone, shipped_drone_names,
                                     shipped_drone_path, with_drone)
from lander_hil.config.flight import load_flight, parse_flight
from lander_hil.sim.crazyflie_model import AirframeError, load_model, model_from_config
from lander_hil.sim.rig import SimRig
from lander_hil.sim.world import World

REPO = Path(__file__).resolve().parents[1]


def _doc(name: str = "cf2") -> dict:
    return yaml.safe_load(shipped_drone_path(name).read_text(encoding="utf-8"))


def _write(tmp_path: Path, doc: dict, name: str = "d.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


def test_shipped_drones_load_fly_and_cite_a_source_for_every_value():
    """cf2 (the default) and the flight-identified CF2.1 ship; each validates, names a source for
    every physical value, and can lift itself with margin."""
    names = shipped_drone_names()
    assert {"cf2", "cf21_mocap"} <= set(names)
    for name in names:
        d = load_drone(name)
        assert set(d.sources) == set(PHYSICAL_FIELDS) and all(len(v) > 10 for v in d.sources.values())
        assert model_from_config(d).thrust_to_weight > 1.4
    assert load_drone(None).name == "cf2"
    cf21 = load_model("cf21_mocap")
    assert cf21.thrust_map == "force_linear" and cf21.mass_kg == 0.0319
    assert (cf21.motor_tau_up_s, cf21.motor_tau_down_s) == (0.136, 0.1079)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(mas_kg=0.03), "mas_kg: unknown key"),
    (lambda d: d["thrust_map"].update(kind="pwm"), "thrust_map.kind: 'pwm' is not allowed"),
    (lambda d: d.update(mass_kg=-1), "mass_kg: Input should be greater than"),
    (lambda d: d["sources"].pop("rotor_drag"), "no source for rotor_drag"),
    (lambda d: d["motor_time_constant"].pop("spin_down_s"), "motor_time_constant.spin_down_s: required key missing"),
    (lambda d: d.update(thrust_n_per_rpm2=1e-11), "only 0.0"),
])
def test_a_bad_drone_file_is_refused_naming_the_key_and_what_is_allowed(tmp_path, edit, message):
    doc = _doc()
    edit(doc)
    p = _write(tmp_path, doc)
    with pytest.raises((DroneConfigError, AirframeError)) as err:
        model_from_config(load_drone(p))
    assert message in str(err.value) and (str(p) in str(err.value) or "cannot lift" in str(err.value)
                                          or "x its weight" in str(err.value))


def test_cf21_force_map_hovers_at_the_force_command_and_the_battery_caps_it():
    """The CF2.1 build's command is a per-motor force (command/65535 × 0.12 N): hovering, the
    firmware PID settles at weight/4 / 0.12 N × 65535 ≈ 42 680; below 3.0 V the battery-compensated
    force saturates at 0.12 N × (vbat/3.0)²."""
    m = load_model("cf21_mocap")
    assert m.hover_command == pytest.approx(0.0319 * 9.8 / 4 / 0.12 * 65535)
    full = m.thrust_from_rpm(m.target_rpm(65535, 3.5))
    assert full == pytest.approx(0.12, rel=1e-9)
    assert m.thrust_from_rpm(m.target_rpm(65535, 2.7)) == pytest.approx(0.12 * (2.7 / 3.0) ** 2, rel=1e-9)
    assert m.thrust_from_rpm(m.target_rpm(30000, 2.9)) == pytest.approx(30000 / 65535 * 0.12, rel=1e-9)
    with SimRig(with_drone(parse_flight({}, "<t>"), "cf21_mocap"), seed=2) as rig:
        x, y, z = rig.start_position
        cmds = []
        for k in range(250):
            rig.firmware.command_position(rig.t, x, y, z, math.degrees(rig.start_yaw_rad))
            rig.advance(0.01)
            if k > 100:
                cmds.append(sum(int(rig.firmware.log_value(f"motor.m{i}")) for i in range(1, 5)) / 4)
        assert sum(cmds) / len(cmds) == pytest.approx(m.hover_command, rel=0.02)
        assert math.dist(rig.world.drone_state().position, rig.start_position) < 0.05


def test_spin_up_and_spin_down_follow_their_own_time_constants(tmp_path):
    """A model with spin-up 50 ms and spin-down 150 ms: a command step up reaches 63 % of its rpm
    change after 50 ms, a step down after 150 ms."""
    doc = _doc()
    doc["motor_time_constant"] = {"spin_up_s": 0.05, "spin_down_s": 0.15}
    m = load_model(_write(tmp_path, doc))
    w = World(parse_flight({}, "<t>"), seed=1, model=m)
    try:
        lo, hi = 30000, 50000
        w.reset(1, (0.0, 2.0, 1.5))
        for _ in range(500):
            w.step((lo,) * 4)
        r_lo, r_hi = m.rpm_from_pwm(lo), m.rpm_from_pwm(hi)
        for _ in range(round(0.05 / w.dt)):
            w.step((hi,) * 4)
        assert (w.motor_rpm[0] - r_lo) / (r_hi - r_lo) == pytest.approx(1 - math.exp(-1), abs=0.02)
        for _ in range(500):
            w.step((hi,) * 4)
        for _ in range(round(0.15 / w.dt)):
            w.step((lo,) * 4)
        assert (r_hi - w.motor_rpm[0]) / (r_hi - r_lo) == pytest.approx(1 - math.exp(-1), abs=0.02)
    finally:
        w.close()


def test_a_flight_file_names_its_drone_relative_to_itself(tmp_path):
    """`drone.model: mine.yaml` in a flight file means the file next to it; the rig flies it."""
    doc = _doc()
    doc["name"] = "heavy"
    doc["mass_kg"] = 0.03
    _write(tmp_path, doc, "mine.yaml")
    (tmp_path / "f.yaml").write_text("drone: {model: mine.yaml}\n", encoding="utf-8")
    flight = load_flight(tmp_path / "f.yaml")
    with SimRig(flight, seed=1) as rig:
        assert rig.model.name == "heavy" and rig.world.model.mass_kg == 0.03


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lander_hil", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)


def test_drone_flag_refuses_unknown_drones_and_real_flights_before_anything_flies():
    """A wrong --drone is exit 2 with the shipped names; --drone without --dry-run is refused (a
    real flight flies the real drone)."""
    r = _cli("eval", "--drone", "cf9", "--trials", "1")
    assert r.returncode == 2 and "no drone 'cf9'; shipped drones: cf2, cf21_mocap" in r.stderr
    r = _cli("fly", "--flight", "spl", "--controller", "tracker", "--drone", "cf2", "--mocap", "vrpn://127.0.0.1")
    assert r.returncode == 2 and "only with --dry-run" in r.stderr
    r = _cli("sim", "--drone", "nope.yaml", "--port", "0")
    assert r.returncode == 2 and "no drone file 'nope.yaml'" in r.stderr


def test_eval_on_a_chosen_drone_records_it_and_flies_it(tmp_path):
    """`eval --drone cf21_mocap` flies that model (its episodes land) and says so in results.json."""
    r = _cli("eval", "--scenarios", "spl", "--trials", "2", "--plots", "0", "--no-progress", "--drone", "cf21_mocap",
             "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load((tmp_path / "results.json").read_text())
    assert doc["meta"]["drones"] == {"spl": "cf21_mocap"}
    assert doc["summary"]["spl"]["success_rate"] == 1.0


def test_training_randomisation_is_centred_on_the_chosen_drone():
    """The training env flies the chosen drone; its mass/thrust randomisation scales that model."""
    pytest.importorskip("gymnasium")
    from lander_hil.policy.env import EnvConfig, LanderEnv

    env = LanderEnv(EnvConfig(drone="cf21_mocap", scenarios=("spl",)))
    try:
        env.reset(seed=3)
        assert env.rig.model.name == "cf21_mocap"
        f = env.airframe["kf_factor"]
        assert env.rig.world.model.max_force_per_motor_n == pytest.approx(0.12 * f)
    finally:
        env.close()


def test_battery_sag_reaches_the_rotors_where_the_model_says(tmp_path):
    """A PWM-map drone with a reference voltage turns its rotors slower as the battery sags
    (rpm ∝ vbat / V_ref); the rig hands the firmware's battery voltage to the world for it, and
    not for a model whose thrust does not depend on the battery (cf2)."""
    doc = _doc()
    doc["thrust_map"]["voltage_reference_v"] = 4.0
    m = load_model(_write(tmp_path, doc))
    assert m.uses_battery and not load_model("cf2").uses_battery
    assert m.target_rpm(40000, 3.6) == pytest.approx(m.rpm_from_pwm(40000) * 3.6 / 4.0)
    flight = with_drone(parse_flight({}, "<t>"), str(tmp_path / "d.yaml"))
    with SimRig(flight, seed=1) as rig:
        rig.advance(0.2)
        assert rig.world.battery_v == rig.firmware.log_value("pm.vbat")
    with SimRig(parse_flight({}, "<t>"), seed=1) as rig:
        rig.advance(0.2)
        assert rig.world.battery_v is None
