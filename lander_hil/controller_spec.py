"""Which controller flies: the choice a user names (`--controller`, `--policy`), built per flight.

Evaluation takes a controller, it does not load policy files: an `EpisodeTask` carries a
`ControllerSpec` (plain data, picklable, so it crosses to worker processes and Ray nodes) and the
worker calls `spec.build(flight)` to get the `Controller` it flies.  Loading and checking a policy
file happens here, on the side that knows about policies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lander_hil.config.flight import FlightConfig
from lander_hil.core.controllers import Controller, PolicyController, TrackerController

__all__ = ["CONTROLLERS", "ControllerSpec", "build_controller"]

#: The controllers a user can name.
CONTROLLERS = ("tracker", "policy")


def build_controller(kind: str, flight: FlightConfig, policy_path: str | None = None,
                     policy: Any | None = None) -> Controller:
    """The controller named `kind` for this flight.  A policy is `policy` (already loaded) or loaded
    from `policy_path` (default: the flight's controller.policy.model_path) and flies inside the
    flight's runtime assurance (core/assurance.py) unless the flight turns it off."""
    if kind == "tracker":
        return TrackerController(flight.controller.tracker)
    if kind == "policy":
        if policy is None:
            path = policy_path or flight.controller.policy.model_path
            if not path:
                raise ValueError("the policy controller needs a model file (--policy model.pt)")
            from lander_hil.policy.model_file import load_policy
            policy = load_policy(path)
        from lander_hil.core.assurance import assured
        return assured(PolicyController(policy), flight)
    raise ValueError(f"unknown controller {kind!r}; known: {', '.join(CONTROLLERS)}")


@dataclass(frozen=True)
class ControllerSpec:
    """A controller by name, and the policy file it loads (policy only); `build` makes one per flight."""

    kind: str
    policy_path: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.kind!r}; known: {', '.join(CONTROLLERS)}")
        if self.kind != "policy" and self.policy_path is not None:
            raise ValueError(f"a policy file is only used with the policy controller, not {self.kind!r}")

    def build(self, flight: FlightConfig) -> Controller:
        """A fresh controller for one episode of `flight` (a policy file is read here, in the worker)."""
        return build_controller(self.kind, flight, self.policy_path)
