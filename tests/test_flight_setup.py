"""Flight set-up as a state machine: stages in one order, each failure named by its stage, nothing flown."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

from lander_hil.types import Pose, Vec3
from lander_hil.lab.vrpn_server import VrpnServer
from lander_hil.recording.flight_log import read_flight_log
from lander_hil.service.flight_setup import TRANSITIONS, SetupStage


def test_the_stages_go_forward_one_by_one_and_any_unfinished_one_may_fail() -> None:
    order, stage = [], SetupStage.MOCAP
    while stage is not SetupStage.READY:
        order.append(stage.value)
        forward = TRANSITIONS[stage] - {SetupStage.FAILED}
        assert len(forward) == 1 and SetupStage.FAILED in TRANSITIONS[stage], stage
        (stage,) = forward
    assert order == ["mocap", "link", "drone_state", "params", "estimator", "drone_state_again"]
    assert TRANSITIONS[SetupStage.READY] == TRANSITIONS[SetupStage.FAILED] == frozenset()


def _port_with_nobody_listening() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_drone_that_does_not_answer_fails_the_link_stage_and_nothing_is_sent(tmp_path: Path) -> None:
    """Mocap is up, the Crazyflie is off (nobody answers on its udp:// port)."""
    from lander_hil.config.flight import load_flight
    from lander_hil.core.controllers import TrackerController
    from lander_hil.service.flight import FlightPlan, FlightService

    flight = load_flight("spl")

    def bodies() -> dict[str, Pose]:
        return {"cf1": Pose(0.0, Vec3(0.0, 0.0, 0.05)), "pad": Pose(0.0, Vec3(1.0, 0.0, 0.5))}

    async def main():  # noqa: ANN202
        async with VrpnServer(bodies, port=0, rate_hz=100.0) as server:
            plan = FlightPlan(flight=flight, controller=TrackerController(flight.controller.tracker),
                              controller_label="tracker", uri=f"udp://127.0.0.1:{_port_with_nobody_listening()}",
                              params={"stabilizer.estimator": 2}, mocap_uri=f"vrpn://127.0.0.1:{server.port}",
                              log_dir=tmp_path / "log", connect_timeout_s=1.0, use_viewer=False)
            service = FlightService(plan, say=lambda line: None)
            return service, await service.run()

    service, report = asyncio.run(main())
    assert service.setup.stage is SetupStage.FAILED and service.setup.failed_stage() == "link"
    assert report.exit_code == 1 and report.outcome.startswith("not flown: cannot connect to the Crazyflie")
    log = read_flight_log(tmp_path / "log")
    failed = [e for e in log.events if e["kind"] == "preflight_failed"]
    assert len(failed) == 1 and failed[0]["data"]["stage"] == "link"
    assert "mocap_up" in log.event_kinds() and "link_up" not in log.event_kinds()
    assert not log.rows("setpoint") and "params_applied" not in log.event_kinds()
    assert log.summary["outcome"] == report.outcome
