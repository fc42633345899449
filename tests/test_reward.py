"""The reward's cases on hand-made states: what each case pays and why a user's policy learns to land."""

from __future__ import annotations

import math

import pytest

from lander_hil.policy.reward import RewardParams, step_reward, terminal_reward

P = RewardParams()
PAD = (0.0, 0.0, 0.5)       # top-face centre of the 0.5 m cube
STILL = (0.0, 0.0, 0.0)
HALF = 0.25
DT = 0.04


def reward(pos, vel=STILL, pad=PAD, pad_vel=STILL, prev=None):
    return step_reward(pos, vel, pad, pad_vel, pad_half_size_m=HALF, previous_distance_m=prev, dt_s=DT)


def test_far_from_the_pad_is_the_constant_gamma_penalty() -> None:
    for pos in [(3.0, 0.0, 1.0), (0.0, 0.0, 3.0), (-2.5, 1.0, 0.6)]:
        t = reward(pos)
        assert t.case == "far"
        assert t.reward == pytest.approx(math.tanh(P.gamma))


def test_far_penalty_joins_the_attractive_potential_continuously_at_2_m() -> None:
    inside = reward((0.0, 0.0, 0.5 + 1.999), prev=1.999)
    outside = reward((0.0, 0.0, 0.5 + 2.001))
    assert inside.case == "approach" and outside.case == "far"
    assert inside.reward == pytest.approx(outside.reward, abs=0.01)


def test_approach_pays_the_attractive_potential_and_closing_in() -> None:
    hover = reward((0.6, 0.0, 1.3), prev=1.0)          # R = 1 m, not moving closer
    assert hover.case == "approach"
    assert hover.potential == pytest.approx(0.5 * P.zeta_per_m2 * 1.0)
    assert hover.reward == pytest.approx(math.tanh(-0.5))
    closing = reward((0.6, 0.0, 1.3), vel=(-0.6, 0.0, -0.8), prev=1.0 + 1.0 * DT)  # closing at 1 m/s
    assert closing.closing_mps == pytest.approx(1.0)
    assert closing.reward == pytest.approx(math.tanh(P.alpha_s_per_m * 1.0 - 0.5))
    receding = reward((0.6, 0.0, 1.3), prev=1.0 - 0.5 * DT)
    assert receding.reward < hover.reward < closing.reward


def test_nearer_is_better_at_equal_speed() -> None:
    values = [reward((0.0, 0.0, 0.5 + h), prev=h).reward for h in (1.8, 1.2, 0.6, 0.2, 0.05)]
    assert values == sorted(values)


def test_at_the_target_only_the_potential_and_speed_count() -> None:
    t = reward((0.03, 0.0, 0.54))
    assert t.case == "target"
    assert t.distance_m == pytest.approx(0.05)
    assert t.reward == pytest.approx(math.tanh(-0.5 * 0.05 ** 2))
    assert t.reward > reward((0.0, 0.0, 0.7), prev=0.2).reward


def test_beside_and_below_the_pad_top_costs_beta() -> None:
    beside = reward((0.4, 0.0, 0.55), prev=0.4)         # outside the top face, level with it
    assert beside.case == "below"
    assert beside.reward == pytest.approx(math.tanh(-beside.potential - P.beta))
    under = reward((0.0, 0.6, 0.2), prev=0.67)          # below the pad top, off to the side
    assert under.case == "below"
    # the same distance above the pad is an ordinary approach, and pays better
    above = reward((0.0, 0.0, 0.5 + beside.distance_m), prev=beside.distance_m)
    assert above.case == "approach" and above.reward > beside.reward


def test_low_over_the_pad_top_is_not_the_below_penalty() -> None:
    over = reward((0.2, 0.0, 0.55), prev=0.2)           # 5 cm above the face, inside its edges
    assert over.case == "approach"


