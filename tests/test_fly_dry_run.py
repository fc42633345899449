"""`lander-hil fly --dry-run`: the very service a real flight runs, against the simulator over
CRTP (cflib, udp://) and VRPN on loopback, in real time.  SPL and LMPL must land with the tracker;
an exported policy file must load, fly and be judged."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fly_harness import fly, write_flight
from lander_hil.recording.viewer import read_recording

pytestmark = pytest.mark.slow


def _assert_landed(run) -> None:  # noqa: ANN001
    assert run.rc == 0, run.output[-3000:]
    s = run.log.summary
    assert s["outcome"] == "landed on the pad" and s["landing"]["success"] is True, s
    assert s["landing"]["precision_m"] < 0.25  # inside the pad's top face


def test_spl_with_the_tracker_lands_and_leaves_a_complete_log_and_recording(tmp_path: Path) -> None:
    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker")
    _assert_landed(run)
    # the mission went through every stage, in order (a mocap hold on a loaded machine aside)
    assert run.states_without_mocap_holds() == ["takeoff", "approach", "descend", "touchdown", "done"]
    kinds = run.kinds()
    for needed in ("mocap_up", "link_up", "params_applied", "estimator_converged", "preflight_ok", "motor_cut"):
        assert needed in kinds
    assert kinds.index("estimator_converged") < kinds.index("preflight_ok")
    log = run.log
    # nothing was sent before the estimator converged: the first setpoint comes after preflight
    assert log.rows("setpoint")[0]["t"] >= run.first("preflight_ok")["t"]
    assert log.rows("setpoint")[-1]["stop"] == 1
    drone_rows = log.column("mocap", "t", where={"body": "cf1"})
    assert len(drone_rows) > 300 and len(log.rows("observation")) > 300
    assert any(r["name"] == "battery_v" for r in log.rows("telemetry"))
    # the end prints the eval metrics and the timing figures
    assert "landing: success True" in run.output and "mocap->setpoint latency p50" in run.output
    assert log.summary["timing"]["ticks"] > 300
    # the default recording in the log folder holds the scene and the decisions
    rec = read_recording(log.folder / "flight.rrd")
    texts = [r["TextLog:text"] for r in rec["events"]]
    assert any(t.startswith("motor_cut") for t in texts)
    assert rec["world/drone"] and rec["world/pad"] and rec["series/timing/latency_ms"]


def test_lmpl_moving_pad_with_the_tracker_lands(tmp_path: Path) -> None:
    run = fly(tmp_path, "--flight", "lmpl", "--controller", "tracker", "--seed", "1")
    _assert_landed(run)
    # the pad really moved (LMPL: 0.2-0.46 m/s with reversals): its path at 10 Hz is long
    xs = run.log.column("mocap", "x", where={"body": "pad"})[::10]
    ys = run.log.column("mocap", "y", where={"body": "pad"})[::10]
    path_m = sum(math.hypot(x1 - x0, y1 - y0) for x0, y0, x1, y1 in zip(xs, ys, xs[1:], ys[1:]))
    assert path_m > 0.1 * run.log.summary["landing"]["time_to_land_s"], path_m


def test_an_exported_policy_file_loads_flies_and_is_judged(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from lander_hil.policy.model_file import PolicyMetadata, TrainingInfo, save_policy
    from lander_hil.policy.network import PolicyNetwork

    torch.manual_seed(0)
    model = save_policy(PolicyNetwork(), tmp_path / "untrained.pt",
                        PolicyMetadata(action_scale_m=0.1, control_rate_hz=25.0,
                                       training=TrainingInfo(algorithm="none", command="test: untrained",
                                                             seed=0, steps=0)))
    flight = write_flight(tmp_path, "policy_short", episode_s=3.0)
    rrd = tmp_path / "policy.rrd"
    run = fly(tmp_path, "--flight", str(flight), "--policy", str(model), "--rrd", str(rrd))
    assert run.rc in (0, 1), run.output[-3000:]
    log = run.log
    assert log.meta["controller"] == f"policy {model}"
    landing = log.summary["landing"]
    assert isinstance(landing["success"], bool) and landing["outcome"], landing
    actions = log.rows("action")
    assert len(actions) > 50 and all(-1.0 <= r["a0"] <= 1.0 for r in actions)
    # the policy's whole input, once per 25 Hz decision, recomputes the logged actions with the file
    from lander_hil.policy.model_file import load_policy

    given = log.rows("policy_input")
    steps = sorted(b["t"] - a["t"] for a, b in zip(given, given[1:]))
    assert len(given) > 5 and 0.03 < steps[len(steps) // 2] < 0.05, steps   # at its 25 Hz, not every tick
    policy = load_policy(model)
    decided = {round(r["t"], 6): r for r in actions}
    for row in given[:20]:
        recomputed = policy.act([row[n] for n in policy.metadata.observation_layout])
        logged = decided[round(row["t"], 6)]
        assert [logged["a0"], logged["a1"], logged["a2"]] == pytest.approx(list(recomputed), abs=1e-5)
    assert "takeoff" in run.states() and run.states()[-1] in ("done", "aborted")
    assert rrd.is_file() and read_recording(rrd)["series/action"]


def test_a_policy_that_observes_the_firmware_thrust_gets_it_over_the_radio_and_lands(tmp_path: Path) -> None:
    """Format 6 through the service a real flight runs: the link logs stabilizer.thrust with its motor
    block (cflib, udp://), the Pilot hands it to the controller, and the logged policy input carries
    it: a hovering Crazyflie's share of full thrust."""
    pytest.importorskip("torch")
    from test_thrust_input import _thrust_twin

    model = _thrust_twin(tmp_path)          # the shipped file, with a thrust input it ignores
    run = fly(tmp_path, "--flight", "spl", "--policy", str(model))
    _assert_landed(run)
    given = run.log.rows("policy_input")
    thrust = [(r["thrust"] + 1.0) / 2.0 for r in given]        # the entry is 2 f - 1
    assert len(thrust) > 20 and all(0.3 < x < 0.95 for x in thrust), thrust[:10]
    # the raw command the drone logged (0-65535, 0 on the ground), in the flight log's telemetry too
    raw = [r["value"] for r in run.log.rows("telemetry") if r["name"] == "thrust"]
    flying = sorted(v for v in raw if v > 0)
    assert len(flying) > 20 and 0.4 * 65535 < flying[len(flying) // 2] < 0.8 * 65535, raw[:10]   # hover, mostly
