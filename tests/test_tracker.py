"""The EKF-PID tracker and the policy controller, on plain numbers."""

import math
import random
from types import SimpleNamespace

import numpy as np
import pytest

from lander_hil.config.flight import TrackerConfig
from lander_hil.core.controllers import ControllerError, PolicyController, TrackerController
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.core.observation import OBSERVATION_LAYOUT, OFFSET_OBSERVATION_LAYOUT, build_observation
from lander_hil.core.tracker import DEFAULT_POSITION_KP, FINAL_HEIGHT_M, FINAL_HOLD_HEIGHT_M, PadTracker
from lander_hil.types import IDENTITY_QUAT, Vec3

Z3 = Vec3(0.0, 0.0, 0.0)


def _drone(t, pos, vel=Z3):
    return DroneEstimate(t, Vec3(*pos), IDENTITY_QUAT, Vec3(*vel), Z3, t, True, Vec3(*pos))


def _pad(t, pos, vel=Z3):
    return PadEstimate(t, Vec3(*pos), IDENTITY_QUAT, Vec3(*vel), Z3, t, True, Vec3(*pos))


def test_pad_filter_learns_the_velocity_from_jittered_noisy_positions():
    rng = random.Random(1)
    kf = PadTracker(TrackerConfig())
    t = 0.0
    for _ in range(300):
        t += 0.01 + rng.uniform(-0.004, 0.004)
        kf.update(t, Vec3(0.4 * t + rng.gauss(0, 0.0005), -0.2 * t, 0.5))
    pos, vel = kf.predict(t + 0.1)
    assert vel.x == pytest.approx(0.4, abs=0.02) and vel.y == pytest.approx(-0.2, abs=0.02)
    assert pos.x == pytest.approx(0.4 * (t + 0.1), abs=0.01)


def test_pad_filter_refuses_prediction_before_data():
    with pytest.raises(RuntimeError, match="before the first"):
        PadTracker(TrackerConfig()).predict(0.0)


def test_setpoint_leads_a_moving_pad_by_the_onboard_loop_lag():
    cfg = TrackerConfig(lead_time_s=0.0)
    ctl = TrackerController(cfg)
    v = 0.4
    for k in range(200):
        t = k * 0.01
        sp = ctl.command(t, _drone(t, (v * t, 0.0, 0.85), (v, 0, 0)), _pad(t, (v * t, 0.0, 0.5), (v, 0, 0)))
    # onboard position loop commands Kp*(sp - p): to move at v with no lag, sp leads by v/Kp
    assert sp.x - v * t == pytest.approx(v / DEFAULT_POSITION_KP, abs=0.01)


def test_no_descent_until_lined_up_then_descends_and_pushes_into_the_pad():
    cfg = TrackerConfig()
    ctl = TrackerController(cfg)
    pad = (0.0, 0.0, 0.5)
    far = (1.0, 0.0, 0.5 + cfg.approach_height_m)
    for k in range(200):
        sp = ctl.command(k * 0.01, _drone(k * 0.01, far), _pad(k * 0.01, pad))
    assert sp.z == pytest.approx(0.5 + cfg.approach_height_m, abs=1e-6)   # holds approach height
    assert ctl.phase == "line_up"
    # lined up: the drone follows the setpoint down
    z = far[2]
    zs = []
    for k in range(200, 600):
        t = k * 0.01
        sp = ctl.command(t, _drone(t, (0.0, 0.0, z)), _pad(t, pad))
        z = max(0.51, z + 2.0 * (sp.z - z) * 0.01)
        zs.append(sp.z)
    assert ctl.phase == "final"
    assert min(zs) < 0.5          # final setpoint below the pad top: pushes through ground effect


def test_final_descent_backs_up_when_the_pad_reverses_under_the_drone_then_lands_centred():
    """A pad that reverses while the drone is a few cm above it must not get a touchdown far off
    its centre: as soon as the drone's relative velocity predicts an off-centre touchdown the
    setpoint climbs back to the hold height (the Pilot cuts only below the touchdown height); once
    the drone is back over the centre, matching the pad's velocity, the descent resumes."""
    cfg = TrackerConfig(lead_time_s=0.0)
    ctl = TrackerController(cfg)
    top, v = 0.5, 0.4
    t, x, z = 0.0, 0.0, top + FINAL_HEIGHT_M * 0.5
    for _ in range(200):                     # following the pad, low: the final phase, pushing down
        t += 0.01
        x += v * 0.01
        sp = ctl.command(t, _drone(t, (x, 0.0, z), (v, 0, 0)), _pad(t, (x, 0.0, top), (v, 0, 0)))
    assert ctl.phase == "final" and sp.z < top
    px = x
    for _ in range(20):                      # the pad reverses; the drone still flies at +v
        t += 0.01
        px -= v * 0.01
        x += v * 0.01
        sp = ctl.command(t, _drone(t, (x, 0.0, z), (v, 0, 0)), _pad(t, (px, 0.0, top), (-v, 0, 0)))
    assert sp.z - top >= FINAL_HOLD_HEIGHT_M - 1e-9      # backed up: no touchdown here
    for _ in range(100):                     # caught up: over the centre at the pad's velocity
        t += 0.01
        px -= v * 0.01
        sp = ctl.command(t, _drone(t, (px, 0.0, z), (-v, 0, 0)), _pad(t, (px, 0.0, top), (-v, 0, 0)))
    assert sp.z < top                        # descending into the pad again


