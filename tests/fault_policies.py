"""Learned policies that fly badly on purpose, for the runtime-assurance tests.

`BangBang` throws its setpoint from one side to the other at the period that excites the
attitude loop most, a stand-in for a policy that has learned to resonate with a drone it was
not trained on.  `destabilising` and `destabilising_assured` are `--controller MODULE:FACTORY`
factories for `lander-hil fly --dry-run` (plain, and inside the flight's envelope).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from lander_hil.core.observation import OBSERVATION_LAYOUT

#: Decisions (at 25 Hz) per half period of the bang-bang.
HALF_PERIOD_DECISIONS = 6


class BangBang:
    """Setpoint +-1 action along x, switching every HALF_PERIOD_DECISIONS decisions."""

    def __init__(self) -> None:
        self.metadata = SimpleNamespace(action_scale_m=0.5, control_rate_hz=25.0, observation_layout=OBSERVATION_LAYOUT)
        self.calls = 0

    def act(self, observation: np.ndarray) -> np.ndarray:
        self.calls += 1
        side = 1.0 if (self.calls // HALF_PERIOD_DECISIONS) % 2 == 0 else -1.0
        return np.array([side, 0.0, 0.0])


def destabilising(flight):  # noqa: ANN001, ANN201
    from lander_hil.core.controllers import PolicyController

    return PolicyController(BangBang())


def destabilising_assured(flight):  # noqa: ANN001, ANN201
    from lander_hil.core.assurance import assured

    return assured(destabilising(flight), flight)