def test_excess_relative_speed_is_penalised_and_pad_motion_is_relative() -> None:
    slow = reward((0.0, 0.0, 0.55), vel=(0.0, 0.0, -0.2))
    fast = reward((0.0, 0.0, 0.55), vel=(0.0, 0.0, -1.5))
    assert slow.speed_term == 0.0
    assert fast.speed_term == pytest.approx(-(1.5 - (P.v_allow0_mps + P.v_allow_per_m * 0.05)))
    assert fast.reward < slow.reward
    # moving with a 0.46 m/s pad is free; standing still while it moves away is not
    along = reward((0.0, 0.0, 0.55), vel=(0.46, 0.0, 0.0), pad_vel=(0.46, 0.0, 0.0))
    assert along.speed_term == 0.0
    left_behind = reward((0.0, 0.0, 0.55), vel=STILL, pad_vel=(0.46, 0.46, 0.0))
    assert left_behind.speed_term < 0.0


def test_rewards_stay_in_minus_one_one_per_step() -> None:
    for pos in [(0, 0, 0.5), (1, 1, 0.0), (0.2, 0.1, 2.0), (1.9, 0, 0.5)]:
        for vel in [STILL, (3, -3, 2)]:
            assert -1.0 <= reward(pos, vel, prev=0.0).reward <= 1.0


def test_terminal_rewards_pay_landing_by_precision_and_punish_failure() -> None:
    by_precision = [terminal_reward("landed", precision_m=r, pad_half_size_m=HALF)
                    for r in (0.0, 0.05, 0.10, 0.15, HALF)]
    assert by_precision[0] == P.landed_bonus
    assert by_precision == sorted(by_precision, reverse=True)
    # steep where it matters: 5 cm better between 0.05 and 0.10 m is worth more than 10 reward
    assert by_precision[1] - by_precision[2] > 10.0
    assert by_precision[-1] > P.landed_bonus_min > 0.0
    linear = RewardParams(landed_bonus=50.0, landing_bonus_shape="linear")
    assert terminal_reward("landed", precision_m=HALF, pad_half_size_m=HALF, params=linear) == pytest.approx(25.0)
    assert terminal_reward("failed", pad_half_size_m=HALF) == -P.failure_penalty
    assert terminal_reward("timeout", pad_half_size_m=HALF) == 0.0
    # crashing must never be a cheaper way out than hovering far away for a discount horizon
    from lander_hil.policy.train import default_hyperparameters

    for algo in ("ppo", "sac", "td3"):
        assert P.failure_penalty >= 1.0 / (1.0 - default_hyperparameters(algo, 4)["gamma"])


def test_bad_input_names_the_problem() -> None:
    with pytest.raises(ValueError, match="drone_position_m.*non-finite"):
        reward((float("nan"), 0.0, 1.0))
    with pytest.raises(ValueError, match="3 components"):
        reward((0.0, 1.0))
    with pytest.raises(ValueError, match="dt_s"):
        step_reward((0, 0, 1), STILL, PAD, STILL, pad_half_size_m=HALF, previous_distance_m=None, dt_s=0.0)
    with pytest.raises(ValueError, match="unknown episode outcome"):
        terminal_reward("crashed", pad_half_size_m=HALF)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="precision"):
        terminal_reward("landed", pad_half_size_m=HALF)


TRACK = RewardParams(track_weight=0.5)


def tracked(pos, vel=STILL, pad_vel=STILL, params=TRACK):
    return step_reward(pos, vel, PAD, pad_vel, pad_half_size_m=HALF, previous_distance_m=None, dt_s=DT,
                       params=params)


def test_tracking_price_is_off_unless_asked_for() -> None:
    """Runs and recipes written before the term existed train on the same reward."""
    state = ((0.03, 0.0, 0.6), (0.2, 0.0, -0.3))
    assert reward(*state).tracking_term == 0.0
    assert tracked(*state, params=RewardParams()).reward == pytest.approx(reward(*state).reward)


def test_tracking_price_grows_towards_touchdown_from_nothing_at_the_band_top() -> None:
    """No step at the band's top (a policy must not learn to hover above it); full weight at the pad."""
    off = (0.03, 0.0)
    at_top = tracked((*off, 0.5 + TRACK.track_height_m + 1e-6))
    just_in = tracked((*off, 0.5 + TRACK.track_height_m - 1e-3))
    low = tracked((*off, 0.5 + 0.02))
    assert at_top.tracking_term == 0.0
    assert just_in.tracking_term == pytest.approx(0.0, abs=1e-3)
    ramp = 1.0 - 0.02 / TRACK.track_height_m
    assert low.tracking_term == pytest.approx(-0.5 * ramp * 0.03 / TRACK.track_scale_m)
    assert low.reward == pytest.approx(math.tanh(-low.potential + low.tracking_term))


