"""A fixed gain on the history entries (or the thrust) of a PPO policy's input, for training only.

Why: Adam moves every first-layer weight by about the learning rate per update, whatever its
gradient's size, so a hidden unit's input changes by about lr x (the sum of |x| over the inputs
whose weights move together).  The frames of an observation history are close copies of the
current frame, so their weights move together: with 8 frames the first layer learns about 8 times
as fast in function space as with one, and a fine-tuned policy loses the precision it started with
(session 9: the robust stage with 8 frames flew the nominal drone 4 times less precisely after
100 k steps than the same stage without history).  A gain g < 1 on the earlier frames divides their
share of that by 1/g.  The other way round, a gain > 1 on one new input (the firmware's thrust,
widened into a trained policy with zero weights) lets its weights matter g times sooner: with the
fine-tuning learning rate its column barely moved in 300 k steps (session 21: 0.003 against the
other columns' 0.09).

The gain is not part of the policy file: `export.network_from_checkpoint` folds it into the first
layer's weights (W x diag(g)), so an exported policy reads the raw observation as every other
one does, and a policy file loaded into a run with a gain is unfolded (W / g).
"""

from __future__ import annotations

from typing import Any, Sequence

#: The state-dict key of the gains in an SB3 PPO policy (its shared features extractor).
GAINS_KEY = "features_extractor.gains"


#: Largest thrust input gain: beyond it one input would swamp the first layer's others.
MAX_THRUST_GAIN = 100.0


def input_gains(layout: Sequence[str], history_gain: float, thrust_gain: float = 1.0) -> list[float]:
    """One gain per entry of a policy input `layout`: 1 for the current frame, `history_gain` for
    the entries of earlier frames (``<entry>@t-<j>``), times `thrust_gain` for the thrust's."""
    if isinstance(history_gain, bool) or not isinstance(history_gain, (int, float)) \
            or not 0.0 < float(history_gain) <= 1.0:
        raise ValueError(f"history_input_gain must be a number in (0, 1], got {history_gain!r}")
    if isinstance(thrust_gain, bool) or not isinstance(thrust_gain, (int, float)) \
            or not 1.0 <= float(thrust_gain) <= MAX_THRUST_GAIN:
        raise ValueError(f"thrust_input_gain must be a number in [1, {MAX_THRUST_GAIN:g}], got {thrust_gain!r}")
    return [(float(history_gain) if "@t-" in name else 1.0) * (float(thrust_gain) if name.split("@")[0] == "thrust" else 1.0)
            for name in layout]


def _input_gain_class() -> type:
    """The SB3 features extractor, built on first use: this module is imported by `export`, which
    must work where stable-baselines3 (the train extra) is not installed."""
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class InputGain(BaseFeaturesExtractor):
        """Flattens the observation and multiplies each entry by its fixed gain (a buffer, saved
        with the weights so that an exported file can fold it in)."""

        def __init__(self, observation_space: Any, gains: Sequence[float]) -> None:
            size = int(observation_space.shape[0])
            if len(gains) != size:
                raise ValueError(f"InputGain: {len(gains)} gains for a {size}-entry observation")
            super().__init__(observation_space, features_dim=size)
            self.register_buffer("gains", torch.tensor([float(g) for g in gains], dtype=torch.float32))

        def forward(self, observations: "torch.Tensor") -> "torch.Tensor":
            return observations.flatten(1) * self.gains

    InputGain.__module__ = __name__        # pickled by reference (a checkpoint's policy_kwargs) as
    InputGain.__qualname__ = "InputGain"   # lander_hil.policy.input_gain.InputGain
    return InputGain


def __getattr__(name: str) -> Any:
    if name == "InputGain":
        cls = _input_gain_class()
        globals()["InputGain"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
