"""What `lander-hil fly` tells the person at the bench at the end, from a real dry run."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from fly_harness import fly

pytestmark = pytest.mark.slow


def test_ctrl_c_over_the_pad_is_an_operator_abort_not_a_landing(tmp_path: Path) -> None:
    """Ctrl-C when the drone is already over the pad: it comes down on the pad, but the operator
    stopped the flight, so neither the outcome nor the exit code may say success."""
    sent = []

    def on_event(ev, proc, meta):  # noqa: ANN001, ANN202
        if not sent and ev["kind"] == "state" and ev["data"]["new"] == "descend":
            sent.append(ev)
            proc.send_signal(signal.SIGINT)

    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker", on_event=on_event)
    assert sent and "operator_land" in run.kinds() and "motor_cut" in run.kinds()
    summary = run.log.summary
    assert run.rc == 130, run.output[-3000:]
    assert summary["operator_abort"] is True and summary["outcome"].startswith("operator abort")
    assert summary["landing"]["success"] is False
    assert "landing: success False" in run.output and "operator abort" in run.output
    assert "success True" not in run.output
