"""Velocity estimates from mocap poses under the imperfections of a real mocap link."""

import math
import random

import pytest

from lander_hil.core.estimator import (RATE_WINDOW_S, BodyEstimator, DroneEstimate, SampleVerdict,
                                       StateEstimator)
from lander_hil.types import MocapSample, Pose, PoseRejected, Quat, Vec3, quat_from_euler


def _pose(t, x, y=0.0, z=1.0, yaw=0.0):
    return Pose(t, Vec3(x, y, z), quat_from_euler(0.0, 0.0, yaw))


def test_constant_velocity_with_jitter_noise_and_drops():
    rng = random.Random(3)
    est = BodyEstimator()
    t = 0.0
    for _ in range(300):
        t += 0.01 + rng.uniform(-0.003, 0.003)          # jittery 100 Hz
        if rng.random() < 0.15:                          # 15 % dropped frames
            continue
        x = 0.4 * t + rng.gauss(0, 0.0005)
        z = 1.0 - 0.2 * t + rng.gauss(0, 0.0005)
        est.add(Pose(t, Vec3(x, 0.0, z), quat_from_euler(0, 0, 0.5 * t)))
    e = est.estimate(t)
    assert e.velocity_valid
    assert e.velocity.x == pytest.approx(0.4, abs=0.04)
    assert e.velocity.z == pytest.approx(-0.2, abs=0.04)
    assert e.angular_velocity.z == pytest.approx(0.5, abs=0.05)


def test_duplicate_and_out_of_order_stamps_are_ignored():
    est = BodyEstimator()
    for i in range(10):
        est.add(_pose(i * 0.01, 0.5 * i * 0.01))
    assert est.add(_pose(0.09, 5.0)) is SampleVerdict.DUPLICATE       # duplicate stamp, wrong value
    assert est.add(_pose(0.05, -5.0)) is SampleVerdict.OUT_OF_ORDER   # late frame
    assert est.stats.duplicates == 1 and est.stats.out_of_order == 1
    assert est.estimate(0.09).velocity.x == pytest.approx(0.5, abs=1e-6)


def test_latency_is_compensated_by_extrapolation_but_bounded():
    est = BodyEstimator(max_extrapolation_s=0.1)
    for i in range(10):
        est.add(_pose(i * 0.01, 1.0 * i * 0.01))
    assert est.estimate(0.11).position.x == pytest.approx(0.11, abs=1e-6)
    assert est.estimate(5.0).position.x == pytest.approx(0.19, abs=1e-6)   # capped at 0.1 s
    assert est.estimate(5.0).age(5.0) == pytest.approx(5.0 - 0.09)


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0)])
def test_unusable_poses_are_rejected(q):
    est = BodyEstimator()
    with pytest.raises(PoseRejected):
        est.add(Pose(0.0, Vec3(0, 0, 1), Quat(*q)))
    with pytest.raises(PoseRejected):
        est.add(Pose(0.0, Vec3(math.inf, 0, 1), Quat(0, 0, 0, 1)))
    assert est.estimate(0.0) is None


def test_single_frame_jump_is_flagged_and_not_believed():
    est = BodyEstimator()
    for i in range(10):
        est.add(_pose(i * 0.01, 0.0))
    assert est.add(_pose(0.10, 2.0)) is SampleVerdict.JUMP  # 2 m in 10 ms: no drone does that
    assert est.stats.jumps == 1
    est.add(_pose(0.11, 0.0))
    e = est.estimate(0.11)
    assert e.position.x == pytest.approx(0.0) and abs(e.velocity.x) < 1e-6


def test_a_confirmed_jump_is_accepted_as_the_new_position():
    est = BodyEstimator(jump_confirm_samples=3)
    for i in range(10):
        est.add(_pose(i * 0.01, 0.0))
    verdicts = [est.add(_pose(0.10 + k * 0.01, 1.0)) for k in range(3)]
    assert verdicts == [SampleVerdict.JUMP, SampleVerdict.HELD, SampleVerdict.ACCEPTED]
    assert est.estimate(0.12).position.x == pytest.approx(1.0)


def test_velocity_invalid_after_a_long_gap():
    est = BodyEstimator(max_gap_s=0.3)
    for i in range(10):
        est.add(_pose(i * 0.01, 0.5 * i * 0.01))
    est.add(_pose(1.0, 3.0))
    e = est.estimate(1.0)
    assert not e.velocity_valid and e.velocity == Vec3(0.0, 0.0, 0.0)
    assert est.stats.gaps == 1


def test_state_estimator_routes_by_body_name():
    s = StateEstimator("cf1", "pad")
    s.on_mocap(MocapSample("cf1", _pose(0.0, 1.0), 0.0))
    s.on_mocap(MocapSample("pad", _pose(0.0, -1.0, z=0.5), 0.0))
    assert s.on_mocap(MocapSample("other", _pose(0.0, 9.0), 0.0)).verdict is SampleVerdict.UNKNOWN_BODY
    assert isinstance(s.drone_estimate(0.0), DroneEstimate)
    assert s.drone_estimate(0.0).position.x == 1.0 and s.pad_estimate(0.0).position.z == 0.5


def test_state_estimator_says_what_it_did_with_each_sample():
    s = StateEstimator("cf1", "pad")
    verdicts = [s.on_mocap(MocapSample("cf1", _pose(i * 0.01, 0.0), i * 0.01)) for i in range(10)]
    assert all(o.verdict is SampleVerdict.ACCEPTED and o.used and o.body == "cf1" for o in verdicts)
    assert s.on_mocap(MocapSample("cf1", _pose(0.09, 0.0), 0.1)).verdict is SampleVerdict.DUPLICATE
    jump = s.on_mocap(MocapSample("cf1", _pose(0.10, 2.0), 0.1))
    assert jump.verdict is SampleVerdict.JUMP and not jump.used
    assert jump.jump_m == pytest.approx(2.0) and jump.count == 1
    bad = s.on_mocap(MocapSample("pad", Pose(0.1, Vec3(math.nan, 0, 0), Quat(0, 0, 0, 1)), 0.1))
    assert bad.verdict is SampleVerdict.REJECTED and not bad.used
    assert "non-finite" in bad.detail and bad.count == 1


def test_state_estimator_owns_each_bodys_rate_of_used_samples():
    s = StateEstimator("cf1", "pad")
    for i in range(200):                      # 2 s of drone poses at 100 Hz, pad at 50 Hz
        t = i * 0.01
        s.on_mocap(MocapSample("cf1", _pose(t, 0.0), t))
        s.on_mocap(MocapSample("cf1", _pose(t, 0.0), t))          # duplicates do not count
        if i % 2 == 0:
            s.on_mocap(MocapSample("pad", _pose(t, 0.0, z=0.0), t))
    assert s.rate_hz("cf1") == pytest.approx(100.0, rel=1e-6)
    assert s.rate_hz("pad") == pytest.approx(50.0, rel=1e-6)
    assert s.rate_hz("other") == 0.0
    assert StateEstimator("cf1", "pad").rate_hz("cf1") == 0.0      # no samples: no rate
    assert RATE_WINDOW_S == 0.5
