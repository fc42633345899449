"""`lander-hil fly` refuses a drone whose own state forbids a takeover, against `lander-hil sim`.

The faults come the way a lab makes them, against one simulated Crazyflie process: a second `fly`
while a first one flies, a colleague's cflib script that left the drone hovering on the high-level
commander, an emergency stop, `stabilizer.stop = 1` set with `lander-hil params apply`, and a crash
(a bad manual setpoint flips the drone), and a drone put down on its back (`lander-hil sim
--upside-down`).  In each case the refused `fly` exits 1 with the reason,
sends no parameters and resets no estimator, and a drone in the air stays in the air.
"""

from __future__ import annotations

import asyncio
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fly_harness import REPO, fly, write_flight
from lander_hil.recording.flight_log import read_flight_log

pytestmark = pytest.mark.slow
TESTS = Path(__file__).resolve().parent


class LabSim:
    """`lander-hil sim` as a process on free loopback ports, its output collected."""

    def __init__(self, *, extpose_only: bool, upside_down: bool = False) -> None:
        cmd = [sys.executable, "-m", "lander_hil", "sim", "--flight", "spl", "--port", "0",
               "--vrpn-port", "0", *(["--extpose-only"] if extpose_only else []),
               *(["--upside-down"] if upside_down else [])]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     cwd=REPO)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        crtp = self.wait_for(r"Crazyflie\s*:\s*(udp://\S+)", 90)
        vrpn = self.wait_for(r"VRPN mocap:\s*(vrpn://\S+)", 10)
        self.uri, self.mocap = crtp.group(1), vrpn.group(1)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, pattern: str, timeout_s: float, after: int = 0) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.lines[after:]:
                if m := re.search(pattern, line):
                    return m
            time.sleep(0.05)
        raise AssertionError(f"simulator never said {pattern!r}:\n" + "\n".join(self.lines[-20:]))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture()
def lab():  # noqa: ANN201
    sims: list[LabSim] = []

    def start(extpose_only: bool = False, upside_down: bool = False) -> LabSim:
        sims.append(LabSim(extpose_only=extpose_only, upside_down=upside_down))
        return sims[-1]
    yield start
    for s in sims:
        s.stop()
        print("lander-hil sim said:\n" + "\n".join(s.lines[-40:]))   # shown when a test fails


