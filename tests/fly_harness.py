"""Runs `lander-hil fly --dry-run` as a user would (a subprocess), watching its flight log live.

Shared by test_fly_dry_run.py, test_fly_safety.py and test_fly_inputs.py.  Each flight starts its
own simulator on free loopback ports, so flights never collide.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import yaml

from lander_hil.recording.flight_log import FlightLog, read_flight_log

REPO = Path(__file__).resolve().parents[1]


@dataclass
class FlyRun:
    rc: int
    output: str
    log: FlightLog | None

    def kinds(self) -> list[str]:
        return self.log.event_kinds() if self.log else []

    def states(self) -> list[str]:
        """Mission states entered, in order."""
        return [e["data"]["new"] for e in (self.log.events if self.log else []) if e["kind"] == "state"]

    def states_without_mocap_holds(self) -> list[str]:
        """`states()` with each mocap hold taken out - after checking that it was one: a real-time
        run on a starved machine (CI beside other work) can see the drone's poses late; the Pilot
        then holds, logged with the pose's age, and goes back to the state it interrupted."""
        events = self.log.events if self.log else []
        out: list[str] = []
        for i, e in enumerate(events):
            if e["kind"] != "state" or e["data"]["old"] == "hold_mocap":
                continue  # a hold's return to the state it interrupted is checked with the hold
            if e["data"]["new"] != "hold_mocap":
                out.append(e["data"]["new"])
                continue
            stale = [x for x in events[:i] if x["kind"] == "mocap_stale_hold"]
            assert stale and stale[-1]["t"] == e["t"], f"a mocap hold without a stale pose: {e}"
            back = next((x for x in events[i + 1:] if x["kind"] == "state"), None)
            assert back is not None and back["data"]["new"] == e["data"]["old"], \
                f"the hold did not go back to {e['data']['old']}: {e} then {back}"
        return out

    def first(self, kind: str) -> dict[str, Any]:
        assert self.log is not None
        for e in self.log.events:
            if e["kind"] == kind:
                return e
        raise AssertionError(f"no {kind!r} event; events: {self.kinds()}\n{self.output[-3000:]}")


def write_flight(tmp: Path, name: str = "test", base: str = "spl", **sections: Any) -> Path:
    """A flight file: the shipped `base` scenario with `sections` merged in (one level deep)."""
    doc = yaml.safe_load((REPO / "flights" / f"{base}.yaml").read_text())
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(doc.get(key), dict):
            doc[key] = {**doc[key], **value}
        else:
            doc[key] = value
    doc["name"] = name
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _events(folder: Path, seen: int) -> tuple[list[dict[str, Any]], int]:
    p = folder / "events.jsonl"
    if not p.is_file():
        return [], seen
    lines = p.read_text().splitlines()
    out = []
    for line in lines[seen:]:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break
        seen += 1
    return out, seen


def fly(tmp: Path, *args: str, timeout_s: float = 120.0, extra_path: Path | None = None,
        on_event: Callable[[dict[str, Any], subprocess.Popen, dict[str, Any]], None] | None = None,
        preexec_fn: Callable[[], None] | None = None, output_pipe: bool = False,
        dry_run: bool = True) -> FlyRun:
    """Run `lander-hil fly --dry-run ARGS --log-dir tmp/logs`; `on_event(event, proc, meta)` sees every event.

    `preexec_fn` runs in the child before it starts (e.g. a file-size limit, as `ulimit -f` sets);
    `output_pipe`: the child writes its output into a pipe (copied to the file here), so a fault
    that stops it writing files does not silence it (a terminal).
    `dry_run=False`: no --dry-run (give --uri and --mocap, e.g. of a `lander-hil sim` process)."""
    logs = tmp / "logs"
    cmd = [sys.executable, "-m", "lander_hil", "fly", *(["--dry-run"] if dry_run else []),
           "--log-dir", str(logs), *args]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if extra_path is not None:  # e.g. tests/ for --controller fault_controllers:raising
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(extra_path), env.get("PYTHONPATH", "")) if p)
    out_path = tmp / "fly-output.txt"
    with open(out_path, "w") as out:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if output_pipe else out, stderr=subprocess.STDOUT,
                                cwd=REPO, env=env, preexec_fn=preexec_fn)
        copier = None
        if output_pipe:
            def copy() -> None:
                for chunk in iter(lambda: proc.stdout.read1(1 << 16), b""):  # type: ignore[union-attr]
                    out.write(chunk.decode("utf-8", "replace"))
                    out.flush()
            copier = threading.Thread(target=copy, daemon=True)
            copier.start()
        folder: Path | None = None
        seen = 0
        meta: dict[str, Any] = {}
        deadline = time.monotonic() + timeout_s
        try:
            while proc.poll() is None:
                if time.monotonic() > deadline:
                    proc.send_signal(signal.SIGINT)
                    time.sleep(0.5)
                    proc.send_signal(signal.SIGINT)
                    proc.wait(10)
                    raise AssertionError(f"fly did not finish within {timeout_s} s:\n{out_path.read_text()[-3000:]}")
                if folder is None and logs.is_dir():
                    found = [p for p in logs.iterdir() if (p / "meta.json").is_file()]
                    if found:
                        try:
                            meta = json.loads((found[0] / "meta.json").read_text())
                            folder = found[0]
                        except (json.JSONDecodeError, OSError):
                            pass   # caught while it is being written: read it on the next round
                if folder is not None and on_event is not None:
                    new, seen = _events(folder, seen)
                    for ev in new:
                        on_event(ev, proc, meta)
                time.sleep(0.05)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            if copier is not None:
                copier.join(10)
            sim_pid = meta.get("sim_pid")
            if sim_pid:  # never leave a simulator behind, whatever happened
                try:
                    os.kill(sim_pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
    output = out_path.read_text()
    if folder is None and logs.is_dir():
        found = [p for p in logs.iterdir() if (p / "meta.json").is_file()]
        folder = found[0] if found else None
    return FlyRun(proc.returncode, output, read_flight_log(folder) if folder and folder.is_dir() else None)
