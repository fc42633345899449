"""Shipped data is found by name from any folder, never outside its own folder, and a user's file wins."""

from __future__ import annotations

from pathlib import Path

import pytest

from lander_hil.shipped import SHIPPED_FOLDERS, find_shipped, resolve_user_or_shipped, shipped_names

REPO = Path(__file__).resolve().parents[1]


def test_every_shipped_folder_is_a_package_with_its_files() -> None:
    for folder in SHIPPED_FOLDERS:
        assert (REPO / folder / "__init__.py").is_file(), f"{folder}/ needs an __init__.py (editable installs)"
        assert shipped_names(folder) == sorted(p.stem for p in (REPO / folder).glob("*.yaml"))


@pytest.mark.parametrize("name", ["spl", "SPL", "spl.yaml", "flights/spl.yaml"])
def test_a_shipped_flight_by_any_of_its_names(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert find_shipped("flights", name) == REPO / "flights" / "spl.yaml"


@pytest.mark.parametrize("name", ["../firmware_params/mocap_pid_kalman", "flights/../drones/cf2", "/etc/passwd",
                                  "", "nope", "__init__"])
def test_nothing_outside_the_folder_and_nothing_that_is_not_shipped(name: str) -> None:
    assert find_shipped("flights", name) is None


def test_a_users_file_wins_and_an_unknown_folder_is_a_bug(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "spl").write_text("scenario: spl\n")
    assert resolve_user_or_shipped("flights", "spl") == Path("spl")
    assert resolve_user_or_shipped("flights", "lmpl") == REPO / "flights" / "lmpl.yaml"
    with pytest.raises(ValueError, match="not a shipped folder"):
        find_shipped("models", "x")