def _user_script(sim: LabSim, action: str, *, kill_when_ready: bool = False) -> None:
    """Run tests/cf_user_script.py ACTION against the simulator until the drone is in that state."""
    mark = len(sim.lines)
    proc = subprocess.Popen([sys.executable, str(TESTS / "cf_user_script.py"), sim.uri, action],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    try:
        assert proc.stdout is not None
        out = []
        deadline = time.monotonic() + 60
        for line in proc.stdout:
            out.append(line)
            if line.strip() == "ready" or time.monotonic() > deadline:
                break
        assert out and out[-1].strip() == "ready", "".join(out)
        if kill_when_ready:
            proc.kill()                        # the script dies: nobody commands the drone now
        proc.wait(20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    sim.wait_for(r"disconnected", 10, after=mark)   # the simulator serves the next ground station


def _fly_against(sim: LabSim, tmp: Path, *args: str, timeout_s: float = 90.0):  # noqa: ANN202
    tmp.mkdir(parents=True, exist_ok=True)
    return fly(tmp, "--flight", "spl", "--controller", "tracker", "--uri", sim.uri, "--mocap", sim.mocap,
               *args, dry_run=False, timeout_s=timeout_s)


def _assert_refused_untouched(run, *reasons: str) -> None:  # noqa: ANN001
    assert run.rc == 1, run.output[-3000:]
    kinds = run.kinds()
    refused = run.first("drone_refused")
    for reason in reasons:
        assert reason in refused["reason"], refused
        assert reason in run.output
    assert "params_applied" not in kinds and "estimator_converged" not in kinds
    assert "preflight_ok" not in kinds and not run.log.rows("setpoint")
    assert run.first("preflight_failed")["data"]["stage"] == "drone_state"
    assert run.log.summary["outcome"].startswith("not flown: the drone refused")


async def _drone_height_m(mocap_uri: str) -> float:
    from lander_hil.mocap import open_mocap

    async with open_mocap(mocap_uri, ["cf1"]) as source:
        async for sample in source:
            if sample.body == "cf1":
                return sample.pose.position[2]
    raise AssertionError("no drone pose")


def test_second_fly_is_refused_while_the_first_flies_and_lands(lab, tmp_path: Path) -> None:
    sim = lab(extpose_only=True)
    # a slow final descent keeps the first flight in the air while the second one starts
    slow = write_flight(tmp_path, "slow", episode_s=30, controller={"tracker": {"descent_speed_mps": 0.03}})
    second: dict[str, object] = {}

    def start_second(ev, proc, meta):  # noqa: ANN001, ANN202
        if ev["kind"] == "link_up" and not second:
            logs = tmp_path / "second" / "logs"
            out = open(tmp_path / "second-output.txt", "w")
            second["t0"] = time.monotonic()
            second["proc"] = subprocess.Popen(
                [sys.executable, "-m", "lander_hil", "fly", "--flight", "spl", "--controller", "tracker",
                 "--uri", sim.uri, "--mocap", sim.mocap, "--connect-timeout", "3", "--log-dir", str(logs)],
                stdout=out, stderr=subprocess.STDOUT, cwd=REPO)
            second["out"] = out

    (tmp_path / "first").mkdir()
    first = fly(tmp_path / "first", "--flight", str(slow), "--controller", "tracker", "--uri", sim.uri,
                "--mocap", sim.mocap, dry_run=False, on_event=start_second, timeout_s=120)
    proc = second["proc"]
    assert isinstance(proc, subprocess.Popen)
    try:
        rc2 = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
        second["out"].close()  # type: ignore[union-attr]
    out2 = (tmp_path / "second-output.txt").read_text()
    # the first flew on undisturbed and came down under its own control (on a loaded machine its
    # safety layer may land it early: mocap frames late, controller over budget; never the second)
    assert first.rc in (0, 1) and "motor_cut" in first.kinds(), first.output[-3000:]
    assert not first.log.summary["link_lost"] and not first.log.summary["emergency_stop"]
    assert first.kinds().count("params_applied") == 1 and "drone_refused" not in first.kinds()
    # the second got no answer from the drone, said why, and never configured it
    assert rc2 == 1, out2[-3000:]
    assert "never answered within 3 s" in out2 and "another ground station" in out2
    logs2 = next((tmp_path / "second" / "logs").iterdir())
    log2 = read_flight_log(logs2)
    assert "params_applied" not in log2.event_kinds() and log2.summary["outcome"].startswith("not flown")
    assert any("refused" in line and "one ground station at a time" in line for line in sim.lines)


def test_a_drone_left_hovering_by_another_script_is_not_taken_over(lab, tmp_path: Path) -> None:
    sim = lab()           # the simulated mocap feeds the drone's estimator: it hovers on its own
    _user_script(sim, "hover", kill_when_ready=True)
    run = _fly_against(sim, tmp_path)
    _assert_refused_untouched(run, "already flying")
    # letting go sent nothing that touches the motors: the drone is still up there
    assert asyncio.run(asyncio.wait_for(_drone_height_m(sim.mocap), 10)) > 0.4


@pytest.mark.parametrize("fault", ["estop", "stabilizer_stop", "crash", "upside_down"])
def test_a_locked_crashed_or_tumbled_drone_is_refused_before_anything_is_sent(lab, tmp_path: Path,
                                                                              fault: str) -> None:
    sim = lab(upside_down=fault == "upside_down")
    if fault == "upside_down":          # someone put it down on its back
        reasons: tuple[str, ...] = ("tumbled",)
    elif fault == "stabilizer_stop":
        stop = tmp_path / "stop.yaml"
        stop.write_text("params:\n  stabilizer.stop: 1\n")
        mark = len(sim.lines)
        done = subprocess.run([sys.executable, "-m", "lander_hil", "params", "apply", str(stop), "--uri", sim.uri],
                              capture_output=True, text=True, cwd=REPO, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr
        sim.wait_for(r"disconnected", 10, after=mark)
        reasons = ("stabilizer.stop is 1", "locked")
    elif fault == "estop":
        _user_script(sim, "estop")
        reasons = ("locked",)
    else:
        _user_script(sim, "crash")
        reasons = ("crash",)
    run = _fly_against(sim, tmp_path)
    _assert_refused_untouched(run, *reasons)


def test_a_takeoff_that_never_leaves_the_ground_stops_the_motors_and_the_log_says_what_flew(tmp_path: Path) -> None:
    import hashlib

    import yaml

    from lander_hil.policy.model_file import SHIPPED_MODEL_PATH, metadata_of

    # a parameter set whose height controller has no gain: the drone cannot climb
    params = yaml.safe_load((REPO / "firmware_params" / "mocap_pid_kalman.yaml").read_text())
    params["params"].update({"posCtlPid.zKp": 0.0, "posCtlPid.zKi": 0.0})
    bad = tmp_path / "no_height_gain.yaml"
    bad.write_text(yaml.safe_dump(params))
    run = fly(tmp_path, "--flight", "spl", "--policy", str(SHIPPED_MODEL_PATH), "--params", str(bad))
    assert run.rc == 1, run.output[-3000:]
    failed, ok = run.first("takeoff_failed"), run.first("preflight_ok")
    assert failed["t"] - ok["t"] == pytest.approx(3.0, abs=0.3)          # safety.liftoff_timeout_s
    assert failed["data"]["risen_m"] < 0.1 and "motors off" in failed["reason"]
    assert all(r["stop"] for r in run.log.rows("setpoint") if r["t"] > failed["t"] + 0.02)
    assert run.log.summary["outcome"] == "takeoff failed: never left the ground"
    assert "takeoff failed" in run.output

    # meta.json says which policy flew, with which params, from which flight file, on which code
    meta = run.log.meta
    sha = lambda p: hashlib.sha256(Path(p).read_bytes()).hexdigest()  # noqa: E731
    assert meta["policy"]["sha256"] == sha(SHIPPED_MODEL_PATH)
    assert meta["policy"]["metadata"] == dict(metadata_of(SHIPPED_MODEL_PATH))
    assert {"command", "seed", "steps"} <= set(meta["policy"]["metadata"]["training"])
    assert meta["flight_file"]["sha256"] == sha(REPO / "flights" / "spl.yaml")
    assert meta["flight_config"]["safety"]["liftoff_timeout_s"] == 3.0      # the file as validated
    assert meta["params_file"] == {"path": str(bad.resolve()), "sha256": sha(bad), "values": params["params"]}
    applied = meta["firmware_params_applied"]
    assert set(applied["read_back"]) == set(params["params"]) and float(applied["read_back"]["posCtlPid.zKp"]) == 0.0
    software = meta["software"]
    assert software["version"] and software["git_commit"] and len(software["git_commit"]) == 40
