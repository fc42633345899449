"""The training env: a valid gymnasium env that runs the same control core as eval and flight."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lander_hil.core.observation import OBSERVATION_BOUNDS
from lander_hil.policy.env import EnvConfig, LanderEnv


@pytest.fixture
def env():
    e = LanderEnv()
    yield e
    e.close()


def _go_to_pad_and_descend(obs: np.ndarray, scale: float) -> np.ndarray:
    """A crude scripted pilot for a static pad: line up, then descend."""
    raw = obs * OBSERVATION_BOUNDS
    d = raw[9:12]
    target = np.array([d[0], d[1], d[2] + 0.02 if np.hypot(d[0], d[1]) < 0.08 else d[2] + 0.4])
    return np.clip(target / scale, -1.0, 1.0)


def test_passes_gymnasium_env_checker(env: LanderEnv) -> None:
    check_env(env, skip_render_check=True)


def test_agent_sees_exactly_the_observation_the_policy_controller_builds(env: LanderEnv) -> None:
    obs, _ = env.reset(seed=3)
    for _ in range(30):
        calls = env._slot.calls
        nxt, _, term, trunc, _ = env.step(env.action_space.sample())
        assert env._slot.calls == calls + 1          # one policy decision per env step
        np.testing.assert_array_equal(env._slot.last_observation, obs)
        obs = nxt
        if term or trunc:
            break


def test_an_env_that_observes_the_setpoint_offset_hands_the_agent_the_filters_state() -> None:
    """Format 3: 18 inputs, the last three the offset the controller is flying (action units), and
    still exactly what the PolicyController gives its policy."""
    env = LanderEnv(EnvConfig(observe_setpoint_offset=True, action_filter_tau_s=0.15, scenarios=("lmpl",)))
    try:
        assert env.observation_space.shape == (18,)
        check_env(env, skip_render_check=True)
        obs, _ = env.reset(seed=4)
        np.testing.assert_array_equal(obs[15:], 0.0)             # no action yet: no offset
        for k in range(12):
            action = np.array([1.0, -1.0, 0.0]) * (1 if k % 2 else -1)
            nxt, _, term, trunc, _ = env.step(action)
            np.testing.assert_array_equal(env._slot.last_observation, obs)
            if k == 0:   # the first action is flown as it is
                np.testing.assert_allclose(nxt[15:], action, atol=1e-6)
            else:        # later ones are filtered: the offset lags behind the action, never overshoots
                assert 0.0 < abs(nxt[15]) < 1.0 and nxt[15] * action[0] > obs[15] * action[0]
            obs = nxt
            assert not (term or trunc)
    finally:
        env.close()


def test_setpoint_is_estimated_position_plus_scaled_action(env: LanderEnv) -> None:
    env.reset(seed=5)
    drone = env.pilot.estimator.drone_estimate(env._t)
    env.step(np.array([1.0, -1.0, 0.5], dtype=np.float32))
    sp = env.pilot.controller._held
    scale = env.config.action_scale_m
    assert sp.x == pytest.approx(drone.position[0] + scale, abs=1e-3)
    assert sp.y == pytest.approx(drone.position[1] - scale, abs=1e-3)
    assert sp.z == pytest.approx(drone.position[2] + 0.5 * scale, abs=1e-3)


def test_a_scripted_landing_on_the_static_pad_is_judged_a_success() -> None:
    env = LanderEnv(EnvConfig(scenarios=("spl",)))
    try:
        obs, _ = env.reset(seed=1)
        total, done, info = 0.0, False, {}
        while not done:
            obs, r, term, trunc, info = env.step(_go_to_pad_and_descend(obs, env.config.action_scale_m))
            total += r
            done = term or trunc
        assert term and info["is_success"], info
        assert 0.0 <= info["precision_m"] < 0.1
        assert info["time_s"] < 20.0
        assert total > 0.0          # the landing bonus outweighs the approach
    finally:
        env.close()


def test_hovering_in_place_runs_into_the_20_s_time_cap(env: LanderEnv) -> None:
    env.reset(seed=2, options={"scenario": "spl"})
    steps, done = 0, False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(3, dtype=np.float32))
        steps += 1
        done = term or trunc
    assert trunc and not term and not info["is_success"]
    assert steps == pytest.approx(20.0 * env.config.policy_rate_hz, abs=2)


def test_flying_into_the_floor_fails_with_the_penalty(env: LanderEnv) -> None:
    env.reset(seed=4, options={"scenario": "spl"})
    done = False
    while not done:
        _, r, term, trunc, info = env.step(np.array([1.0, 1.0, -1.0], dtype=np.float32))  # away and down
        done = term or trunc
    assert term and not info["is_success"]
    assert r < -50


def test_same_seed_same_episode_and_randomisation_varies_it() -> None:
    a, b = LanderEnv(), LanderEnv()
    try:
        oa, ia = a.reset(seed=11)
        ob, ib = b.reset(seed=11)
        np.testing.assert_array_equal(oa, ob)
        assert ia == ib
        for _ in range(20):
            act = np.array([0.3, -0.2, -0.1], dtype=np.float32)
            np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])
        _, other = a.reset(seed=12)
        assert (other["mass_factor"], other["kf_factor"]) != (ia["mass_factor"], ia["kf_factor"])
        assert 0.9 <= ia["mass_factor"] <= 1.1 and 0.95 <= ia["kf_factor"] <= 1.05
        scenarios = {a.reset(seed=s)[1]["scenario"] for s in range(40)}
        assert scenarios == {"spl", "lmpl", "cmpl", "ctl"}
    finally:
        a.close()
        b.close()


def test_bad_actions_and_configs_are_refused(env: LanderEnv) -> None:
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 values"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="scenarios"):
        EnvConfig(scenarios=("moon",))
    with pytest.raises(ValueError, match="must divide"):
        LanderEnv(EnvConfig(policy_rate_hz=30.0))


def test_the_time_cap_truncates_before_the_pilots_own_time_cap_landing(env: LanderEnv) -> None:
    # seed 12 (cmpl) reaches the cap at a mission time a hair over 20 s (float sums of 10 ms
    # ticks), where the Pilot would start its time-cap landing in that very tick: the episode is
    # truncated (the time ran out), not failed by the safety layer
    env.reset(seed=12)
    rng = np.random.default_rng(12)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 3).astype(np.float32))
        done = term or trunc
    assert trunc and not term, info
    assert info["time_s"] >= 20.0 and "timeout" not in [e.kind for e in env.pilot.events]
