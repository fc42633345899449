"""One loop: the gymnasium env and eval fly the same lockstep loop, so a seed is a trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from lander_hil.config.flight import load_flight
from lander_hil.core.controllers import PolicyController
from lander_hil.evaluation.runner import episode_seed, run_episode_in_rig
from lander_hil.policy.env import EnvConfig, LanderEnv
from lander_hil.policy.model_file import load_policy
from lander_hil.sim.rig import SimRig

TRACE_ARRAYS = ("t", "drone_position", "drone_velocity", "drone_orientation", "pad_position", "pad_velocity",
                "motors_cut", "on_pad_contact")


def _env_config_for(meta, scenario: str) -> EnvConfig:  # noqa: ANN001
    """The env as the file's contract says it flies: rate, scale, action filter and pad lead."""
    lead = meta.pad_feedforward
    return EnvConfig(scenarios=(scenario,), randomise=False, action_scale_m=meta.action_scale_m,
                     policy_rate_hz=meta.control_rate_hz, action_filter_tau_s=meta.action_filter_tau_s,
                     **({"pad_feedforward_gain_s2": lead.gain_s2, "pad_feedforward_window_s": lead.window_s,
                         "pad_feedforward_max_accel_mps2": lead.max_accel_mps2} if lead else {}))


@pytest.mark.parametrize("name", ["shipped", "ppo-s6"])    # with a filter and a pad lead, and without
@pytest.mark.parametrize("scenario", ["spl", "lmpl"])
def test_same_seed_same_trajectory_through_eval_and_through_the_env(name, scenario):
    policy = load_policy(name)
    meta = policy.metadata
    flight = load_flight(scenario)
    seed = episode_seed(1, scenario, 0)

    # the env, randomisation off (no start manoeuvre), the shipped policy choosing every action
    env = LanderEnv(_env_config_for(meta, scenario), flights=[flight])
    try:
        obs, _ = env.reset(seed=0, options={"scenario": scenario, "episode_seed": seed})
        done, info = False, {}
        while not done:
            obs, _, term, trunc, info = env.step(policy.act(obs))
            done = term or trunc
        assert term and info["is_success"], info      # a whole episode, to the motor cut and settling
        env_trace = env.episode_trace()
    finally:
        env.close()

    # eval's runner: the same flight and seed, PolicyController on the same policy, no assurance
    rig = SimRig(flight, seed, airborne_start=True)
    try:
        run = run_episode_in_rig(rig, flight, PolicyController(policy))
    finally:
        rig.close()
    eval_trace = run.trace

    assert len(env_trace.t) == len(eval_trace.t) > 100
    for name in TRACE_ARRAYS:                            # bit for bit
        np.testing.assert_array_equal(getattr(env_trace, name), getattr(eval_trace, name), err_msg=name)
    assert env_trace.mission_start == eval_trace.mission_start
    assert env_trace.events == eval_trace.events
    assert run.outcome == "landed on the pad"


def test_the_env_feeds_the_drones_battery_to_the_pilot():
    # as eval does (evaluation/lockstep.py): a reading on the first tick and every TELEMETRY_EVERY after
    env = LanderEnv(EnvConfig(scenarios=("spl",), randomise=False))
    try:
        env.reset(seed=0)
        assert env.pilot.battery.last_v is not None and 3.0 < env.pilot.battery.last_v < 4.3
    finally:
        env.close()


def test_the_simulated_drone_port_reports_the_battery_at_10_hz_and_takes_the_emergency_stop():
    from lander_hil.types import PositionSetpoint
    from lander_hil.evaluation.lockstep import TELEMETRY_EVERY, LockstepDrone

    flight = load_flight("spl")
    with SimRig(flight, 3, airborne_start=True) as rig:
        port = LockstepDrone(rig)
        got = [port.telemetry(0.01 * i) for i in range(2 * TELEMETRY_EVERY + 1)]
        assert [i for i, tel in enumerate(got) if tel is not None] == [0, TELEMETRY_EVERY, 2 * TELEMETRY_EVERY]
        assert got[0].battery_v == rig.firmware.log_value("pm.vbat")
        assert got[0].supervisor_info == rig.firmware.supervisor_info()
        port.send_setpoint(rig.t, PositionSetpoint(0.0, 0.0, 1.0))
        rig.advance(0.05)
        assert not rig.firmware.locked and not rig.firmware.motors_cut
        port.send_emergency_stop(rig.t)
        rig.advance(0.05)
        assert rig.firmware.locked and rig.firmware.motors_cut


def test_an_emergency_stop_in_lockstep_reaches_the_firmware_and_the_trace():
    from lander_hil.core.pilot import EMERGENCY_STOP_OUTCOME, Pilot
    from lander_hil.core.controllers import TrackerController
    from lander_hil.evaluation.lockstep import LockstepLoop

    flight = load_flight("spl")
    with SimRig(flight, 5, airborne_start=True) as rig:
        pilot = Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=True)
        loop = LockstepLoop(rig, pilot)
        loop.run(1.0)
        assert not rig.firmware.locked and not loop.motors_off
        stopped_at = rig.t
        pilot.emergency_stop(stopped_at, "operator: second Ctrl-C")
        loop.run(stopped_at + 5.0)
        assert rig.firmware.locked and rig.firmware.motors_cut
        assert pilot.state.finished and pilot.outcome == EMERGENCY_STOP_OUTCOME
        tr = loop.trace()
        assert not tr.motors_cut[tr.t <= stopped_at].any() and tr.motors_cut[tr.t > stopped_at].all()
        # the drone's supervisor reports itself locked (10 Hz telemetry): the Pilot confirms the stop
        kinds = [e.kind for e in pilot.events]
        assert "emergency_stop_confirmed" in kinds and "emergency_stop_unconfirmed" not in kinds
