"""Where a flight's inputs came from, for its log: file digests and the software's version.

A flight log must say which policy flew, with which parameters, from which flight file, on which
code, so a result can be traced back months later (and two flights compared) without guessing.
"""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path
from typing import Any

#: The checkout that holds this package (when it runs from one).
CHECKOUT = Path(__file__).resolve().parents[1]
#: Chunk size (bytes) for hashing files that may be large (model.pt is ~2 MB).
_HASH_CHUNK = 1 << 20


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def file_record(path: str | Path) -> dict[str, Any]:
    """{path (absolute), sha256} of an input file; sha256 None if it cannot be read."""
    p = Path(path)
    try:
        sha = file_sha256(p)
    except OSError:
        sha = None
    return {"path": str(p.resolve()), "sha256": sha}


def software_version() -> dict[str, Any]:
    """The package version, and `git describe --always --dirty` when it runs from a checkout."""
    from lander_hil import __version__

    try:
        from importlib.metadata import version

        installed: str | None = version("lander-hil")
    except Exception:  # noqa: BLE001 - not installed (run from a source tree)
        installed = None
    out: dict[str, Any] = {"package": "lander-hil", "version": __version__, "installed_version": installed,
                           "git_describe": None, "git_commit": None}
    if (CHECKOUT / ".git").exists():     # a directory, or a file in a git worktree
        try:
            def git(*args: str) -> str:
                return subprocess.run(["git", "-C", str(CHECKOUT), *args], capture_output=True, text=True,
                                      timeout=5, check=True).stdout.strip()
            out["git_describe"] = git("describe", "--always", "--dirty", "--tags")
            out["git_commit"] = git("rev-parse", "HEAD")
        except (OSError, subprocess.SubprocessError):
            pass
    return out
