"""Controllers that fail on purpose, for the safety tests (`--controller fault_controllers:raising`).

Each flies the tracker for `FAIL_AFTER_S` seconds of commands, then fails the way a broken
controller would: an exception, or a non-finite setpoint.
"""

from __future__ import annotations

from lander_hil.core.controllers import TrackerController
from lander_hil.core.types import PositionSetpoint

FAIL_AFTER_S = 1.0


class _Failing(TrackerController):
    def __init__(self, flight, mode: str) -> None:  # noqa: ANN001
        super().__init__(flight.controller.tracker)
        self.mode = mode
        self._first: float | None = None

    def command(self, now, drone, pad):  # noqa: ANN001, ANN201
        self._first = now if self._first is None else self._first
        if now - self._first >= FAIL_AFTER_S:
            if self.mode == "raise":
                raise RuntimeError("injected controller failure")
            return PositionSetpoint(float("nan"), 0.0, 1.0, 0.0)
        return super().command(now, drone, pad)


def raising(flight):  # noqa: ANN001, ANN201
    return _Failing(flight, "raise")


def non_finite(flight):  # noqa: ANN001, ANN201
    return _Failing(flight, "nan")