def test_tracking_price_is_for_moving_with_the_pad_not_for_moving() -> None:
    """Flying with a moving pad, centred, costs nothing; hanging still above it costs by its speed."""
    over = (0.0, 0.0, 0.6)
    with_pad = tracked(over, vel=(0.4, 0.0, -0.2), pad_vel=(0.4, 0.0, 0.0))
    still = tracked(over, vel=(0.0, 0.0, -0.2), pad_vel=(0.4, 0.0, 0.0))
    assert with_pad.tracking_term == 0.0
    ramp = 1.0 - 0.1 / TRACK.track_height_m
    assert still.tracking_term == pytest.approx(-0.5 * ramp * 0.4 / TRACK.track_speed_scale_mps)
    assert still.reward < with_pad.reward
    centred = tracked((0.0, 0.0, 0.55)).reward
    assert centred > tracked((0.01, 0.0, 0.55)).reward > tracked((0.04, 0.0, 0.55)).reward


def test_tracking_price_is_not_added_beside_the_pad() -> None:
    """Beside and below the pad top the 'below' case's own penalty applies, not the tracking price."""
    t = tracked((HALF + 0.1, 0.0, 0.52))
    assert t.case == "below" and t.tracking_term == 0.0


def test_bad_tracking_constants_name_the_field() -> None:
    with pytest.raises(ValueError, match="track_weight"):
        RewardParams(track_weight=-1.0)
    with pytest.raises(ValueError, match="track_height_m"):
        RewardParams(track_height_m=0.0)


def test_time_cost_charges_every_step_by_its_length_and_is_off_by_default() -> None:
    """A policy paid for landing sooner loses time_cost_per_s x dt every step, in every case."""
    timed = RewardParams(time_cost_per_s=5.0)
    for pos in [(3.0, 0.0, 1.0), (0.6, 0.0, 1.3), (0.03, 0.0, 0.54), (HALF + 0.1, 0.0, 0.52)]:
        plain = reward(pos, prev=1.0)
        charged = step_reward(pos, STILL, PAD, STILL, pad_half_size_m=HALF, previous_distance_m=1.0, dt_s=DT,
                              params=timed)
        assert charged.case == plain.case
        assert charged.reward == pytest.approx(plain.reward - 5.0 * DT)
    assert RewardParams().time_cost_per_s == 0.0
    with pytest.raises(ValueError, match="time_cost_per_s"):
        RewardParams(time_cost_per_s=float("nan"))


def test_a_hard_touchdown_costs_the_landing_bonus_by_its_speed_above_the_allowance() -> None:
    priced = RewardParams(touchdown_speed_cost_per_mps=100.0, touchdown_speed_allow_mps=0.3)
    full = terminal_reward("landed", precision_m=0.01, pad_half_size_m=HALF, params=priced)   # speed unknown
    at = {v: terminal_reward("landed", precision_m=0.01, pad_half_size_m=HALF, params=priced, touchdown_speed_mps=v)
          for v in (0.1, 0.3, 0.5, 0.8)}
    assert at[0.1] == at[0.3] == pytest.approx(full)                  # a soft arrival pays in full
    assert at[0.5] == pytest.approx(full - 20.0) and at[0.8] == pytest.approx(full - 50.0)
    # off by default: the recipes that never set it train exactly as before
    assert terminal_reward("landed", precision_m=0.01, pad_half_size_m=HALF, touchdown_speed_mps=1.5) \
        == pytest.approx(terminal_reward("landed", precision_m=0.01, pad_half_size_m=HALF))
    # a failure costs its penalty whatever the arrival
    assert terminal_reward("failed", pad_half_size_m=HALF, params=priced, touchdown_speed_mps=1.0) == -priced.failure_penalty
    with pytest.raises(ValueError, match="touchdown_speed_cost_per_mps"):
        RewardParams(touchdown_speed_cost_per_mps=-1.0)
    with pytest.raises(ValueError, match="touchdown speed"):
        terminal_reward("landed", precision_m=0.01, pad_half_size_m=HALF, params=priced, touchdown_speed_mps=math.nan)


