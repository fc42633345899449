"""A slow or hanging controller cannot freeze the ground station: the deadline, in real dry runs.

The controllers fail the way a lab's do: a TorchScript policy that loops for ever inside torch
after some calls (no Python signal handler can run in that thread), a Python controller that
turns 45 ms slow, a policy file too slow for the budget.  Ctrl-C and SIGTERM are sent while the
policy is hung.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fault_controllers import write_policy_file
from fly_harness import REPO, fly, write_flight

pytestmark = pytest.mark.slow
TESTS = Path(__file__).resolve().parent
#: Policy calls in the air before the hanging policy hangs (25 Hz: 0.8 s after it takes over).
CALLS_BEFORE_HANG = 20


def _hanging_policy(tmp: Path) -> Path:
    """A policy file that hangs on its CALLS_BEFORE_HANG-th call in the air (after the loader's probes)."""
    from lander_hil.config.flight import load_flight
    from lander_hil.policy.model_file import load_policy

    probe = write_policy_file(tmp / "count.pt")
    budget = load_flight("spl").controller_budget_s    # as `fly` loads it: checks and timed probes
    loader_calls = load_policy(probe, inference_budget_s=budget)._module.calls
    return write_policy_file(tmp / "hangs.pt", hang_after_calls=loader_calls + CALLS_BEFORE_HANG)


def test_a_policy_that_hangs_inside_torch_is_landed_without_it(tmp_path: Path) -> None:
    model = _hanging_policy(tmp_path)
    started = time.monotonic()
    run = fly(tmp_path, "--flight", "spl", "--policy", str(model), timeout_s=90)
    kinds = run.kinds()
    overrun, hung = run.first("controller_overrun"), run.first("controller_hung")
    assert "policy did not answer within its 5.0 ms budget" in overrun["reason"]
    assert "policy has not answered for" in hung["reason"] and "landing without it" in hung["reason"]
    assert "has not answered for 0.5" in hung["reason"]                # safety.controller_fault_hold_s
    assert overrun["t"] < hung["t"] and kinds.index("controller_hung") < kinds.index("motor_cut")
    assert "landing_safe" in run.states()
    # the loop never stopped while the policy hung: ticks kept coming (its figures were logged
    # every few ms from the hang to the motor cut), (nearly) every tick ran, the log is complete
    cut_t = run.first("motor_cut")["t"]
    ticks = [r["t"] for r in run.log.rows("timing") if overrun["t"] <= r["t"] <= cut_t]
    assert ticks and max(b - a for a, b in zip(ticks, ticks[1:])) < 0.25
    timing = run.log.summary["timing"]
    assert timing["missed_cycles"] < 0.25 * timing["ticks"]   # a shared 2-core CI box: the hung graph spins
    assert run.log.summary["timing"]["controller_stuck_at_end"] is True
    assert "the controller never returned from its last call" in run.output
    assert run.rc in (0, 1) and time.monotonic() - started < 60     # and the process did end


def test_sigterm_and_ctrl_c_work_while_the_policy_is_hung(tmp_path: Path) -> None:
    model = _hanging_policy(tmp_path)
    # hold a hung controller for 10 s before landing without it: the signals come meanwhile
    flight = write_flight(tmp_path, "patient", safety={"controller_fault_hold_s": 10.0})
    sent: list[str] = []

    def signals(ev, proc, meta):  # noqa: ANN001, ANN202
        if ev["kind"] == "controller_overrun" and not sent:
            sent.append("TERM")
            proc.send_signal(signal.SIGTERM)
        elif ev["kind"] == "operator_land" and sent == ["TERM"]:
            sent.append("INT")
            proc.send_signal(signal.SIGINT)

    run = fly(tmp_path, "--flight", str(flight), "--policy", str(model), on_event=signals, timeout_s=90)
    assert sent == ["TERM", "INT"], run.output[-3000:]
    kinds = run.kinds()
    assert kinds.index("controller_overrun") < kinds.index("operator_land") < kinds.index("emergency_stop")
    assert "controller_hung" not in kinds                 # the signals, not the timeout, ended it
    assert run.rc == 1 and run.log.complete
    assert run.log.summary["emergency_stop"] is True


def test_a_45_ms_controller_is_held_then_landed_without_it(tmp_path: Path) -> None:
    run = fly(tmp_path, "--flight", "spl", "--controller", "fault_controllers:slow", extra_path=TESTS)
    overrun, land = run.first("controller_overrun"), run.first("controller_overruns")
    assert "tracker did not answer within its 5.0 ms budget" in overrun["reason"]
    assert "overran its 5.0 ms budget 5 times" in land["reason"]
    assert land["t"] - overrun["t"] < 0.5
    assert run.kinds().index("controller_overruns") < run.kinds().index("motor_cut")
    # the slow calls never held the loop: no false mocap-stale holds from then on, (nearly) every tick ran
    assert not [e for e in run.log.events if e["kind"] == "mocap_stale_hold" and e["t"] >= overrun["t"]]
    timing = run.log.summary["timing"]
    assert timing["missed_cycles"] < 0.25 * timing["ticks"] and timing["controller_overruns"] >= 5


def test_a_policy_file_too_slow_for_the_budget_is_refused_before_flight(tmp_path: Path) -> None:
    model = write_policy_file(tmp_path / "slow.pt", busy_matmuls=10)    # ~30 ms of CPU a call here
    flight = write_flight(tmp_path, "tight", safety={"controller_budget_s": 0.001})
    proc = subprocess.run([sys.executable, "-m", "lander_hil", "fly", "--dry-run", "--flight", str(flight),
                           "--policy", str(model), "--log-dir", str(tmp_path / "logs")],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "ms of CPU per inference (p99 of" in lines[0]
    assert "over the controller budget of 1.0 ms" in lines[0]
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())   # nothing flown
