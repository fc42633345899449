"""The simulated Crazyflie has what the official client (cfclient 2026.8.1) asks for.

The list of names was read once from cfclient's source (tests/data/cfclient_2026.8.1_needs.json);
here unmodified cflib connects to the simulator the way cfclient does and finds every one of them,
reads parameter values and defaults, and streams the added log variables.  (The GUI itself is
driven by tools/cfclient_check.py under a display; CI has none.)
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest

from crtp_harness import SimThread, bounded
from lander_hil.config.flight import load_flight
from lander_hil.protocols.crtp.client_compat import POSITIONING_DECK, ClientCompatBackend
from lander_hil.sim.firmware import FirmwareEmulator
from lander_hil.sim.rig import SimRig

cflib_crtp = pytest.importorskip("cflib.crtp")
from cflib.crazyflie import Crazyflie  # noqa: E402
from cflib.crazyflie.log import LogConfig  # noqa: E402
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie  # noqa: E402

cflib_crtp.init_drivers()
NEEDS = json.loads((Path(__file__).parent / "data" / "cfclient_2026.8.1_needs.json").read_text())
#: cfclient's log variables the emulator models (every one must stream a number)
COVERED = [*(f"controller.{n}" for n in ("roll", "pitch", "yaw", "rollRate", "pitchRate", "yawRate")),
           *(f"gyro.{a}" for a in "xyz"), *(f"posCtl.target{a}" for a in ("VX", "VY", "VZ"))]
LOG_BLOCKS = {
    "cfclient flight tab": ["sys.canfly", "posCtl.targetZ", "ctrltarget.z", *COVERED[:3]],
    "cfclient rates and gyro": COVERED[3:9],
    "cfclient velocity setpoint": COVERED[9:],
}


def test_cflib_finds_every_param_and_log_variable_cfclient_uses() -> None:
    rig = SimRig(load_flight("spl"), 0, airborne_start=False)
    try:
        with SimThread(rig) as sim:
            def session() -> dict:
                got: dict = {}
                with SyncCrazyflie(sim.uri, cf=Crazyflie(rw_cache=None)) as scf:
                    cf = scf.cf
                    got["params"] = {f"{g}.{n}" for g, names in cf.param.toc.toc.items() for n in names}
                    got["logs"] = {f"{g}.{n}" for g, names in cf.log.toc.toc.items() for n in names}
                    t0 = time.monotonic()
                    while not cf.param.is_updated and time.monotonic() - t0 < 10:
                        time.sleep(0.02)
                    got["deck"] = dict(cf.param.values["deck"])     # cfclient's flight tab indexes this
                    got["althold"] = cf.param.get_value("flightmode.althold")
                    got["default_kp"] = []
                    cf.param.get_default_value("posCtlPid.xKp", lambda name, v: got["default_kp"].append(v))
                    rows: dict[str, list[dict]] = {}
                    configs = []
                    for block, names in LOG_BLOCKS.items():   # a log block carries <= 26 bytes
                        lc = LogConfig(block, 50)
                        for name in names:
                            lc.add_variable(name)
                        rows[block] = []
                        lc.data_received_cb.add_callback(lambda ts, data, conf: rows[conf.name].append(dict(data)))
                        cf.log.add_config(lc)
                        lc.start()
                        configs.append(lc)
                    t0 = time.monotonic()
                    while ((min(len(r) for r in rows.values()) < 3 or not got["default_kp"])
                           and time.monotonic() - t0 < 5):
                        time.sleep(0.02)
                    for lc in configs:
                        lc.stop()
                    got["rows"] = rows
                return got
            got = bounded(session, 30, "cflib session")
    finally:
        rig.close()
    missing_params = sorted(set(NEEDS["params"]) - got["params"])
    missing_logs = sorted(set(NEEDS["log_variables"]) - got["logs"])
    assert not missing_params and not missing_logs, (missing_params, missing_logs)
    # values and defaults come back (cfclient's parameter table shows both)
    assert got["deck"][POSITIONING_DECK] == "1" and got["deck"]["bcLighthouse4"] == "0"
    assert got["althold"] == "0"
    assert got["default_kp"] and float(got["default_kp"][0]) == pytest.approx(2.0)
    # the supervisor says the grounded drone can fly; the position target is the controller's
    last = {k: v for block in got["rows"].values() for k, v in block[-1].items()}
    assert last["sys.canfly"] == 1
    assert last["posCtl.targetZ"] == pytest.approx(last["ctrltarget.z"])
    # the attitude/rate setpoints, the filtered gyro and the velocity setpoint are the emulator's:
    # numbers (a NaN is a gap in cfclient's plots); their magnitudes are not checked here: the
    # simulated drone of this test is not guaranteed at rest (a bound of 5 deg/s failed once in CI)
    not_numbers = sorted(name for name in COVERED if not math.isfinite(last[name]))
    assert not not_numbers, not_numbers


def test_added_params_keep_writes_and_refuse_read_only_ones() -> None:
    backend = ClientCompatBackend(FirmwareEmulator())
    assert backend.set_param("flightmode.althold", 1) == 1 and backend.get_param("flightmode.althold") == 1
    with pytest.raises(ValueError, match="read-only"):
        backend.set_param("deck.bcFlow2", 0)
    assert backend.set_param("posCtlPid.xKp", 3.0) == 3.0          # the emulator's own params still its own
    assert backend.log_value("sys.isFlying") == 0.0
    assert all(math.isfinite(backend.log_value(name)) for name in COVERED)   # the emulator's, not NaN
    with pytest.raises(KeyError):
        backend.log_value("nothing.here")
