"""The Lander.AI actor network as a plain torch module (paper, "Lander.AI Agent Architecture").

15 normalised observations (18 with the setpoint offset, policy file format 3) -> ReLU(FC 512) -> ReLU(FC 512) -> ReLU(FC 256) -> ReLU(FC 128) -> FC 3,
bounded to [-1, 1].  The same module is what `model.pt` holds (TorchScript), whatever algorithm
trained the weights: the exporter copies an SB3 actor's layers into it, so the flight service
never needs stable-baselines3.
"""

from __future__ import annotations

from typing import Literal, Sequence

import torch
from torch import nn

from lander_hil.core.observation import OBSERVATION_SIZE

#: The paper's hidden layer widths ("512x2, 256, and 128").
PAPER_HIDDEN_SIZES: tuple[int, ...] = (512, 512, 256, 128)
#: Action size of the paper (dp); the observation's, OBSERVATION_SIZE, is core/observation.py's.
ACTION_SIZE = 3

#: How the last layer is bounded to [-1, 1]: "tanh" (TD3, SAC: the actor squashes) or "clip"
#: (PPO: the Gaussian mean is clipped to the action box, as SB3's predict() does).
OutputBound = Literal["tanh", "clip"]


class PolicyNetwork(nn.Module):
    """MLP actor: normalised observation (batch, observation_size) -> action (batch, 3) in [-1, 1]."""

    def __init__(self, hidden_sizes: Sequence[int] = PAPER_HIDDEN_SIZES,
                 observation_size: int = OBSERVATION_SIZE, action_size: int = ACTION_SIZE,
                 output_bound: OutputBound = "tanh") -> None:
        super().__init__()
        if not hidden_sizes or any(int(h) <= 0 for h in hidden_sizes):
            raise ValueError(f"hidden_sizes must be positive layer widths, got {list(hidden_sizes)}")
        if output_bound not in ("tanh", "clip"):
            raise ValueError(f"output_bound must be 'tanh' or 'clip', got {output_bound!r}")
        layers: list[nn.Module] = []
        width = observation_size
        for h in hidden_sizes:
            layers += [nn.Linear(width, int(h)), nn.ReLU()]
            width = int(h)
        self.hidden = nn.Sequential(*layers)
        self.head = nn.Linear(width, action_size)
        self.use_tanh = output_bound == "tanh"

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        out = self.head(self.hidden(observation))
        if self.use_tanh:
            return torch.tanh(out)
        return torch.clamp(out, -1.0, 1.0)

    def linear_layers(self) -> list[nn.Linear]:
        """The Linear layers in order, hidden first then the head (what an exporter fills in)."""
        return [m for m in self.hidden if isinstance(m, nn.Linear)] + [self.head]