class FakePolicy:
    def __init__(self, action=(0.5, -1.0, 0.2), rate_hz=25.0, layout=OBSERVATION_LAYOUT, filter_tau_s=None):
        self.metadata = SimpleNamespace(action_scale_m=0.1, control_rate_hz=rate_hz,
                                        observation_layout=list(layout))
        if filter_tau_s is not None:
            self.metadata.action_filter_tau_s = filter_tau_s
        self.action = np.array(action)
        self.calls = []

    def act(self, obs):
        self.calls.append(obs)
        return self.action


def test_policy_setpoint_is_drone_position_plus_scaled_action_held_at_model_rate():
    pol = FakePolicy()
    ctl = PolicyController(pol)
    sps = [ctl.command(k * 0.01, _drone(k * 0.01, (1.0 + k * 0.01, 0.0, 1.0)), _pad(0.0, (0, 0, 0.5)))
           for k in range(100)]
    assert len(pol.calls) == 25                        # 25 Hz over 1 s of 100 Hz ticks
    assert sps[0].x == pytest.approx(1.0 + 0.05) and sps[0].y == pytest.approx(-0.1)
    assert sps[1] == sps[0] and sps[3] == sps[0]      # held between evaluations
    assert sps[4].x == pytest.approx(1.04 + 0.05)
    assert pol.calls[0].shape == (15,)


def test_a_policy_files_action_filter_moves_the_setpoint_smoothly_from_the_drones_latest_position():
    tau = 0.1
    pol = FakePolicy(action=(0.0, 0.0, 0.0), filter_tau_s=tau)
    ctl = PolicyController(pol)
    assert ctl.action_filter_tau_s == tau
    pad = _pad(0.0, (0, 0, 0.5))
    first = ctl.command(0.0, _drone(0.0, (1.0, 0.0, 1.0)), pad)
    assert (first.x, first.y, first.z) == pytest.approx((1.0, 0.0, 1.0))   # the filter starts at the first offset
    for k in (1, 2, 3):
        ctl.command(k * 0.01, _drone(k * 0.01, (1.0, 0.0, 1.0)), pad)
    pol.action = np.array([1.0, -1.0, 0.0])            # a full step at 0.04 s: a 0.1 m offset after the filter
    offsets = []
    for k in range(4, 44):
        t = k * 0.01
        x = 1.0 + 0.002 * k                           # the drone drifts: the setpoint follows it every tick
        sp = ctl.command(t, _drone(t, (x, 0.0, 1.0)), pad)
        offsets.append((t, sp.x - x, sp.y))
    assert len(pol.calls) == 11                        # still evaluated at 25 Hz
    for t, dx, y in offsets:   # first-order response, the tick of the step included: 0.1 * (1 - exp(-(t - 0.03) / tau))
        expected = 0.1 * (1.0 - math.exp(-(t - 0.03) / tau))
        assert dx == pytest.approx(expected, abs=1e-9) and y == pytest.approx(-expected, abs=1e-9)
    assert 0.0 < offsets[1][1] < offsets[5][1] < offsets[-1][1] < 0.1    # no step: it rises every tick
    ctl.reset()
    pol.action = np.array([0.0, 0.0, 0.0])
    again = ctl.command(2.0, _drone(2.0, (0.0, 0.0, 1.0)), pad)
    assert again.x == pytest.approx(0.0)               # a reset forgets the filtered offset
    with pytest.raises(ValueError, match="action_filter_tau_s"):
        PolicyController(FakePolicy(filter_tau_s=-1.0))


