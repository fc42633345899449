#!/usr/bin/env bash
# The README's first command: installs what it needs, then flies a dry run — the flight service
# against the simulated Crazyflie (CRTP over UDP) and simulated VRPN mocap, over loopback, in real
# time — with the EKF-PID tracker onto the static pad. Extra arguments go to `lander-hil fly`,
# e.g. `bash tools/run-demo.sh --flight flights/lmpl.yaml`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/bootstrap.sh
exec .venv/bin/lander-hil fly --dry-run --controller tracker --flight flights/spl.yaml "$@"
