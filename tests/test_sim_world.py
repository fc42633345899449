"""The simulated world against the published facts (crazyflie-facts.md §5, the paper's Methodology).

Each test says what it asserts and why a user relies on it.  Sims are short (a few seconds).
"""

from __future__ import annotations

import math

import pytest

from lander_hil.config.flight import PAD_SPEED_LIMIT_MPS, FlightConfig, PadPathConfig, parse_flight
from lander_hil.types import Vec3
from lander_hil.sim.crazyflie_model import load_model
from lander_hil.sim.pad_paths import PadPath, PadPathError
from lander_hil.sim.rig import SimRig
from lander_hil.sim.wind import Impeller, PaperWind
from lander_hil.sim.world import World, WorldError


def flight(**doc) -> FlightConfig:
    return parse_flight(doc, "<test>")


@pytest.fixture
def world():
    w = World(FlightConfig(), seed=1)
    yield w
    w.close()


def test_default_drone_is_the_published_cf2():
    """The default drone model (drones/cf2.yaml) holds crazyflie-facts §5's constants; derived
    hover rpm, hover PWM (≈ 38 700) and thrust-to-weight follow: rpm = 0.2685 pwm + 4070.3 at
    full command gives 2.24 × the weight (the URDF's thrust2weight 2.25)."""
    m = load_model()
    assert m.name == "cf2" and m.thrust_map == "pwm_rpm_quadratic"
    assert (m.mass_kg, m.ixx, m.iyy, m.izz) == (0.027, 1.4e-5, 1.4e-5, 2.17e-5)
    assert (m.arm_m, m.kf, m.km, m.kf_linear) == (0.0397, 3.16e-10, 7.94e-12, 0.0)
    assert (m.prop_radius_m, m.gnd_eff_coeff) == (2.31348e-2, 11.36859)
    assert (m.motor_tau_up_s, m.motor_tau_down_s) == (0.072, 0.072)
    assert m.hover_rpm == pytest.approx(14468, abs=2)
    assert m.hover_pwm == pytest.approx(38700, abs=100)
    assert m.thrust_to_weight == pytest.approx(2.25, rel=0.01)
    assert m.ground_effect_clip_m == pytest.approx(0.038, abs=0.001)


def test_bad_physics_rate_is_refused():
    """Physics below 240 Hz is refused with a message that names the limit."""
    with pytest.raises(WorldError, match="240"):
        World(FlightConfig(), 0, physics_hz=100.0)


def test_hover_at_the_published_hover_rpm():
    """Flying the firmware PID at a position setpoint, the rotors settle at the published hover
    speed (14 468 rpm for m = 0.027 kg) within 2 %: the thrust model, the PWM→rpm map and the
    thrust base + integrator of the firmware agree."""
    with SimRig(flight(), seed=4) as rig:
        assert _hover_rpm(rig) == pytest.approx(14468, rel=0.02)
        assert math.dist(rig.world.drone_state().position, rig.start_position) < 0.05


def _hover_rpm(rig: SimRig, settle_steps: int = 100) -> float:
    """Mean rotor speed (rpm) holding the start position for 3 s with the firmware PID."""
    x, y, z = rig.start_position
    rpms = []
    for k in range(300):
        rig.firmware.command_position(rig.t, x, y, z, math.degrees(rig.start_yaw_rad))
        rig.advance(0.01)
        if k >= settle_steps:
            rpms.append(sum(rig.world.motor_rpm) / 4)
    return sum(rpms) / len(rpms)


def test_motor_lag_is_first_order_with_the_documented_tau(world):
    """A PWM step reaches 63 % of its rpm change after tau = 72 ms (cf2's motor time constant)."""
    m = world.model
    world.reset(1, Vec3(0.0, 2.0, 1.0))
    target = m.rpm_from_pwm(40000)
    n = round(m.motor_tau_s / world.dt)
    for _ in range(n):
        world.step((40000, 40000, 40000, 40000))
    assert world.motor_rpm[0] / target == pytest.approx(1 - math.exp(-1), abs=0.02)


def _vertical_accel(world: World, position: Vec3) -> float:
    world.reset(1, position, motors_spinning=True)
    hover = round(world.model.hover_pwm)
    v0 = world.drone_state().velocity.z
    for _ in range(5):
        world.step((hover, hover, hover, hover))
    return (world.drone_state().velocity.z - v0) / (5 * world.dt)


def test_ground_effect_over_the_floor_and_over_the_pad(world):
    """At hover PWM the drone hovers far from surfaces but is pushed up near the floor AND near
    the pad's top face (the surface under each prop counts), by the model's (r/4h)^2 law."""
    free = _vertical_accel(world, Vec3(1.5, 1.5, 1.5))
    near_floor = _vertical_accel(world, Vec3(1.5, 1.5, 0.05))
    top = world.flight.pad.size_m
    near_pad = _vertical_accel(world, Vec3(0.0, 0.0, top + 0.05))
    assert abs(free) < 0.05
    m = world.model
    expected = 9.8 * m.gnd_eff_coeff * (m.prop_radius_m / (4 * 0.05)) ** 2
    assert near_floor == pytest.approx(expected, rel=0.15)
    assert near_pad == pytest.approx(expected, rel=0.15)


