#!/usr/bin/env bash
# Build and install the Crazyflie firmware's own Python bindings (`cffirmware`) on the host.
#
# Why: `--firmware cffirmware` (sim, eval, fly --dry-run) flies the firmware's C controller in the
# loop, and tools/firmware_vectors.py records golden vectors from it.  The firmware is GPL-3.0: it
# is built OUTSIDE this repository and never copied into lander_hil/.  Needs network (git clone)
# unless FW_GIT / CMSIS_GIT point at local clones; NOT run in CI (CI replays the vectors in
# tests/data/firmware/ instead).
#
# Usage:  bash tools/build_cffirmware.sh [WORK_DIR] [VENV_PYTHON]
#   WORK_DIR     where the firmware tree goes (default /work/fw/crazyflie-firmware)
#   VENV_PYTHON  python (3.11) of the venv that gets the wheel and SWIG (default: a new venv
#                /work/venvs/cff; pass your lander-hil venv's python to fly it from lander-hil)
# Env:  FW_GIT (default https://github.com/bitcraze/crazyflie-firmware.git),
#       CMSIS_GIT (default https://github.com/ARM-software/CMSIS_5.git)
# About 15 s of compiling on 2 cores (plus the clones).
set -euo pipefail

FW_COMMIT=2a18fc299d7b48cf094d26c38a79f33dec64b5d7      # 2026-08-21, PR #1685 bindings-setuptools
CMSIS_COMMIT=a65b7c9a3e6502127fdb80eb288d8cbdf251a6f4   # the firmware's vendor/CMSIS submodule
FW_GIT=${FW_GIT:-https://github.com/bitcraze/crazyflie-firmware.git}
CMSIS_GIT=${CMSIS_GIT:-https://github.com/ARM-software/CMSIS_5.git}
WORK_DIR=${1:-/work/fw/crazyflie-firmware}
PY=${2:-}

if [ -z "$PY" ]; then
    if [ ! -x /work/venvs/cff/bin/python ]; then
        python3.11 -m venv /work/venvs/cff
    fi
    PY=/work/venvs/cff/bin/python
fi
echo "== python: $PY ($("$PY" --version))"

# 1. SWIG (pip's wheel: no root needed) and the build tools, into the chosen venv
"$PY" -m pip install -q "swig==4.2.1" "setuptools>=68" wheel numpy pytest
SWIG_DIR=$(dirname "$PY")
export PATH="$SWIG_DIR:$PATH"
swig -version | grep -i 'SWIG Version'

# 2. Sources at the pinned commits (the CMSIS submodule filled from its own repository)
if [ ! -d "$WORK_DIR/.git" ]; then
    mkdir -p "$(dirname "$WORK_DIR")"
    git clone -q "$FW_GIT" "$WORK_DIR"
fi
git -C "$WORK_DIR" -c advice.detachedHead=false checkout -q "$FW_COMMIT"
CMSIS_DIR="$WORK_DIR/vendor/CMSIS"
if [ ! -e "$CMSIS_DIR/.git" ]; then
    rm -rf "$CMSIS_DIR"
    git clone -q --no-checkout "$CMSIS_GIT" "$CMSIS_DIR"
fi
# only what the bindings compile (CMSIS is large); the 3.8 MB tables file separately, below
TABLES=CMSIS/DSP/Source/CommonTables/arm_common_tables.c
git -C "$CMSIS_DIR" sparse-checkout set --no-cone /CMSIS/Core/Include/ /CMSIS/DSP/Include/ \
    /CMSIS/DSP/PrivateInclude/ /CMSIS/DSP/Source/ "!/$TABLES"
git -C "$CMSIS_DIR" -c advice.detachedHead=false checkout -q -f "$CMSIS_COMMIT"
if ! git -C "$CMSIS_DIR" show "$CMSIS_COMMIT:$TABLES" > "$CMSIS_DIR/$TABLES" 2>/dev/null; then
    # A clone without that blob (a shallow mirror): the code the bindings link uses only its
    # sinTable_f32 (arm_sin_f32 / arm_cos_f32), sin(2*pi*n/512) for n = 0..512: generate it.
    echo "== $TABLES not in the clone: generating sinTable_f32 only"
    "$PY" - "$CMSIS_DIR/$TABLES" <<'PYEOF'
import math, sys
values = ",\n".join(f"  {math.sin(2.0 * math.pi * n / 512):.9e}f" for n in range(513))
with open(sys.argv[1], "w") as out:
    out.write('#include "arm_math.h"\n#include "arm_common_tables.h"\n'
              f"const float32_t sinTable_f32[FAST_MATH_TABLE_SIZE + 1] = {{\n{values}\n}};\n")
PYEOF
fi
echo "== firmware $(git -C "$WORK_DIR" rev-parse HEAD), CMSIS $CMSIS_COMMIT"

# 3. Configure (kbuild writes build/.config and autoconf.h: CF2 platform, CF2.1+ build,
#    thrust battery compensation) and build the bindings with the venv's python
cd "$WORK_DIR"
make -s cf2_defconfig
make -s bindings_python PYTHON="$PY"
make -s python_wheel PYTHON="$PY"

# 4. Install the wheel and check it imports
"$PY" -m pip install -q --force-reinstall --no-deps dist/cffirmware-1.0-cp311-cp311-linux_x86_64.whl
( cd / && "$PY" -c "import cffirmware, sys; print('== cffirmware installed:', cffirmware.__file__)" )
echo "$FW_COMMIT" > "$WORK_DIR/build/FIRMWARE_COMMIT"
echo "== done.  Without installing: PYTHONPATH=$WORK_DIR/build"
