"""Package layout that pyproject.toml cannot express: the checkout's top-level data folders as subpackages.

The folders named in `lander_hil/shipped.py`'s SHIPPED_FOLDERS (`flights/`, `firmware_params/`,
`drones/`) stay at the top of the checkout, their source of truth, and are installed as `lander_hil.<folder>`
with their `*.yaml` files as package data; `lander_hil/shipped.py` reads them back by name.  The
list is read from that file (not imported: a build must not depend on importing the package), so
it is written once.  Everything else about the package is in pyproject.toml.
"""

import ast
from pathlib import Path

from setuptools import find_namespace_packages, setup


def _shipped(name: str) -> object:
    """The literal value of `name` assigned at the top of lander_hil/shipped.py."""
    tree = ast.parse((Path(__file__).resolve().parent / "lander_hil" / "shipped.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise LookupError(f"lander_hil/shipped.py assigns no {name}")


SHIPPED_FOLDERS = _shipped("SHIPPED_FOLDERS")
SHIPPED_SUFFIX = _shipped("SHIPPED_SUFFIX")

setup(
    packages=[*find_namespace_packages(include=["lander_hil", "lander_hil.*"], exclude=["*.__pycache__"]),
              *(f"lander_hil.{folder}" for folder in SHIPPED_FOLDERS)],
    package_dir={f"lander_hil.{folder}": folder for folder in SHIPPED_FOLDERS},
    package_data={"lander_hil": ["assets/*", "assets/**/*", "data/*"],
                  **{f"lander_hil.{folder}": [f"*{SHIPPED_SUFFIX}"] for folder in SHIPPED_FOLDERS}},
)