@pytest.mark.parametrize("path", [
    {"kind": "linear", "speed_mps": [0.46, 0.46], "direction_change_interval_s": [1.0, 1.0]},
    {"kind": "complex3d", "speed_mps": [0.46, 0.46], "turn_rate_radps": [0.9, 0.9]}])
def test_drone_with_motors_cut_rides_along_on_a_moving_pad(path):
    """A drone resting on the pad with its motors off moves with the pad (friction), through the
    linear path's reversals and the 3-D path's turns and vertical motion, and stays in contact
    with it: a landing that cut its motors on a moving pad stays landed."""
    f = flight(pad={"path": path})
    w = World(f, seed=3)
    try:
        pad = w.pad_state()
        w.reset(3, Vec3(pad.position.x + 0.05, pad.position.y, 0.0))  # rests on the top face
        offset0 = None
        for k in range(1500):  # 3 s: two reversals
            w.step((0, 0, 0, 0))
            if k == 50:
                d, p = w.drone_state().position, w.pad_state().position
                offset0 = (d.x - p.x, d.y - p.y)
        d, p = w.drone_state().position, w.pad_state().position
        moved = math.dist((p.x, p.y), (pad.position.x, pad.position.y))
        assert moved > 0.1
        assert math.dist((d.x - p.x, d.y - p.y), offset0) < 0.02
        assert w.drone_on_pad() and not w.drone_on_floor()
        assert d.z == pytest.approx(p.z + w.model_half_height_m, abs=0.005)
    finally:
        w.close()


def test_drone_that_misses_the_pad_falls_to_the_floor(world):
    """Motors cut beside the pad: the drone falls and comes to rest on the floor, not the pad."""
    world.reset(1, Vec3(0.6, 0.0, 0.8))
    for _ in range(600):
        world.step((0, 0, 0, 0))
    s = world.drone_state()
    assert world.drone_on_floor() and not world.drone_on_pad()
    assert s.position.z == pytest.approx(world.model_half_height_m, abs=0.005)
    assert abs(s.velocity.z) < 0.01


def test_same_seed_gives_identical_trajectories_and_another_seed_differs():
    """Determinism: two rigs with the same seed (moving pad, windy, mocap noise) produce the same
    drone and pad trajectories bit for bit; a different seed gives a different start."""
    f = flight(pad={"path": {"kind": "complex3d"}}, wind={"episode_probability": 1.0, "impeller": {"enabled": True}})

    def run(seed: int) -> list[tuple[float, ...]]:
        with SimRig(f, seed) as rig:
            x, y, z = rig.start_position
            trace = []
            for _ in range(50):
                rig.firmware.command_position(rig.t, x + 0.2, y, z - 0.1, 0.0)
                samples = rig.advance(0.01)
                trace.append((*rig.world.drone_state().position, *rig.world.pad_state().position,
                              *(s.pose.position.x for s in samples)))
            return trace

    assert run(7) == run(7)
    assert run(7)[0] != run(8)[0]


@pytest.mark.parametrize("kind", ["static", "linear", "curved", "complex3d"])
def test_pad_paths_respect_the_paper_speed_bound_and_the_area(kind):
    """Over a minute, for several seeds: every velocity component within ±0.46 m/s (the paper's
    bound), the centre inside ±area_half_width_m, and the pad actually moves as its kind says
    (linear: reversals; curved: heading changes; complex3d: vertical motion)."""
    cfg = PadPathConfig(kind=kind, area_half_width_m=1.0)
    dt = 0.002
    for seed in range(4):
        path = PadPath(cfg, (0.0, 0.0, 0.25), seed)
        xs, reach, zs, reversals = [], 0.0, [], 0
        prev = (path.vx, path.vy)
        for _ in range(int(60 / dt)):
            path.advance(dt)
            for v in (path.vx, path.vy, path.vz):
                assert abs(v) <= PAD_SPEED_LIMIT_MPS + 1e-9
            assert abs(path.x) <= cfg.area_half_width_m and abs(path.y) <= cfg.area_half_width_m
            if prev[0] * path.vx + prev[1] * path.vy < 0:
                reversals += 1
            prev = (path.vx, path.vy)
            xs.append(path.x); zs.append(path.z)
            reach = max(reach, math.hypot(path.x, path.y))
        if kind == "static":
            assert max(xs) == min(xs) == 0.0
            continue
        assert reach > 0.3
        if kind == "linear":
            assert reversals >= 10  # every 2-5 s, plus at the edges
        if kind == "complex3d":
            assert max(zs) - min(zs) == pytest.approx(2 * cfg.vertical_amplitude_m, abs=0.01)
        else:
            assert max(zs) == min(zs)


