"""A flight log that cannot be written never stops the control loop: the flight goes on and lands.

The faults come the way a lab gets them, into a real `lander-hil fly --dry-run` process: a file-size
limit set before it starts (`ulimit -f`), the disk filling up in the air (the same limit lowered on
the running process with prlimit(2): every further write fails, as on a full disk), and the log
folder taken away in the air (a pulled USB stick; replacing the folder with a file fails even for
root, where chmod would not).
"""

from __future__ import annotations

import os
import resource
import signal
from pathlib import Path

import pytest

from fly_harness import fly

pytestmark = pytest.mark.slow

#: `ulimit -f 100` (1 KiB blocks): the fast streams (mocap, estimate, the rerun file) outgrow it in a
#: few seconds of an SPL flight, the small ones (events, summary) never do.
FILE_LIMIT_BYTES = 100 * 1024


def _ulimit_f() -> None:
    """In the child: what `ulimit -f 100` does in a shell (Python ignores SIGXFSZ: writes get EFBIG)."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT_BYTES, FILE_LIMIT_BYTES))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def _once_in(state: str, action):  # noqa: ANN001, ANN202
    done: list[dict] = []

    def hook(ev, proc, meta):  # noqa: ANN001, ANN202
        if not done and ev["kind"] == "state" and ev["data"]["new"] == state:
            done.append(ev)
            action(proc, meta)
    return hook


def _landed_under_control(run) -> None:  # noqa: ANN001
    assert run.rc == 0, run.output[-3000:]
    assert "flight: landed on the pad" in run.output
    assert "Traceback" not in run.output and "service_error" not in run.output


def test_a_file_size_limit_switches_streams_off_and_the_flight_lands(tmp_path: Path) -> None:
    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker", preexec_fn=_ulimit_f)
    _landed_under_control(run)
    failed = [e for e in run.log.events if e["kind"] == "log_sink_failed"]
    sinks = {e["data"]["sink"] for e in failed}
    assert "mocap.csv" in sinks, run.kinds()
    assert all(e["data"]["reason"] == "File too large" for e in failed)
    assert "flight log: mocap.csv cannot be written (File too large)" in run.output   # stderr
    # the events after the failure are still written, and the summary too
    assert run.log.events.index(failed[0]) < run.kinds().index("motor_cut")
    assert run.log.complete and run.log.summary["outcome"] == "landed on the pad"
    assert "mocap.csv" in run.log.summary["log_failures"]
    assert all(p.stat().st_size <= FILE_LIMIT_BYTES for p in run.log.folder.iterdir())
    # what was written before the limit reads back: the mocap stream up to the failure
    assert run.log.rows("mocap") and run.log.rows("mocap")[-1]["t"] < failed[0]["t"] + 0.5


def test_the_disk_filling_up_in_the_air_does_not_stop_the_landing(tmp_path: Path) -> None:
    def disk_full(proc, meta):  # noqa: ANN001, ANN202
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, (1, 1))   # no file may grow any more

    # its output goes to a pipe, as to a terminal: the full disk does not hold the bench's console
    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker", on_event=_once_in("approach", disk_full),
              output_pipe=True)
    _landed_under_control(run)
    assert "flight log: events.jsonl cannot be written (File too large)" in run.output
    assert "summary.json cannot be written (File too large)" in run.output
    assert run.log is not None and not run.log.complete        # no summary, but readable up to the fault
    assert "approach" in run.states()


def test_the_log_folder_taken_away_in_the_air_does_not_stop_the_landing(tmp_path: Path) -> None:
    moved: list[Path] = []

    def pull_the_stick(proc, meta):  # noqa: ANN001, ANN202
        folder = next(p for p in (tmp_path / "logs").iterdir() if p.is_dir())
        os.rename(folder, folder.with_name(folder.name + ".pulled"))
        folder.write_text("not a folder any more\n")   # unwritable as a folder, for root too
        moved.append(folder.with_name(folder.name + ".pulled"))

    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker",
              on_event=_once_in("approach", pull_the_stick))
    assert moved
    _landed_under_control(run)
    assert "summary.json cannot be written" in run.output
