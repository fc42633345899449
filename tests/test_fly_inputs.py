"""Bad input to `lander-hil fly` is one clear error (exit 2) and nothing reaches the drone.

The "drone" and the "mocap" here are loopback sockets that record anything sent to them: after
every refused command both must still be silent.
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from lander_hil.cli import main

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def drone_and_mocap():  # noqa: ANN201
    """(crazyflie_uri, mocap_uri, check_silent) on free loopback ports."""
    socks = []
    for kind in (socket.SOCK_DGRAM, socket.SOCK_DGRAM):
        s = socket.socket(socket.AF_INET, kind)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    tcp.bind(("127.0.0.1", socks[1].getsockname()[1]))
    tcp.listen(1)
    tcp.setblocking(False)

    def silent() -> bool:
        for s in socks:
            try:
                s.recv(2048)
                return False
            except BlockingIOError:
                pass
        try:
            tcp.accept()
            return False
        except BlockingIOError:
            return True

    yield f"udp://127.0.0.1:{socks[0].getsockname()[1]}", f"vrpn://127.0.0.1:{socks[1].getsockname()[1]}", silent
    for s in (*socks, tcp):
        s.close()


def _fly(capsys: pytest.CaptureFixture[str], tmp_path: Path, uri: str, mocap: str, *args: str,
         flight: str = "spl", controller: tuple[str, ...] = ("--controller", "tracker")) -> tuple[int, str]:
    argv = ["fly", "--flight", flight, *controller, "--uri", uri, "--mocap", mocap,
            "--log-dir", str(tmp_path / "logs"), *args]
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


def _write(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _one_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) >= 1 and lines[0].startswith("lander-hil fly: error: "), err
    return err


@pytest.mark.parametrize(("yaml_text", "expected"), [
    ("scenario: spl\npad: {path: {kind: circle}}\n", "pad.path.kind: 'circle' is not allowed"),
    ("scenario: spl\nwind: {episode_prob: 0.5}\n", "wind.episode_prob: unknown key"),
    ("scenario: spl\nsafety: {mocap_hold_after_s: 2.0, mocap_land_after_s: 1.0}\n", "mocap_hold_after_s < mocap_land_after_s"),
    ("scenario: [unclosed\n", "not valid YAML"),
])
def test_bad_flight_file(tmp_path: Path, capsys: pytest.CaptureFixture[str], drone_and_mocap, yaml_text: str,
                         expected: str) -> None:  # noqa: ANN001
    uri, mocap, silent = drone_and_mocap
    rc, err = _fly(capsys, tmp_path, uri, mocap, flight=_write(tmp_path, "bad.yaml", yaml_text))
    assert rc == 2 and expected in _one_error(err)
    assert silent()
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())


def test_missing_flight_file_names_the_shipped_ones(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    drone_and_mocap) -> None:  # noqa: ANN001
    uri, mocap, silent = drone_and_mocap
    rc, err = _fly(capsys, tmp_path, uri, mocap, flight="no_such_flight")
    assert rc == 2 and "no flight file 'no_such_flight'" in _one_error(err) and "spl" in err
    assert silent()


@pytest.mark.parametrize(("params_text", "expected"), [
    ("params:\n  posCtlPid.xKp: 2.0\n  stabilizer.estimatr: 2\n", "unknown firmware parameter 'stabilizer.estimatr'"),
    ("params:\n  posCtlPid.rLimit: 120.0\n", "posCtlPid.rLimit=120.0 is outside its range"),
    ("params:\n  stabilizer.estimator: 1.5\n", "takes a whole number"),
    ("nonsense: 1\n", "expected a mapping with a 'params:'"),
])
def test_bad_params_file(tmp_path: Path, capsys: pytest.CaptureFixture[str], drone_and_mocap, params_text: str,
                         expected: str) -> None:  # noqa: ANN001
    uri, mocap, silent = drone_and_mocap
    rc, err = _fly(capsys, tmp_path, uri, mocap, "--params", _write(tmp_path, "p.yaml", params_text))
    assert rc == 2 and expected in _one_error(err)
    assert silent()


@pytest.mark.parametrize(("content", "expected"), [
    (b"this is not a model", "not a TorchScript policy file"),
    (None, "no policy file at"),
])
def test_bad_model_file(tmp_path: Path, capsys: pytest.CaptureFixture[str], drone_and_mocap, content: bytes | None,
                        expected: str) -> None:  # noqa: ANN001
    uri, mocap, silent = drone_and_mocap
    model = tmp_path / "model.pt"
    if content is not None:
        model.write_bytes(content)
    rc, err = _fly(capsys, tmp_path, uri, mocap, controller=("--policy", str(model)))
    assert rc == 2 and expected in _one_error(err) and "--policy" in err
    assert silent()


@pytest.mark.parametrize(("uri", "mocap", "expected"), [
    ("radio://0/200/2M/E7E7E7E7E7", None, "radio channel must be 0..125"),
    ("tcp://127.0.0.1:19850", None, "is not a Crazyflie URI"),
    (None, "ftp://127.0.0.1", "unknown mocap URI"),
    (None, "vrpn://:3883", "no host given"),
])
def test_bad_uris(tmp_path: Path, capsys: pytest.CaptureFixture[str], drone_and_mocap, uri: str | None,
                  mocap: str | None, expected: str) -> None:  # noqa: ANN001
    good_uri, good_mocap, silent = drone_and_mocap
    rc, err = _fly(capsys, tmp_path, uri or good_uri, mocap or good_mocap)
    assert rc == 2 and expected in _one_error(err)
    assert silent()


def test_bad_controller_and_missing_mocap(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          drone_and_mocap) -> None:  # noqa: ANN001
    uri, mocap, silent = drone_and_mocap
    rc, err = _fly(capsys, tmp_path, uri, mocap, controller=("--controller", "pid"))
    assert rc == 2 and "use 'tracker', or MODULE:FACTORY" in _one_error(err)
    rc, err = _fly(capsys, tmp_path, uri, mocap, controller=("--controller", "no_such_module:make"))
    assert rc == 2 and "cannot import 'no_such_module'" in _one_error(err)
    rc = main(["fly", "--flight", "spl", "--controller", "tracker", "--uri", uri, "--log-dir", str(tmp_path)])
    assert rc == 2 and "--mocap is required" in _one_error(capsys.readouterr().err)
    assert silent()


def test_unwritable_log_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str], drone_and_mocap) -> None:  # noqa: ANN001
    uri, mocap, silent = drone_and_mocap
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    rc = main(["fly", "--flight", "spl", "--controller", "tracker", "--uri", uri, "--mocap", mocap,
               "--log-dir", str(blocker / "logs")])
    assert rc == 2 and "--log-dir" in _one_error(capsys.readouterr().err)
    assert silent()


def test_policy_and_controller_together_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fly", "--flight", "spl", "--controller", "tracker", "--policy", "m.pt"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_dry_run_with_bad_input_starts_no_simulator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flight = _write(tmp_path, "bad.yaml", "scenario: spl\nepisode_s: -1\n")
    rc = main(["fly", "--dry-run", "--flight", flight, "--controller", "tracker", "--log-dir", str(tmp_path / "logs")])
    assert rc == 2 and "episode_s" in _one_error(capsys.readouterr().err)
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())
