"""Files shipped with lander-hil (flight files, firmware parameter sets, ...), found by name anywhere.

The top-level folders of the checkout (`flights/`, `firmware_params/`, `drones/`, and the training
`recipes/`, robustness `grids/` and example `sweeps/`) are the source of truth.  `setup.py` maps
each of them into the package (`lander_hil.flights`, ...), so a wheel carries them as package
data and an installed lander-hil reads them with `importlib.resources`, wherever it is installed
and whatever the working folder.  Run from a
source checkout (editable install, or `PYTHONPATH=checkout`), the checkout's own folder is read,
so an edit to `flights/spl.yaml` takes effect at once and one checkout never reads another's.

A user's own file given by path always wins over a shipped one of the same name.

To ship another folder: add its name to `SHIPPED_FOLDERS` below (setup.py reads
it from this file) and give the folder an `__init__.py` (editable installs need a regular package).
"""

from __future__ import annotations

import atexit
import contextlib
import importlib.resources
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

#: Folders shipped as package data: folder name in the checkout == subpackage name under lander_hil.
SHIPPED_FOLDERS = ("flights", "firmware_params", "drones", "recipes", "grids", "sweeps")
#: The file type every shipped folder holds.
SHIPPED_SUFFIX = ".yaml"

_PACKAGE_DIR = Path(__file__).resolve().parent
_CHECKOUT_ROOT = _PACKAGE_DIR.parent
_extracted = contextlib.ExitStack()
atexit.register(_extracted.close)


def _check_folder(folder: str) -> None:
    if folder not in SHIPPED_FOLDERS:
        raise ValueError(f"{folder!r} is not a shipped folder; shipped: {', '.join(SHIPPED_FOLDERS)}")


def running_from_checkout() -> bool:
    """True when lander_hil is imported from a source checkout (its pyproject.toml beside the package)."""
    return (_CHECKOUT_ROOT / "pyproject.toml").is_file() and (_CHECKOUT_ROOT / "lander_hil").is_dir()


def shipped_folder(folder: str) -> Traversable:
    """The shipped folder `folder`: the checkout's own, else the installed package data."""
    _check_folder(folder)
    if running_from_checkout() and (_CHECKOUT_ROOT / folder).is_dir():
        return _CHECKOUT_ROOT / folder
    return importlib.resources.files(f"lander_hil.{folder}")


def _on_disk(resource: Traversable) -> Path:
    """A real path for `resource` (extracted for the life of the process if installed zipped)."""
    if isinstance(resource, Path):
        return resource
    return _extracted.enter_context(importlib.resources.as_file(resource))


def shipped_names(folder: str) -> list[str]:
    """Names (without the suffix) of the files shipped in `folder`, sorted."""
    try:
        entries = list(shipped_folder(folder).iterdir())
    except (ModuleNotFoundError, FileNotFoundError):
        return []
    return sorted(e.name[:-len(SHIPPED_SUFFIX)] for e in entries
                  if e.name.endswith(SHIPPED_SUFFIX) and e.is_file())


def find_shipped(folder: str, name: str) -> Path | None:
    """The shipped file `name` in `folder`, or None.

    `name` may be bare (`spl`), carry the suffix (`spl.yaml`) or the folder too
    (`flights/spl.yaml`, as the README's examples write it), any case for the stem.
    """
    _check_folder(folder)
    text = name.strip().replace("\\", "/")
    if text.startswith(f"{folder}/"):
        text = text[len(folder) + 1:]
    if not text or "/" in text:
        return None
    if not text.endswith(SHIPPED_SUFFIX):
        text += SHIPPED_SUFFIX
    try:
        base = shipped_folder(folder)
    except ModuleNotFoundError:
        return None
    for candidate in (text, text.lower()):
        resource = base.joinpath(candidate)
        if resource.is_file():
            return _on_disk(resource)
    return None


def resolve_user_or_shipped(folder: str, name_or_path: str) -> Path | None:
    """A user's file by path if it exists, else the shipped file of that name, else None."""
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return path
    return find_shipped(folder, name_or_path)
