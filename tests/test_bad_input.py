"""Bad input from the command line is one line on stderr, exit 2, no traceback, and nothing sent.

Each case runs the real `lander-hil` in a subprocess, as a user would, against a "drone" and a
"mocap" that are loopback sockets recording anything that reaches them.  The subprocesses run a
few at a time (module fixture) so the file costs seconds, not a minute.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: A 600-byte "billion laughs": nine levels of nine aliases, 9**8 strings once expanded.
ALIAS_BOMB = "a: &a [" + ",".join(['"lol"'] * 9) + "]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [" + ",".join([f"*{chr(97 + i)}"] * 9) + "]\n" for i in range(8)
) + "scenario: *i\n"


@dataclass(frozen=True)
class Case:
    """argv with {flight}, {params}, {uri}, {mocap} filled in; the file contents; what stderr must say."""

    argv: tuple[str, ...]
    expected: str
    flight: bytes = b"scenario: spl\n"
    params: bytes = b"params:\n  posCtlPid.xKp: 2.0\n"


FLY = ("fly", "--flight", "{flight}", "--controller", "tracker", "--uri", "{uri}", "--mocap", "{mocap}",
       "--log-dir", "{tmp}/logs")
FLY_PARAMS = (*FLY, "--params", "{params}")

CASES: dict[str, Case] = {
    "flight not utf-8": Case(FLY, "not UTF-8 text (byte 0xe9 on line 2)", flight=b"scenario: spl\nname: caf\xe9\n"),
    "params not utf-8": Case(FLY_PARAMS, "not UTF-8 text", params=b"params:\n  posCtlPid.xKp: 2.0 # \xff\n"),
    "params integer key": Case(FLY_PARAMS, "parameter name 1 is not text", params=b"params:\n  1: 2\n"),
    "params empty": Case(FLY_PARAMS, "parameter file is empty", params=b""),
    "params empty name": Case((*FLY, "--params", ""), "--params: no parameter file ''; shipped sets:"),
    "params alias bomb": Case(FLY_PARAMS, "YAML aliases (*a) are not accepted",
                              params=ALIAS_BOMB.replace("scenario", "params").encode()),
    "flight empty": Case(FLY, "flight file is empty", flight=b""),
    "flight only comments": Case(FLY, "flight file is empty", flight=b"# scenario: spl\n"),
    "flight alias bomb": Case(FLY, "YAML aliases (*a) are not accepted", flight=ALIAS_BOMB.encode()),
    "flight key twice": Case(FLY, "key 'scenario' is given twice (first at line 1)",
                             flight=b"scenario: spl\nname: a\nscenario: ctl\n"),
    "infinite volume": Case(FLY, "volume.max_m.0: must be a finite number",
                            flight=b"scenario: spl\nvolume: {max_m: [.inf, 2.5, 2.5]}\n"),
    "-inf volume": Case(FLY, "volume.min_m.2: must be a finite number",
                        flight=b"scenario: spl\nvolume: {min_m: [-2, -2, -.inf]}\n"),
    "nan pad start": Case(FLY, "pad.start_xy_m.0: must be a finite number",
                          flight=b"scenario: spl\npad: {start_xy_m: [.nan, 0]}\n"),
    "infinite dropout window": Case(FLY, "mocap.dropouts.0.1: must be a finite number",
                                    flight=b"scenario: spl\nmocap: {dropouts: [[1.0, .inf]]}\n"),
    "nan safety threshold": Case(FLY, "safety.mocap_hold_after_s: must be a finite number",
                                 flight=b"scenario: spl\nsafety: {mocap_hold_after_s: .nan}\n"),
    "drone body is the pad body": Case(FLY, "drone_body and pad_body are both 'pad'",
                                       flight=b"scenario: spl\nmocap: {drone_body: pad}\n"),
    "body name with @": Case(FLY, "contains '@'", flight=b"scenario: spl\nmocap: {drone_body: cf1@vicon}\n"),
    "control rate 2 Hz": Case(FLY, "control_rate_hz: must be at least 20 Hz",
                              flight=b"scenario: spl\ncontrol_rate_hz: 2\n"),
    "flight names a missing param set": Case(FLY, "firmware_params: no parameter file 'bogus'; shipped sets:",
                                             flight=b"scenario: spl\nfirmware_params: bogus\n"),
    "sim: flight names a missing param set": Case(("sim", "--flight", "{flight}", "--port", "0", "--vrpn-port", "0"),
                                                  "firmware_params: no parameter file 'bogus'",
                                                  flight=b"scenario: spl\nfirmware_params: bogus\n"),
    "mocap unclosed ipv6": Case(tuple(a if a != "{mocap}" else "vrpn://[::1" for a in FLY), "is not a valid URI"),
    "mocap ipv6": Case(tuple(a if a != "{mocap}" else "vrpn://[::1]" for a in FLY), "IPv4 only (VRPN has no IPv6)"),
    "empty uri": Case(tuple(a if a != "{uri}" else "" for a in FLY), "--uri '' is not a Crazyflie URI"),
    "connect timeout nan": Case((*FLY, "--connect-timeout", "nan"), "--connect-timeout must be a positive, finite"),
    "params timeout nan": Case(("params", "dump", "--uri", "{uri}", "--timeout", "nan"),
                               "--timeout must be a positive, finite"),
    "params empty uri": Case(("params", "dump", "--uri", ""), "--uri is empty"),
    "params apply integer key": Case(("params", "apply", "{params}", "--uri", "{uri}"), "parameter name 1 is not text",
                                     params=b"params:\n  1: 2\n"),
    "sweep file alias bomb": Case(("sweep", "{params}", "--out", "{tmp}/sweep"), "YAML aliases (*a) are not accepted",
                                  params=ALIAS_BOMB.encode()),
    "mocap udp from not ipv4": Case(("mocap", "udp://127.0.0.1:0?from=bridge.local", "--bodies", "cf1"),
                                    "?from= takes the bridge's IPv4 address"),
    "mocap body with @": Case(("mocap", "{mocap}", "--bodies", "cf1@vicon,pad"), "contains '@'"),
}


class _Listeners:
    """A UDP 'drone' and a UDP+TCP 'mocap' on free loopback ports that report whether anything came."""

    def __init__(self) -> None:
        self.udp = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
        for s in self.udp:
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        self.tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.tcp.bind(("127.0.0.1", self.udp[1].getsockname()[1]))
        self.tcp.listen(1)
        self.tcp.setblocking(False)
        self.uri = f"udp://127.0.0.1:{self.udp[0].getsockname()[1]}"
        self.mocap = f"vrpn://127.0.0.1:{self.udp[1].getsockname()[1]}"

    def silent(self) -> bool:
        for s in self.udp:
            try:
                s.recv(2048)
                return False
            except BlockingIOError:
                pass
        try:
            self.tcp.accept()
            return False
        except BlockingIOError:
            return True

    def close(self) -> None:
        for s in (*self.udp, self.tcp):
            s.close()


@dataclass
class Outcome:
    returncode: int
    stdout: str
    stderr: str
    silent: bool


def _run_case(name: str, case: Case, tmp: Path) -> Outcome:
    folder = tmp / name.replace(" ", "_")
    folder.mkdir()
    (folder / "flight.yaml").write_bytes(case.flight)
    (folder / "params.yaml").write_bytes(case.params)
    ears = _Listeners()
    try:
        fill = {"flight": str(folder / "flight.yaml"), "params": str(folder / "params.yaml"), "uri": ears.uri,
                "mocap": ears.mocap, "tmp": str(folder)}
        argv = [a.format(**fill) for a in case.argv]
        env = dict(os.environ, PYTHONPATH=str(REPO))
        done = subprocess.run([sys.executable, "-m", "lander_hil", *argv], cwd=folder, env=env,
                              capture_output=True, text=True, timeout=120)
        return Outcome(done.returncode, done.stdout, done.stderr, ears.silent())
    finally:
        ears.close()


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Outcome]:
    tmp = tmp_path_factory.mktemp("bad_input")
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {name: pool.submit(_run_case, name, case, tmp) for name, case in CASES.items()}
        return {name: f.result() for name, f in futures.items()}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_exit_2_and_nothing_sent(outcomes: dict[str, Outcome], name: str) -> None:
    out, case = outcomes[name], CASES[name]
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert "Traceback" not in out.stderr
    assert len(lines) == 1, out.stderr[-2000:]
    assert lines[0].startswith(f"lander-hil {case.argv[0]}: error: "), lines[0]
    assert case.expected in lines[0], lines[0]
    assert len(lines[0]) < 600, f"{len(lines[0])} characters"
    assert out.silent, "something reached the drone or the mocap"
    assert not out.stdout.strip(), out.stdout
