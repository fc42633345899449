"""Landing judgement: what counts as a landing, and the metrics of the paper's tables."""

import math

import numpy as np
import pytest

from lander_hil.types import quat_from_euler
from lander_hil.evaluation.judge import (EpisodeTrace, WorldFacts, judge_episode,
                                         velocity_correlation)

WORLD = WorldFacts(pad_half_size_m=0.25, episode_s=20.0)


def _trace(n=300, dt=0.02, pad_v=(0.3, 0.0, 0.0), final_rel=(0.05, -0.02, 0.02), cut_at=200,
           tilt_peak=0.0, contact=True, lag=0.0):
    t = np.arange(n) * dt
    pad_v = np.array(pad_v)
    pad = np.array([0.0, 0.0, 0.5]) + np.outer(t, pad_v)
    pad_vel = np.tile(pad_v, (n, 1))
    drone = pad + np.array(final_rel)
    descent = cut_at if cut_at is not None else n
    drone[:descent, 2] += np.linspace(1.0, 0.0, descent)
    drone_vel = np.gradient(drone, dt, axis=0)
    quats = np.array([quat_from_euler(0.0, 0.0, 0.0)] * n)
    if tilt_peak:
        quats[cut_at // 2] = quat_from_euler(tilt_peak, 0.0, 0.0)
    cut = np.zeros(n, bool)
    if cut_at is not None:
        cut[cut_at:] = True
    return EpisodeTrace(t, drone, drone_vel, quats, pad, pad_vel, cut,
                        on_pad_contact=np.full(n, contact) if contact is not None else None)


def test_resting_on_the_pad_with_motors_cut_is_a_success_with_precision():
    r = judge_episode(_trace(), WORLD)
    assert r.success, r.outcome
    assert r.precision_m == pytest.approx(math.hypot(0.05, 0.02), abs=1e-9)
    assert r.time_to_land_s == pytest.approx(200 * 0.02)


def test_outside_the_edges_is_a_miss():
    r = judge_episode(_trace(final_rel=(0.27, 0.0, 0.02)), WORLD)
    assert not r.success and "missed the pad" in r.outcome


def test_motors_never_cut_is_a_failure():
    r = judge_episode(_trace(cut_at=None), WORLD)
    assert not r.success and "never cut" in r.outcome
    assert r.precision_m is None


def test_landing_after_the_time_cap_fails():
    r = judge_episode(_trace(), WorldFacts(0.25, episode_s=3.0))
    assert not r.success and "time cap" in r.outcome


def test_a_tumble_in_flight_is_a_crash():
    r = judge_episode(_trace(tilt_peak=math.radians(80)), WORLD)
    assert r.crashed and not r.success
    assert r.peak_tilt_rad == pytest.approx(math.radians(80), abs=1e-6)


def test_no_pad_contact_in_simulation_fails():
    r = judge_episode(_trace(contact=False), WORLD)
    assert not r.success and "contact" in r.outcome
    assert judge_episode(_trace(contact=None), WORLD).success   # real flights: no contact flags


def test_velocity_correlation_pools_x_and_y_and_is_undefined_for_a_static_pad():
    rng = np.random.default_rng(0)
    pad = np.column_stack([np.sin(np.linspace(0, 6, 200)), np.cos(np.linspace(0, 6, 200)), np.zeros(200)]) * 0.4
    follower = pad + rng.normal(0, 0.05, pad.shape)
    assert velocity_correlation(follower, pad) > 0.9
    assert velocity_correlation(-pad, pad) == pytest.approx(-1.0)
    assert math.isnan(velocity_correlation(follower, np.zeros_like(pad)))
    assert math.isnan(judge_episode(_trace(pad_v=(0.0, 0.0, 0.0)), WORLD).velocity_correlation)


def test_bad_trace_shape_is_refused():
    tr = _trace()
    with pytest.raises(ValueError, match="drone_position"):
        EpisodeTrace(tr.t, tr.drone_position[:, :2], tr.drone_velocity, tr.drone_orientation,
                     tr.pad_position, tr.pad_velocity, tr.motors_cut)


def _arrival(speed_mps: float, pad_vz: float = 0.0, contact: bool = True, n: int = 200, dt: float = 0.01):
    """A drone coming straight down at `speed_mps` (relative to a pad moving at `pad_vz`) that stops
    on the pad top at tick 100 (centre 0.015 m above it) and rests there, motors cut at 110."""
    t = np.arange(n) * dt
    pad = np.zeros((n, 3))
    pad[:, 2] = 0.5 + pad_vz * t
    pad_vel = np.zeros((n, 3))
    pad_vel[:, 2] = pad_vz
    rel_z = np.maximum(0.015, 0.015 + speed_mps * (100 - np.arange(n)) * dt)
    drone = pad.copy()
    drone[:, 2] += rel_z
    drone_vel = pad_vel.copy()
    drone_vel[:100, 2] -= speed_mps
    quats = np.array([quat_from_euler(0.0, 0.0, 0.0)] * n)
    cut = np.arange(n) >= 110
    flags = (np.arange(n) >= 100) if contact else None
    return EpisodeTrace(t, drone, drone_vel, quats, pad, pad_vel, cut, on_pad_contact=flags)


@pytest.mark.parametrize("contact", [True, False])
def test_touchdown_speed_is_the_arrival_relative_to_the_pad_with_or_without_contact_flags(contact):
    # simulation (contact flags) and a real flight (mocap heights only) read the same arrival
    assert judge_episode(_arrival(0.8, contact=contact), WORLD).touchdown_speed_mps == pytest.approx(0.8)
    # a pad rising at 0.2 m/s under a drone closing at 0.5 m/s: 0.5 relative, not 0.3 in the room
    r = judge_episode(_arrival(0.5, pad_vz=0.2, contact=contact), WORLD)
    assert r.success and r.touchdown_speed_mps == pytest.approx(0.5)


def test_a_drone_that_never_reached_the_pad_has_no_touchdown_speed():
    r = judge_episode(_trace(final_rel=(0.6, 0.0, 0.02), contact=False), WORLD)
    assert not r.success and r.touchdown_speed_mps is None
    assert r.as_dict()["touchdown_speed_mps"] is None


def test_a_slow_arrival_cut_just_above_the_pad_is_measured_as_it_came_in_not_by_its_drop():
    # the tracker's way: in at 0.1 m/s, held 1 cm above the resting height, cut, drops at 0.4 m/s
    n, dt = 200, 0.01
    t = np.arange(n) * dt
    pad = np.tile([0.0, 0.0, 0.5], (n, 1))
    rel_z = np.concatenate([0.025 + 0.1 * (90 - np.arange(90)) * dt, np.full(20, 0.025), np.full(n - 110, 0.015)])
    vz = np.concatenate([np.full(90, -0.1), np.zeros(20), [-0.4] * 3, np.zeros(n - 113)])
    drone = pad.copy()
    drone[:, 2] += rel_z
    vel = np.zeros((n, 3))
    vel[:, 2] = vz
    quats = np.array([quat_from_euler(0.0, 0.0, 0.0)] * n)
    flags = np.arange(n) >= 113
    r = judge_episode(EpisodeTrace(t, drone, vel, quats, pad, np.zeros((n, 3)), np.arange(n) >= 110,
                                   on_pad_contact=flags), WORLD)
    assert r.success and r.touchdown_speed_mps == pytest.approx(0.1)