def test_late_braking_prices_descent_over_the_glide_slope_only() -> None:
    """Fast down high up is free; the same speed near the pad costs by its excess over the slope."""
    brake = RewardParams(brake_cost_per_m=1000.0, brake_allow_mps=0.1, brake_allow_per_s=4.0)
    pad_top = PAD[2]

    def at(height_m: float, descent_mps: float, pad_vz: float = 0.0) -> float:
        pos = (0.0, 0.0, pad_top + height_m)
        vel, pad_vel = (0.0, 0.0, pad_vz - descent_mps), (0.0, 0.0, pad_vz)
        priced = step_reward(pos, vel, PAD, pad_vel, pad_half_size_m=HALF, previous_distance_m=None, dt_s=DT,
                             params=brake)
        plain = step_reward(pos, vel, PAD, pad_vel, pad_half_size_m=HALF, previous_distance_m=None, dt_s=DT)
        assert priced.reward == pytest.approx(plain.reward + priced.braking_term)
        return priced.braking_term

    assert at(0.2, 0.45) == 0.0                   # above the slope: 0.1 + 4 x 0.2 = 0.9 m/s allowed
    assert at(0.05, 0.2) == 0.0                   # braked: 0.3 allowed there
    assert at(0.05, 0.45) == pytest.approx(-1000.0 * 0.15 * DT)
    assert at(0.02, 0.45) == pytest.approx(-1000.0 * 0.27 * DT)
    assert at(0.02, -0.3) == 0.0                  # climbing is never priced
    assert at(0.02, 0.45, pad_vz=0.5) == pytest.approx(-1000.0 * 0.27 * DT)   # relative to a rising pad
    assert at(-0.02, 1.0) == 0.0                  # below the pad's level: the 'below' case's business
    assert RewardParams().brake_cost_per_m == 0.0
    off = step_reward((0.0, 0.0, pad_top + 0.02), (0.0, 0.0, -0.45), PAD, STILL, pad_half_size_m=HALF,
                      previous_distance_m=None, dt_s=DT)
    assert off.braking_term == 0.0
    with pytest.raises(ValueError, match="brake_cost_per_m"):
        RewardParams(brake_cost_per_m=-1.0)


def test_late_braking_price_is_paid_only_by_drones_with_little_thrust_to_spare() -> None:
    """Weighted by the hover thrust fraction, the nominal drone's descent is free and a heavy, weak
    drone's pays in full; between the two the weight ramps; off (both 0) every drone pays."""
    weighted = RewardParams(brake_cost_per_m=1000.0, brake_free_hover_fraction=0.53, brake_full_hover_fraction=0.60)
    assert weighted.brake_weight(0.45) == 0.0           # the nominal CF2 (weight / full thrust)
    assert weighted.brake_weight(0.669) == 1.0          # 35 % heavier, 10 % weaker
    assert weighted.brake_weight(0.565) == pytest.approx(0.5)
    assert RewardParams(brake_cost_per_m=1000.0).brake_weight(0.2) == 1.0
    pos, vel = (0.0, 0.0, PAD[2] + 0.02), (0.0, 0.0, -0.45)

    def braking(weight: float) -> float:
        return step_reward(pos, vel, PAD, STILL, pad_half_size_m=HALF, previous_distance_m=None, dt_s=DT,
                           params=weighted, brake_weight=weight).braking_term

    assert braking(1.0) == pytest.approx(-1000.0 * 0.27 * DT)
    assert braking(0.5) == pytest.approx(-500.0 * 0.27 * DT)
    assert braking(0.0) == 0.0
    with pytest.raises(ValueError, match="brake_weight"):
        braking(1.5)
    with pytest.raises(ValueError, match="brake_free_hover_fraction"):
        RewardParams(brake_free_hover_fraction=0.6, brake_full_hover_fraction=0.5)
    with pytest.raises(ValueError, match="hover thrust fraction"):
        weighted.brake_weight(math.nan)