def test_a_policy_that_observes_the_setpoint_offset_is_given_the_offset_it_is_flying():
    """Format 3: entries 15-17 are (setpoint - drone) / action scale that the controller would fly
    without a new action - the filter's state - and the first 15 the paper's observation."""
    tau = 0.1
    pol = FakePolicy(action=(0.0, 0.0, 0.0), filter_tau_s=tau, layout=OFFSET_OBSERVATION_LAYOUT)
    ctl = PolicyController(pol)
    pad = _pad(0.0, (0.3, 0, 0.5))
    drone = _drone(0.0, (1.0, 0.0, 1.0))
    ctl.command(0.0, drone, pad)
    assert pol.calls[0].shape == (18,) and np.all(pol.calls[0][15:] == 0.0)
    np.testing.assert_array_equal(pol.calls[0][:15], build_observation(drone, pad))
    assert ctl.last_observation.shape == (15,) and ctl.last_policy_input.shape == (18,)
    pol.action = np.array([1.0, -0.5, 0.0])                # asked for at 0.04 s
    for k in range(1, 9):
        ctl.command(k * 0.01, _drone(k * 0.01, (1.0, 0.0, 1.0)), pad)
    seen = pol.calls[2][15:]                               # given at 0.08 s, before its new action
    lag = 1.0 - math.exp(-(0.08 - 0.03) / tau)            # the filtered step at 0.08 s (see above)
    assert seen == pytest.approx([lag, -0.5 * lag, 0.0], abs=1e-6)
    held = PolicyController(FakePolicy(action=(1.0, 0.0, 0.0), layout=OFFSET_OBSERVATION_LAYOUT))   # no filter
    held.command(0.0, _drone(0.0, (1.0, 0.0, 1.0)), pad)
    held.command(0.04, _drone(0.04, (1.06, 0.0, 1.0)), pad)   # the drone moved 6 cm towards its held setpoint
    assert held.policy.calls[1][15:] == pytest.approx([0.4, 0.0, 0.0], abs=1e-6)   # (0.1 - 0.06) / 0.1


def test_a_policy_with_an_observation_history_is_given_its_earlier_decisions_frames_newest_first():
    """Format 4: the input is the current frame, then the frames of the last k-1 decisions (the
    oldest known repeated until there are k-1); asking for the input changes nothing; a reset forgets."""
    from lander_hil.core.observation import policy_input_layout

    pol = FakePolicy(action=(0.0, 0.0, 0.0), layout=policy_input_layout(False, 3))
    ctl = PolicyController(pol)
    assert ctl.history_frames == 3
    pad = _pad(0.0, (0.3, 0, 0.5))
    frames = []
    for k in range(12):                                   # 100 Hz ticks, decisions at 0, 0.04, 0.08 s
        drone = _drone(k * 0.01, (1.0 + 0.01 * k, 0.0, 1.0))
        if k % 4 == 0:
            frames.append(build_observation(drone, pad))
            peek = ctl.policy_input(k * 0.01, drone, pad)
            assert np.array_equal(peek, ctl.policy_input(k * 0.01, drone, pad))    # pure
        ctl.command(k * 0.01, drone, pad)
    first, second, third = pol.calls
    assert first.shape == (45,) and all(np.array_equal(first[i * 15:(i + 1) * 15], frames[0]) for i in range(3))
    assert np.array_equal(second[:15], frames[1]) and np.array_equal(second[15:30], frames[0])
    assert np.array_equal(second[30:], frames[0])          # only one earlier decision: it is repeated
    assert np.array_equal(third, np.concatenate([frames[2], frames[1], frames[0]]))
    assert ctl.last_observation.shape == (15,) and np.array_equal(ctl.last_observation, frames[2])
    ctl.reset()
    drone = _drone(5.0, (0.0, 0.0, 1.0))
    ctl.command(5.0, drone, pad)
    now = build_observation(drone, pad)
    assert np.array_equal(pol.calls[-1], np.concatenate([now, now, now]))
    with pytest.raises(ValueError, match="observation layout this build does not produce"):
        PolicyController(FakePolicy(layout=policy_input_layout(False, 3)[:-1]))


def test_policy_resumed_after_a_long_hold_is_evaluated_once_then_at_its_rate():
    pol = FakePolicy()
    ctl = PolicyController(pol)
    pad = _pad(0.0, (0, 0, 0.5))
    for k in range(8):                                  # 25 Hz: evaluations at 0.00 and 0.04 s
        ctl.command(k * 0.01, _drone(k * 0.01, (0, 0, 1)), pad)
    assert len(pol.calls) == 2
    t0 = 1.5                                            # the Pilot held (no command calls) for 1.4 s
    for k in range(8):
        ctl.command(t0 + k * 0.01, _drone(t0 + k * 0.01, (0, 0, 1)), pad)
    assert len(pol.calls) == 4                          # at 1.50 and 1.54 s: not at 1.50 and 1.51 s


def test_policy_non_finite_or_wrong_size_actions_raise():
    with pytest.raises(ControllerError, match="non-finite"):
        PolicyController(FakePolicy(action=(math.nan, 0, 0))).command(0.0, _drone(0, (0, 0, 1)), _pad(0, (0, 0, 0.5)))
    with pytest.raises(ControllerError, match="2 action values"):
        PolicyController(FakePolicy(action=(0, 0))).command(0.0, _drone(0, (0, 0, 1)), _pad(0, (0, 0, 0.5)))


def test_policy_with_another_observation_layout_is_refused():
    with pytest.raises(ValueError, match="observation layout"):
        PolicyController(FakePolicy(layout=list(reversed(OBSERVATION_LAYOUT))))
