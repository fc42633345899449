"""Package layout that pyproject.toml cannot express: the checkout's top-level data folders as subpackages.

`flights/` and `firmware_params/` stay at the top of the checkout (their source of truth) and are
installed as `lander_hil.flights` and `lander_hil.firmware_params` (see lander_hil/shipped.py,
which reads them; keep SHIPPED_FOLDERS the same in both files).  Everything else is in pyproject.toml.
"""

from setuptools import find_namespace_packages, setup

SHIPPED_FOLDERS = ("flights", "firmware_params")

setup(
    packages=[*find_namespace_packages(include=["lander_hil", "lander_hil.*"], exclude=["*.__pycache__"]),
              *(f"lander_hil.{folder}" for folder in SHIPPED_FOLDERS)],
    package_dir={f"lander_hil.{folder}": folder for folder in SHIPPED_FOLDERS},
)
