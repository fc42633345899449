"""The rooms' rules, checked: import contracts (import-linter, `[tool.importlinter]` in pyproject.toml)
and what import-linter cannot see, private names read across modules (an AST check here).

Both are shown to fail on a violation, so a green run means the rules hold, not that nothing ran.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "lander_hil"


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    """`lint-imports` on the package under `root` with the contracts in root/pyproject.toml."""
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.fail(f"lint-imports is not installed next to {sys.executable}: pip install 'lander-hil[test]'")
    env = dict(os.environ, PYTHONPATH=str(root))   # this tree's package, not an installed copy
    return subprocess.run([str(exe), "--no-cache"], cwd=root, env=env, capture_output=True, text=True, timeout=120)


def test_the_import_contracts_hold() -> None:
    result = _lint_imports(REPO)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert " broken." in result.stdout and "0 broken" in result.stdout


def test_a_core_module_that_imports_a_shell_or_a_socket_breaks_the_contracts(tmp_path: Path) -> None:
    shutil.copytree(REPO / PACKAGE, tmp_path / PACKAGE, ignore=shutil.ignore_patterns("__pycache__", "data", "assets"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    (tmp_path / PACKAGE / "core" / "sneaky.py").write_text(
        '"""A core module that opens a socket and reaches into the simulator."""\n'
        "import socket\n\nfrom lander_hil.sim import rig\n")
    result = _lint_imports(tmp_path)
    assert result.returncode != 0
    out = result.stdout
    assert "the control core and the protocol codecs import no shell BROKEN" in out
    assert "lander_hil.core.sneaky -> lander_hil.sim.rig" in out
    assert "is not allowed to import socket" in out and "lander_hil.core.sneaky -> socket" in out


# ------------------------------------------------------------------ private names across modules
def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _defined_private_names(tree: ast.AST) -> set[str]:
    """Private names a module makes itself: defs, classes, assignments (plain, attribute, keyword)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.keyword) and node.arg:
            names.add(node.arg)
        elif isinstance(node, ast.arg):
            names.add(node.arg)
        elif isinstance(node, ast.alias):
            names.add(node.asname or node.name.split(".")[0])
    return {n for n in names if _is_private(n)}


def private_reads(root: Path, package: str = PACKAGE) -> list[str]:
    """'path:line: what' for each read of another module's private name in root/package:

    * `from other.package import _name` (a private name of another package; modules of one package
      may share theirs);
    * `obj._name` / `getattr(obj, "_name")` where `obj` is not `self`/`cls` and `_name` is made by
      another module of the package and not by the reading one (what a module makes itself, it may
      read on any object: the check cannot know types, so it judges by who defines the name).
    """
    trees = {p: ast.parse(p.read_text(encoding="utf-8"), str(p)) for p in sorted((root / package).rglob("*.py"))}
    defined = {p: _defined_private_names(t) for p, t in trees.items()}
    problems: list[str] = []
    for path, tree in trees.items():
        here = _module_name(path, root)
        here_package = here if path.name == "__init__.py" else here.rpartition(".")[0]
        others = set().union(*(names for p, names in defined.items() if p != path))
        where = path.relative_to(root)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                    and node.module.split(".")[0] == package:
                source_package = node.module if (root / Path(*node.module.split(".")) / "__init__.py").exists() \
                    else node.module.rpartition(".")[0]
                for alias in node.names:
                    if _is_private(alias.name) and source_package != here_package:
                        problems.append(f"{where}:{node.lineno}: imports {node.module}.{alias.name}")
                continue
            attr = None
            if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
                owner, attr = node.value, node.attr
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                    and node.func.id in ("getattr", "hasattr") and len(node.args) >= 2 \
                    and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
                owner, attr = node.args[0], node.args[1].value
            if attr is None or not _is_private(attr):
                continue
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            if attr in others and attr not in defined[path]:
                problems.append(f"{where}:{node.lineno}: reads {ast.unparse(owner)}.{attr}")
    return problems


def test_no_module_reads_a_private_name_of_another() -> None:
    assert private_reads(REPO) == []


def test_the_private_name_check_finds_a_read_and_an_import(tmp_path: Path) -> None:
    pkg = tmp_path / PACKAGE
    for sub in ("world", "rig"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "world" / "physics.py").write_text(
        "class World:\n    def __init__(self):\n        self._pos = (0.0, 0.0, 0.0)\n\n"
        "def _helper():\n    return 1\n")
    (pkg / "world" / "neighbour.py").write_text("from lander_hil.world.physics import _helper\n")  # same package
    (pkg / "rig" / "loop.py").write_text(
        "from lander_hil.world.physics import World, _helper\n\n"
        "def advance(world: World):\n    return world._pos, getattr(world, '_pos'), _helper()\n")
    found = private_reads(tmp_path)
    assert found == [f"{Path(PACKAGE, 'rig', 'loop.py')}:1: imports lander_hil.world.physics._helper",
                     f"{Path(PACKAGE, 'rig', 'loop.py')}:4: reads world._pos",
                     f"{Path(PACKAGE, 'rig', 'loop.py')}:4: reads world._pos"]
