"""The Crazyflie firmware's onboard loop, emulated piece by piece (sans-I/O, no clocks).

Each module mirrors one part of `bitcraze/crazyflie-firmware@2a18fc29`, written from its behaviour
(the firmware is GPL: none of its code is here) and checked tick by tick against golden vectors
recorded from the firmware's own C code (`tools/firmware_vectors.py`, tests/data/firmware/):

* `pid`: pid.c (derivative on the measurement) and the 2-pole low-pass filter.lpf2p.
* `types`: setpoint/state/control as the firmware's stabilizer_types.h, modes as enums.
* `controller_pid`: controller_pid.c with its position/velocity and attitude/rate PIDs.
* `power_distribution`: the legacy quad-X mixer, powerDistributionCap, and the CF2.1 build's
  battery compensation.

`lander_hil.sim.firmware.FirmwareEmulator` is the facade that wires them to the commander,
planner, estimator, supervisor and power management.
"""

#: which PID controller the simulated drone flies: this package's emulation, or the firmware's own
#: C code through its Python bindings (`cffirmware_controller`)
FIRMWARE_CONTROLLERS = ("emulator", "cffirmware")
#: what `--firmware` says about that choice (sim, eval, fly --dry-run)
FIRMWARE_ARG_HELP = ("simulated drone's PID controller: this project's emulation (default) or "
                     "the firmware's own C code through its Python bindings (cffirmware)")
