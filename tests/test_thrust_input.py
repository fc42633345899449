"""The firmware's thrust as a policy input (policy file format 6): the drone reports its collective
thrust command, the controller low-passes it into the policy's last input, and nothing else moves.

A drone with little thrust to spare hovers at a larger fraction of full thrust and saturates when
it brakes; a memoryless policy cannot see that in its state (docs/robustness/failure-mechanisms.md).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from crtp_harness import FakeFirmware, FakeRig, SimThread
from lander_hil.core.assurance import AssuredController
from lander_hil.core.controllers import (THRUST_STALE_S, ControllerError, PolicyController, ThrustFilter,
                                         TrackerController, wants_firmware_thrust)
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.core.observation import (OBSERVATION_LAYOUT, OFFSET_OBSERVATION_LAYOUT, THRUST_FILTER_TAU_S,
                                         THRUST_FULL_SCALE, policy_input_bounds, policy_input_layout,
                                         policy_input_structure, with_thrust)
from lander_hil.types import IDENTITY_QUAT, Vec3

Z3 = Vec3(0.0, 0.0, 0.0)
THRUST_LAYOUT_15 = OBSERVATION_LAYOUT + ("thrust",)


def _drone(t: float, thrust: tuple[float, float] | None, z: float = 1.0) -> DroneEstimate:
    pos = Vec3(0.0, 0.0, z)
    return DroneEstimate(t, pos, IDENTITY_QUAT, Z3, Z3, t, True, pos, thrust)


def _pad(t: float) -> PadEstimate:
    pos = Vec3(0.0, 0.0, 0.5)
    return PadEstimate(t, pos, IDENTITY_QUAT, Z3, Z3, t, True, pos)


class _Recorder:
    def __init__(self, layout: tuple[str, ...]) -> None:
        self.metadata = SimpleNamespace(action_scale_m=0.1, control_rate_hz=100.0, observation_layout=list(layout))
        self.inputs: list[np.ndarray] = []

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.inputs.append(np.asarray(obs))
        return np.zeros(3)


# ---------------------------------------------------------------------------------------- layout
def test_the_thrust_ends_each_frame_and_its_layouts_are_known() -> None:
    assert policy_input_layout(False, 1, True) == THRUST_LAYOUT_15
    assert policy_input_layout(True, 1, True) == OFFSET_OBSERVATION_LAYOUT + ("thrust",)
    three = policy_input_layout(True, 3, True)
    assert len(three) == 3 * 19 and three[19 - 1] == "thrust" and three[-1] == "thrust@t-2"
    for offset in (False, True):
        for thrust in (False, True):
            for frames in (1, 3):
                assert policy_input_structure(policy_input_layout(offset, frames, thrust)) == (offset, frames, thrust)
    assert policy_input_bounds(THRUST_LAYOUT_15)[-1] == 1.0
    with pytest.raises(ValueError, match="thrust"):       # the error names what this build produces
        policy_input_structure(OBSERVATION_LAYOUT + ("thrust", "thrust"))


def test_the_thrust_entry_spans_no_thrust_to_full_thrust_as_minus_one_to_one_and_a_nan_is_refused() -> None:
    frame = np.zeros(15, dtype=np.float32)
    assert with_thrust(frame, 0.62)[-1] == pytest.approx(0.24)
    assert with_thrust(frame, 1.3)[-1] == 1.0 and with_thrust(frame, -0.2)[-1] == -1.0
    with pytest.raises(ValueError, match="thrust"):
        with_thrust(frame, math.nan)


# ------------------------------------------------------------------------------------ controller
def test_the_filter_takes_the_first_report_as_it_is_then_low_passes_by_receipt_time() -> None:
    f = ThrustFilter()
    assert f.observe((0.0, 0.6)) == 0.6
    assert f.observe((0.0, 0.9)) == 0.6                   # the same report again: nothing new
    assert f.observe((-0.05, 0.1)) == 0.6                 # nor an older one (out of order)
    for k in range(1, 21):                                 # a step to 0.9, reported at 100 Hz for 0.2 s
        f.observe((k * 0.01, 0.9))
    assert f.value == pytest.approx(0.6 + 0.3 * (1.0 - math.exp(-0.2 / THRUST_FILTER_TAU_S)), abs=1e-9)


def test_a_thrust_policy_is_given_the_filtered_thrust_and_a_plain_one_is_not() -> None:
    thrusty = _Recorder(THRUST_LAYOUT_15)
    ctl = PolicyController(thrusty)
    assert ctl.observes_thrust and ctl.input_layout == THRUST_LAYOUT_15
    for k in range(30):
        t = k * 0.01
        ctl.command(t, _drone(t, (t, 0.55 if k < 10 else 0.85)), _pad(t))
    got = [(float(x[-1]) + 1.0) / 2.0 for x in thrusty.inputs]     # back to the fraction of full thrust
    assert len(thrusty.inputs[0]) == 16 and got[0] == pytest.approx(0.55)
    assert got[9] == pytest.approx(0.55) and 0.55 < got[12] < got[20] < got[29] < 0.85   # rising, low-passed
    expected = ThrustFilter()
    for k in range(30):
        expected.observe((k * 0.01, 0.55 if k < 10 else 0.85))
    assert got[29] == pytest.approx(expected.value, abs=1e-6)
    plain = _Recorder(OBSERVATION_LAYOUT)
    PolicyController(plain).command(0.0, _drone(0.0, (0.0, 0.6)), _pad(0.0))
    assert len(plain.inputs[0]) == 15


def test_no_thrust_report_or_a_stale_one_is_a_controller_error_not_a_guess() -> None:
    ctl = PolicyController(_Recorder(THRUST_LAYOUT_15))
    with pytest.raises(ControllerError, match="stabilizer.thrust"):
        ctl.command(0.0, _drone(0.0, None), _pad(0.0))
    ctl.reset()
    late = 1.0 + THRUST_STALE_S + 0.05
    with pytest.raises(ControllerError, match="s old"):
        ctl.command(late, _drone(late, (1.0, 0.6)), _pad(late))


def test_who_wants_the_thrust_reported() -> None:
    from lander_hil.config.flight import AssuranceConfig

    thrusty = PolicyController(_Recorder(THRUST_LAYOUT_15))
    assert wants_firmware_thrust(thrusty)
    assured = AssuredController(thrusty, TrackerController(), AssuranceConfig(enabled=True), pad_half_size_m=0.25)
    assert wants_firmware_thrust(assured)                 # through runtime assurance too
    assert not wants_firmware_thrust(PolicyController(_Recorder(OBSERVATION_LAYOUT)))
    assert not wants_firmware_thrust(TrackerController())


# ------------------------------------------------------------------------------- the sim's drone
def test_the_lockstep_drone_reports_the_thrust_every_tick_one_tick_late() -> None:
    from lander_hil.evaluation.lockstep import TELEMETRY_EVERY, LockstepDrone

    fw = SimpleNamespace(values=[30000.0, 45000.0, 60000.0], supervisor_info=lambda: 0)
    seen = iter(fw.values)
    current = {"v": None}

    def log_value(name: str) -> float:
        if name == "stabilizer.thrust":
            current["v"] = next(seen)
            return current["v"]
        return 4.0
    fw.log_value = log_value
    port = LockstepDrone(SimpleNamespace(firmware=fw), report_thrust=True)
    reports = [port.telemetry(t) for t in (0.0, 0.01, 0.02)]
    assert [r.thrust for r in reports] == [(0.0, 30000.0 / THRUST_FULL_SCALE), (0.01, 30000.0 / THRUST_FULL_SCALE),
                                           (0.02, 45000.0 / THRUST_FULL_SCALE)]
    quiet = LockstepDrone(SimpleNamespace(firmware=SimpleNamespace(log_value=lambda n: 4.0, supervisor_info=lambda: 0)))
    ticks = [quiet.telemetry(k * 0.01) for k in range(TELEMETRY_EVERY)]
    assert ticks[0] is not None and ticks[0].thrust is None and all(t is None for t in ticks[1:])


def _thrust_twin(tmp_path: Path, thrust_weight: float = 0.0) -> Path:
    """The shipped file with one more input, the thrust, whose first-layer column is `thrust_weight`."""
    import dataclasses

    import torch

    from lander_hil.policy.model_file import SHIPPED_MODEL_PATH, load_policy, save_policy
    from lander_hil.policy.network import PolicyNetwork

    shipped = load_policy(SHIPPED_MODEL_PATH)
    meta = shipped.metadata
    src = torch.jit.load(str(SHIPPED_MODEL_PATH), map_location="cpu")
    params = list(src.parameters())
    net = PolicyNetwork(hidden_sizes=meta.hidden_sizes, observation_size=16, output_bound=meta.output_bound)
    with torch.no_grad():
        for i, lin in enumerate(net.linear_layers()):
            w, b = params[2 * i], params[2 * i + 1]
            if i == 0:
                lin.weight.zero_()
                lin.weight[:, :15] = w
                lin.weight[:, 15] = thrust_weight
            else:
                lin.weight.copy_(w)
            lin.bias.copy_(b)
    layout = THRUST_LAYOUT_15
    twin = dataclasses.replace(meta, observation_layout=layout, thrust_filter_tau_s=THRUST_FILTER_TAU_S,
                               observation_bounds=tuple(float(x) for x in policy_input_bounds(layout)))
    return save_policy(net, tmp_path / "thrust.pt", twin)


def test_a_thrust_file_that_ignores_its_thrust_flies_the_shipped_files_episode(tmp_path: Path) -> None:
    """The whole lockstep path (the drone's report, the Pilot, the estimate, the filter, the file):
    with a zero thrust column the format-6 file flies the shipped file's episode, so the plumbing
    itself moves nothing; with a large one the same episode is flown differently."""
    from lander_hil.commands.eval import load_scenarios
    from lander_hil.controller_spec import ControllerSpec
    from lander_hil.core.assurance import with_assurance
    from lander_hil.evaluation.runner import EpisodeTask, run_episode_task
    from lander_hil.policy.model_file import SHIPPED_MODEL_PATH, load_policy

    twin = _thrust_twin(tmp_path)
    assert load_policy(twin).metadata.format_version == 6
    flight = with_assurance(load_scenarios("cmpl")["cmpl"], "off")

    def fly(policy: Path) -> dict:
        return run_episode_task(EpisodeTask("cmpl", 1, 7, flight, ControllerSpec("policy", str(policy)),
                                            keep_trajectory=False))["result"]

    shipped, same = fly(SHIPPED_MODEL_PATH), fly(twin)
    # the same flight; not to the last digit, as a 16-wide first layer sums its float32 terms in
    # another order (~1e-7 of an action)
    assert shipped["success"] and same["success"] and same["outcome"] == shipped["outcome"]
    assert same["time_to_land_s"] == shipped["time_to_land_s"]
    assert same["precision_m"] == pytest.approx(shipped["precision_m"], abs=1e-5)
    assert same["touchdown_speed_mps"] == pytest.approx(shipped["touchdown_speed_mps"], abs=1e-4)
    other = fly(_thrust_twin(tmp_path / "w", thrust_weight=2.0))
    assert other["precision_m"] != shipped["precision_m"]


def test_a_thrust_file_states_its_filter_and_a_format_5_one_that_declares_the_thrust_is_refused(tmp_path: Path) -> None:
    import dataclasses

    from lander_hil.policy.model_file import PolicyFileError, check_compatible, load_policy

    meta = load_policy(_thrust_twin(tmp_path)).metadata
    assert meta.thrust_filter_tau_s == THRUST_FILTER_TAU_S
    with pytest.raises(PolicyFileError, match="format 6"):
        check_compatible(dataclasses.replace(meta, format_version=5))
    with pytest.raises(PolicyFileError, match="thrust_filter_tau_s"):      # what it was trained with, unstated
        check_compatible(dataclasses.replace(meta, thrust_filter_tau_s=None))
    with pytest.raises(PolicyFileError, match="observes no thrust"):
        check_compatible(dataclasses.replace(meta, observation_layout=OBSERVATION_LAYOUT,
                                             observation_bounds=tuple(float(x) for x in policy_input_bounds(OBSERVATION_LAYOUT))))


def test_the_controller_low_passes_the_thrust_with_the_files_own_time_constant() -> None:
    slow = _Recorder(THRUST_LAYOUT_15)
    slow.metadata.thrust_filter_tau_s = 2.0
    ctl = PolicyController(slow)
    assert ctl.thrust_filter_tau_s == 2.0
    for k in range(21):
        ctl.command(k * 0.01, _drone(k * 0.01, (k * 0.01, 0.6 if k == 0 else 0.9)), _pad(k * 0.01))
    got = (float(slow.inputs[-1][-1]) + 1.0) / 2.0
    assert got == pytest.approx(0.6 + 0.3 * (1.0 - math.exp(-0.2 / 2.0)), abs=1e-6)
    assert PolicyController(_Recorder(THRUST_LAYOUT_15)).thrust_filter_tau_s == THRUST_FILTER_TAU_S


# ---------------------------------------------------------------------------------- the real link
class _ThrustFirmware(FakeFirmware):
    LOG_VARIABLES = {**FakeFirmware.LOG_VARIABLES, "stabilizer.thrust": "float"}

    def __init__(self) -> None:
        super().__init__()
        self.values["stabilizer.thrust"] = 39321.0            # 0.6 of full scale


def _run(coro, timeout_s: float = 20.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_the_link_logs_the_thrust_with_the_motor_block_and_the_port_reports_it() -> None:
    from lander_hil.link import CrazyflieLink
    from lander_hil.service.link_port import CflibDronePort

    async def go(uri: str):
        link = CrazyflieLink(uri)
        link.require_thrust()
        await link.connect(timeout_s=5.0)
        try:
            await asyncio.sleep(0.4)
            motors = link.drain_motor_samples()
            return link.telemetry.thrust, CflibDronePort(link).telemetry(0.0).thrust, motors
        finally:
            await link.close()
    with SimThread(FakeRig(_ThrustFirmware())) as sim:
        raw, reported, motors = _run(go(sim.uri))
    assert raw == pytest.approx(39321.0)
    assert reported is not None and reported[1] == pytest.approx(0.6, abs=1e-4)
    assert len(motors) >= 10 and motors[-1].m4 == 65535     # the motor block is whole with the thrust in it


def test_a_drone_that_logs_no_thrust_is_refused_at_connect_by_name() -> None:
    from lander_hil.link import CrazyflieLink, LinkError

    async def go(uri: str):
        link = CrazyflieLink(uri)
        link.require_thrust()
        await link.connect(timeout_s=5.0)
    with SimThread(FakeRig(FakeFirmware())) as sim:
        with pytest.raises(LinkError, match="logs no stabilizer.thrust"):
            _run(go(sim.uri))
    with pytest.raises(LinkError, match="motor log block"):
        CrazyflieLink("udp://127.0.0.1:1", motor_period_ms=None).require_thrust()
