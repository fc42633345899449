"""Test-wide settings."""

import pytest

from lander_hil.core.pilot import Pilot


@pytest.fixture(autouse=True)
def _strict_mission_transitions(monkeypatch: pytest.MonkeyPatch) -> None:
    """A mission transition the Pilot's table does not allow is a bug: fail the test that makes it."""
    monkeypatch.setattr(Pilot, "strict_transitions", True)
