"""The simulated motion capture: rate, latency, noise, frame drops and dropout windows.

A ground station's safety layer and the estimators are tested against these faults later, so
the model must produce exactly what its config says.
"""

from __future__ import annotations

import math
import statistics

import pytest

from lander_hil.config.flight import MocapConfig
from lander_hil.types import Quat, Vec3, euler_from_quat
from lander_hil.sim.mocap_model import SimulatedMocap
from lander_hil.sim.world import RigidState

DRONE = RigidState(Vec3(0.3, -0.2, 1.0), Quat(0.0, 0.0, 0.0, 1.0), Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0))
PAD = RigidState(Vec3(0.0, 0.0, 0.5), Quat(0.0, 0.0, 0.0, 1.0), Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0))


def run(cfg: MocapConfig, seconds: float, seed: int = 0, physics_hz: float = 500.0):
    """Observe at the physics rate and poll every step; return the samples in arrival order."""
    m = SimulatedMocap(cfg, seed)
    out = []
    for k in range(round(seconds * physics_hz) + 1):
        t = k / physics_hz
        m.observe(t, DRONE, PAD)
        for s in m.poll(t):
            out.append((t, s))
    return out


def test_rate_body_names_and_latency():
    """100 Hz frames for each body under the configured names; pose.t = capture time on the
    mocap clock, received_at = pose.t + latency, and poll() hands a sample out no earlier."""
    cfg = MocapConfig(drone_body="cf7", pad_body="deck", latency_s=0.012)
    got = run(cfg, 1.0)
    drone = [s for _, s in got if s.body == "cf7"]
    pad = [s for _, s in got if s.body == "deck"]
    assert len(drone) == len(pad) == pytest.approx(100, abs=2)
    gaps = [b.pose.t - a.pose.t for a, b in zip(drone, drone[1:])]
    assert all(g == pytest.approx(0.01, abs=1e-9) for g in gaps)
    for polled_at, s in got:
        assert s.received_at == pytest.approx(s.pose.t + 0.012)
        assert polled_at >= s.received_at - 1e-9
        assert polled_at - s.received_at < 0.002 + 1e-9  # no later than the next poll


def test_noise_has_the_configured_size():
    """Position noise σ = position_noise_m per axis, orientation noise σ ≈ orientation_noise_rad."""
    cfg = MocapConfig(position_noise_m=0.002, orientation_noise_rad=0.01)
    drone = [s for _, s in run(cfg, 5.0) if s.body == cfg.drone_body]
    xs = [s.pose.position.x - DRONE.position.x for s in drone]
    rolls = [euler_from_quat(s.pose.orientation).x for s in drone]
    assert statistics.pstdev(xs) == pytest.approx(0.002, rel=0.15)
    assert abs(statistics.mean(xs)) < 0.0005
    assert statistics.pstdev(rolls) == pytest.approx(0.01, rel=0.2)
    assert all(math.isclose(sum(c * c for c in s.pose.orientation), 1.0, rel_tol=1e-9) for s in drone)


def test_frame_drops_and_dropout_windows():
    """drop_probability loses that share of frames; inside a dropout window the drone is not seen
    at all while the pad still is (a marker occlusion, not a dead mocap)."""
    cfg = MocapConfig(drop_probability=0.1, dropouts=((1.0, 0.5),))
    got = [s for _, s in run(cfg, 4.0)]
    drone_t = [s.pose.t for s in got if s.body == cfg.drone_body]
    pad_t = [s.pose.t for s in got if s.body == cfg.pad_body]
    assert not any(1.0 <= t < 1.5 for t in drone_t)
    assert sum(1.0 <= t < 1.5 for t in pad_t) > 35
    seen = sum(1 for t in drone_t if not 1.0 <= t < 1.5)
    assert seen / 350 == pytest.approx(0.9, abs=0.05)
    assert len(pad_t) / 400 == pytest.approx(0.9, abs=0.05)


def test_same_seed_same_samples():
    """Deterministic per seed; another seed gives other noise."""
    cfg = MocapConfig(drop_probability=0.05)
    a = [s for _, s in run(cfg, 0.5, seed=3)]
    b = [s for _, s in run(cfg, 0.5, seed=3)]
    c = [s for _, s in run(cfg, 0.5, seed=4)]
    assert a == b
    assert a != c


def test_the_announced_delivery_times_say_exactly_when_poll_has_samples():
    """The rig polls only when `next_delivery_t` has come, and the lab releases each VRPN frame at
    `next_frame_t()`: with drops, a dropout window and a latency over one frame, neither may miss a
    sample nor announce one that is not there."""
    cfg = MocapConfig(latency_s=0.013, drop_probability=0.3, dropouts=[[0.2, 0.15]])
    m = SimulatedMocap(cfg, seed=4)
    delivered = 0
    for k in range(1, 501):
        t = k / 500.0
        m.observe(t, DRONE, PAD)
        announced, due = m.next_frame_t(), m.next_delivery_t <= t + 1e-9
        got = m.poll(t)
        assert bool(got) == due, t
        if got:
            assert got[0].received_at == pytest.approx(announced, abs=1e-12)
        assert m.next_delivery_t == math.inf or m.next_delivery_t > t + 1e-9
        delivered += len(got)
    assert 0 < delivered < 2 * m.frames_captured             # some dropped, the rest all delivered
    assert m.frames_dropped > 0


def test_the_fast_sample_builder_makes_the_same_frozen_sample_as_the_constructor():
    """The simulated mocap builds its samples with `types.new_mocap_sample` (the hot path): every
    consumer must get what the public constructor makes, equal, hashable and frozen."""
    import dataclasses

    from lander_hil.types import MocapSample, Pose, new_mocap_sample

    fast = new_mocap_sample("cf1", 1.25, Vec3(0.1, 0.2, 0.3), Quat(0.0, 0.0, 0.0, 1.0), 1.262, 99.0)
    slow = MocapSample("cf1", Pose(1.25, Vec3(0.1, 0.2, 0.3), Quat(0.0, 0.0, 0.0, 1.0)), 1.262, 99.0)
    assert fast == slow and hash(fast) == hash(slow) and repr(fast) == repr(slow)
    assert new_mocap_sample("pad", 0.0, Vec3(0, 0, 0), Quat(0, 0, 0, 1), 0.01).source_time is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.received_at = 0.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.pose.t = 0.0  # type: ignore[misc]
