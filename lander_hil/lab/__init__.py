"""The simulated lab: the servers that stand in for a real lab's hardware, apart from the physics.

A real flight talks to a Crazyflie over a Crazyradio (CRTP) and to a mocap system over VRPN.  The
lab serves a `lander_hil.sim.SimRig` (the physics, firmware emulation and simulated mocap) behind
exactly those protocols, so the flight service and unmodified cflib scripts cannot tell:

* `crtp_server`: the simulated Crazyflie over CRTP/UDP (`udp://`), and the real-time runner that
  advances the rig with the wall clock;
* `vrpn_server`: the simulated mocap over VRPN;
* `serve`: the whole lab in one call (`lander-hil sim`, `python -m lander_hil.lab`);
* `dry_run`: the lab as a child process for `lander-hil fly --dry-run`.

The sans-I/O protocol cores it drives live in `lander_hil.protocols`.
"""

#: The simulated Crazyflie's default CRTP/UDP port (`udp://127.0.0.1:19850`).
DEFAULT_CRTP_PORT = 19850
