"""Import pybullet without its "pybullet build time: ..." line.

pybullet's C extension prints that line to file descriptor 2 on every import, into the middle of
tqdm bars and error messages.  It bypasses sys.stderr, so the import runs with fd 2 pointed at
/dev/null; everything written before and after reaches stderr as usual.  An import error is
re-raised with stderr back in place, so it is never hidden.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType


def import_pybullet() -> ModuleType:
    """`import pybullet`, with its build-time banner dropped."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):   # no real stderr (embedded, closed): import plainly
        import pybullet
        return pybullet
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 2)
        finally:
            os.close(devnull)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet
