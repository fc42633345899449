#!/usr/bin/env bash
# The README's test command: installs what it needs, then runs the whole suite.
# Every process the tests need (simulated Crazyflie, VRPN server) is started by the tests on loopback.
set -uo pipefail
cd "$(dirname "$0")/.."
bash tools/bootstrap.sh || exit 1
.venv/bin/python -m pytest -q "$@"
rc=$?
if [ $rc -eq 5 ]; then
  echo "run-tests: pytest collected no tests: that is a failure" >&2
  exit 1
fi
exit $rc
