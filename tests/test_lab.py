"""The simulated lab's one entry point: `lander-hil sim`, `python -m lander_hil.lab` and the dry run's
child process take the same settings, and the launcher finds the servers the lab announces."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from lander_hil.cli import build_parser
from lander_hil.lab.dry_run import SimulatorError, SimulatorProcess
from lander_hil.lab.serve import LabSettings, LabSetupError, add_lab_arguments, prepare_lab

REPO = Path(__file__).resolve().parents[1]

#: Every setting away from its default, so a field that `argv()` forgets shows up.
UNUSUAL = LabSettings(flight="lmpl", drone="cf21_mocap", seed=7, host="127.0.0.2", crtp_port=0, vrpn_port=4000,
                      extpose_only=True, upside_down=True, gui=True, serve_vrpn=False, firmware="cffirmware")


def test_every_setting_reaches_the_lab_process_and_lander_hil_sim_alike() -> None:
    assert all(getattr(UNUSUAL, f.name) != f.default for f in dataclasses.fields(LabSettings))
    lab = argparse.ArgumentParser()
    add_lab_arguments(lab)
    assert LabSettings.from_args(lab.parse_args(UNUSUAL.argv())) == UNUSUAL
    assert LabSettings.from_args(build_parser().parse_args(["sim", *UNUSUAL.argv()])) == UNUSUAL
    assert LabSettings.from_args(lab.parse_args([])) == LabSettings()


@pytest.mark.parametrize(("settings", "named"), [
    (LabSettings(crtp_port=70000), "--port"),
    (LabSettings(vrpn_port=-1), "--vrpn-port"),
    (LabSettings(flight="no-such-flight"), "no-such-flight"),
    (LabSettings(drone="no-such-drone"), "--drone"),
])
def test_bad_settings_are_refused_before_anything_starts(settings: LabSettings, named: str) -> None:
    with pytest.raises(LabSetupError, match=named) as exc:
        prepare_lab(settings)
    assert "\n" not in str(exc.value)


def test_lab_process_with_a_bad_flight_exits_2_with_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "lander_hil.lab", "--flight", "no-such-flight", "--port", "0",
                           "--vrpn-port", "0"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no flight file 'no-such-flight'" in lines[0]


def test_dry_run_launcher_serves_a_lab_and_says_why_one_did_not_start(tmp_path: Path) -> None:
    async def main() -> tuple[tuple[str, str], int | None, str]:
        sim = SimulatorProcess("spl", seed=3, output=tmp_path / "sim.log", drone="cf2")
        try:
            uris = await sim.start()
        finally:
            code = await sim.stop()
        broken = SimulatorProcess(str(tmp_path / "missing.yaml"))
        with pytest.raises(SimulatorError) as exc:
            await broken.start()
        return uris, code, str(exc.value)

    (crtp, vrpn), code, why = asyncio.run(main())
    assert crtp.startswith("udp://127.0.0.1:") and vrpn.startswith("vrpn://127.0.0.1:")
    assert not crtp.endswith(":0") and not vrpn.endswith(":0")
    assert code == 0                                  # SIGINT: the lab stops cleanly
    log = (tmp_path / "sim.log").read_text()
    assert "seed 3, drone cf2" in log and "client extpose only" in log and "stopped after" in log
    assert "exited (code 2)" in why and "missing.yaml" in why