def test_pad_path_with_too_fast_vertical_motion_is_refused():
    """A complex3d path whose vertical speed would break the 0.46 m/s bound is a clear error."""
    cfg = PadPathConfig(kind="complex3d", vertical_amplitude_m=0.4, vertical_period_s=(3.0, 3.0))
    with pytest.raises(PadPathError, match="0.46"):
        PadPath(cfg, (0.0, 0.0, 0.25), 0)


def test_paper_wind_statistics_match_eqs_1_and_2():
    """Eqs. 1-2: about 20 % of episodes are windy; in a windy episode about 20 % of steps carry a
    force, whose world components are uniform within ±0.005 N; calm episodes have none."""
    cfg = FlightConfig().wind
    windy, steps_with_force, steps, peak = 0, 0, 0, 0.0
    n = 2000
    for seed in range(n):
        w = PaperWind(cfg, seed)
        windy += w.windy
        for _ in range(50):
            f = w.control_step()
            if not w.windy:
                assert f == (0.0, 0.0, 0.0)
                continue
            steps += 1
            if f != (0.0, 0.0, 0.0):
                steps_with_force += 1
                peak = max(peak, *(abs(c) for c in f))
    assert windy / n == pytest.approx(0.2, abs=0.03)
    assert steps_with_force / steps == pytest.approx(0.2, abs=0.02)
    assert 0.0045 < peak <= cfg.max_force_n


def test_wind_reaches_the_drone_in_the_world():
    """In an always-windy world the drone feels the drawn force: its acceleration without thrust
    differs from free fall by force/mass."""
    f = flight(wind={"episode_probability": 1.0, "step_probability": 1.0})
    w = World(f, seed=2)
    try:
        w.reset(2, Vec3(1.5, 1.5, 2.0))
        w.step((0, 0, 0, 0))
        force = w.wind_force_n
        v = w.drone_state().velocity
        assert v.x == pytest.approx(force[0] / w.model.mass_kg * w.dt, rel=1e-3)
        assert v.z == pytest.approx((force[2] / w.model.mass_kg - 9.8) * w.dt, rel=1e-3)
    finally:
        w.close()


def test_impeller_jet_is_strongest_at_the_core_and_gone_above_its_reach():
    """The CTL impeller pushes up at peak_force_n over the pad centre near its top, less off-axis
    and higher up, nothing above reach_m or beside the pad."""
    cfg = FlightConfig().wind.impeller.model_copy(update={"enabled": True, "gust_frequency_hz": 0.0})
    jet = Impeller(cfg, 0)
    core = jet.force(0.0, 0.0, 0.01)
    assert core is not None and core[2] == pytest.approx(cfg.peak_force_n, rel=0.05)
    assert jet.force(cfg.core_radius_m, 0.0, 0.01)[2] < core[2]
    assert jet.force(0.0, 0.0, cfg.reach_m / 2)[2] < core[2]
    assert jet.force(0.0, 0.0, cfg.reach_m + 0.01) is None
    assert jet.force(1.0, 0.0, 0.1) is None


def test_reported_pad_state_is_where_the_physics_has_the_pad():
    """pad_state() (what the mocap and the judge see) matches the cube pybullet collides with:
    top-face centre = body centre + half the edge, velocity = its displacement per step."""
    import pybullet as pb

    f = flight(pad={"path": {"kind": "complex3d"}})
    w = World(f, seed=5)
    try:
        for _ in range(700):
            before = w.pad_state().position
            w.step((0, 0, 0, 0))
        after = w.pad_state()
        body, _ = pb.getBasePositionAndOrientation(w.pad_id, physicsClientId=w._client)
        assert math.dist(body, (after.position.x, after.position.y, after.position.z - w.pad_half_size_m)) < 1e-4
        for got, a, b in zip(after.velocity, after.position, before):
            assert got == pytest.approx((a - b) / w.dt, abs=0.01)
    finally:
        w.close()


def test_a_heavier_drone_hovers_at_higher_rpm_and_a_stronger_rotor_at_lower():
    """Domain randomisation's airframe scaling reaches the physics: hovering at the same spot
    the firmware PID needs rpm ~ sqrt(mass / kf), as for a real drone that is not told."""
    def hover_rpm(mass_factor: float, kf_factor: float) -> float:
        with SimRig(flight(), seed=4) as rig:
            rig.world.scale_airframe(mass_factor=mass_factor, kf_factor=kf_factor)
            return _hover_rpm(rig, settle_steps=150)

    nominal = hover_rpm(1.0, 1.0)
    assert hover_rpm(1.1, 1.0) / nominal == pytest.approx(math.sqrt(1.1), rel=0.01)
    assert hover_rpm(1.0, 1.05) / nominal == pytest.approx(math.sqrt(1 / 1.05), rel=0.01)
    w = World(FlightConfig(), seed=1)
    try:
        with pytest.raises(ValueError, match="mass_factor"):
            w.scale_airframe(mass_factor=float("nan"))
    finally:
        w.close()
