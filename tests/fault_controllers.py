"""Controllers that fail on purpose, for the safety tests (`--controller fault_controllers:raising`).

Each flies the tracker for `FAIL_AFTER_S` seconds of commands, then fails the way a broken
controller would: an exception, a non-finite setpoint, SLOW_CALL_S per call, or a call that never
returns.  `write_policy_file` makes TorchScript policy files that are slow or hang for ever.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from lander_hil.core.controllers import TrackerController
from lander_hil.types import PositionSetpoint

FAIL_AFTER_S = 1.0
#: What the slow controller takes per call once it has turned slow (s): the issue's 40-50 ms policy.
SLOW_CALL_S = 0.045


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
            if self.mode == "slow":      # computes for SLOW_CALL_S, as a too-big policy does
                until = time.thread_time() + SLOW_CALL_S
                while time.thread_time() < until:
                    pass
                return super().command(now, drone, pad)
            if self.mode == "hang":
                while True:   # pure Python: holds the GIL but for the interpreter's switch interval
                    pass
            return PositionSetpoint(float("nan"), 0.0, 1.0, 0.0)
        return super().command(now, drone, pad)


def raising(flight):  # noqa: ANN001, ANN201
    return _Failing(flight, "raise")


def non_finite(flight):  # noqa: ANN001, ANN201
    return _Failing(flight, "nan")


def slow(flight):  # noqa: ANN001, ANN201
    return _Failing(flight, "slow")


def hanging(flight):  # noqa: ANN001, ANN201
    return _Failing(flight, "hang")


def write_policy_file(path: Path, *, hang_after_calls: int | None = None, busy_matmuls: int = 0) -> Path:
    """A TorchScript policy file the loader accepts (a graph, not the plain MLP: it always runs the
    graph).  `hang_after_calls`: the graph loops for ever from that call on (inside torch, where no
    Python signal handler can run); `busy_matmuls`: each call multiplies 256x256 matrices that often."""
    import torch

    from lander_hil.core.observation import OBSERVATION_BOUNDS, OBSERVATION_LAYOUT
    from lander_hil.policy.model_file import FORMAT_VERSION, METADATA_NAME

    class Faulty(torch.nn.Module):
        def __init__(self, hang_after: int, matmuls: int) -> None:
            super().__init__()
            self.head = torch.nn.Linear(len(OBSERVATION_LAYOUT), 3)
            self.calls = 0
            self.hang_after = hang_after
            self.matmuls = matmuls

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            self.calls += 1
            if self.hang_after >= 0 and self.calls > self.hang_after:
                i = 0
                y = x
                while i >= 0:
                    y = torch.tanh(y)
                    i += 1
            out = torch.tanh(self.head(x)) * 0.0    # hover where it is
            if self.matmuls > 0:
                m = torch.ones(256, 256) * 0.001
                for _ in range(self.matmuls):
                    m = m @ m
                out = out + 0.0 * m.sum()
            return out

    module = torch.jit.script(Faulty(-1 if hang_after_calls is None else hang_after_calls, busy_matmuls))
    meta = {"format_version": FORMAT_VERSION, "observation_layout": list(OBSERVATION_LAYOUT),
            "observation_bounds": list(OBSERVATION_BOUNDS), "action_scale_m": 0.5, "control_rate_hz": 25.0,
            "hidden_sizes": [64], "output_bound": "tanh", "action_size": 3,
            "training": {"algorithm": "none", "command": "tests/fault_controllers.py", "seed": 0, "steps": 0,
                         "date": "2026-01-01", "notes": "fault injection"}}
    torch.jit.save(module, str(path), _extra_files={METADATA_NAME: json.dumps(meta)})
    return path
