"""A lab member's own cflib script against a Crazyflie (plain cflib, nothing of lander-hil), used by
test_fly_drone_state.py to put the simulated drone in the states a lab gets it into:

    python tests/cf_user_script.py URI hover   # high-level takeoff to 0.6 m, then hangs (killed)
    python tests/cf_user_script.py URI estop   # emergency stop (the drone locks until rebooted)
    python tests/cf_user_script.py URI crash   # bad manual setpoints flip it until it has crashed

It prints "ready" once the drone is in that state.
"""

from __future__ import annotations

import sys
import time

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie


def main(uri: str, action: str) -> None:
    cflib.crtp.init_drivers()
    scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=None))
    scf.open_link()
    cf = scf.cf
    if action == "hover":
        cf.high_level_commander.takeoff(0.6, 1.5)
        time.sleep(2.5)
        print("ready", flush=True)
        time.sleep(120)                       # the test kills the script here: the drone hovers on
    elif action == "estop":
        cf.supervisor.send_emergency_stop()
        time.sleep(0.3)
        print("ready", flush=True)
    elif action == "crash":
        for _ in range(6):                               # until the supervisor reports the crash
            cf.commander.send_setpoint(0, 0, 0, 0)       # unlock the thrust
            for _ in range(40):                          # 0.4 s at 70 deg roll, strong thrust
                cf.commander.send_setpoint(70, 0, 0, 60000)
                time.sleep(0.01)
            for _ in range(30):                          # motors off while it tumbles and falls,
                cf.commander.send_stop_setpoint()        # streamed (the setpoint watchdog would
                time.sleep(0.1)                          # lock a drone left without setpoints)
            if cf.supervisor.is_crashed:
                break
        else:
            raise SystemExit("the drone never crashed")
        print("ready", flush=True)
    else:
        raise SystemExit(f"unknown action {action!r}")
    scf.close_link()


if __name__ == "__main__":
    main(*sys.argv[1:3])
