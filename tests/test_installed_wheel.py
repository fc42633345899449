"""lander-hil installed from its wheel works anywhere: shipped flights and parameter sets are package data.

The wheel is built from a copy of the checkout (`pip wheel --no-deps`, so the checkout gets no
build/ folder), installed into a fresh venv outside the checkout, and run from an empty folder
with no PYTHONPATH: `fly --dry-run --flight spl` must find the shipped flight, the shipped
parameter set and the default drone model, and `eval --scenarios spl` the shipped scenario.  The
venv has no pip and no system site-packages; the dependencies (torch, pybullet, cflib...) come
from this interpreter's site-packages through a .pth file written after the install, so nothing
is reinstalled and pip never sees the checkout's own editable lander-hil.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from lander_hil.shipped import SHIPPED_FOLDERS, shipped_names

REPO = Path(__file__).resolve().parents[1]
#: What a wheel is built from (the rest of the checkout is not part of the package).
SOURCES = ("pyproject.toml", "setup.py", "README.md", "lander_hil", *SHIPPED_FOLDERS)


def _run(argv: list[str], cwd: Path, env: dict[str, str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout_s)
    assert done.returncode == 0, f"{argv[:4]} exit {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.mark.slow
def test_wheel_installed_in_a_fresh_venv_flies_and_evaluates_from_an_empty_folder(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:
        item = REPO / name
        if item.is_dir():
            shutil.copytree(item, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(item, src / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
          "-w", str(dist), str(src)], tmp_path, env, 300)
    wheel = next(dist.glob("lander_hil-*.whl"))

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path, env, 120)
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-index", "--no-deps",
          "--disable-pip-version-check", str(wheel)], tmp_path, env, 300)
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     tmp_path, env, 60).stdout.strip())
    shared = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (site / "_lander_hil_test_dependencies.pth").write_text("".join(f"{p}\n" for p in shared))

    work = tmp_path / "somewhere_else"
    work.mkdir()
    where = _run([str(python), "-c", "import lander_hil, lander_hil.shipped as s; print(lander_hil.__file__); "
                  "print(s.running_from_checkout())"], work, env, 60).stdout.split()
    assert Path(where[0]).is_relative_to(venv) and where[1] == "False", where
    installed = json.loads(_run([str(python), "-c", "import json, lander_hil.shipped as s; "
                                 "print(json.dumps({f: s.shipped_names(f) for f in s.SHIPPED_FOLDERS}))"],
                                work, env, 60).stdout)
    assert installed == {f: shipped_names(f) for f in SHIPPED_FOLDERS}  # every shipped file is in the wheel

    lander_hil = str(venv / "bin" / "lander-hil")
    fly = _run([lander_hil, "fly", "--dry-run", "--controller", "tracker", "--flight", "spl", "--log-dir", "logs"],
               work, env, 240)
    assert "landed" in fly.stdout.lower(), fly.stdout[-2000:]
    meta = json.loads(next((work / "logs").rglob("meta.json")).read_text())
    for key in ("flight_file", "params_file"):  # the shipped files, read from the installed package
        record = meta[key]
        assert Path(record["path"] if isinstance(record, dict) else record).is_relative_to(venv), record

    _run([lander_hil, "eval", "--scenarios", "spl", "--trials", "2", "--plots", "0", "--no-progress",
          "--drone", "cf21_mocap", "--out", "eval"], work, env, 240)
    results = json.loads((work / "eval" / "results.json").read_text())
    assert "spl" in json.dumps(results).lower() and results["meta"]["drones"] == {"spl": "cf21_mocap"}
    assert not any(work.glob("flights")) and not any(work.glob("firmware_params")) and not any(work.glob("drones"))
