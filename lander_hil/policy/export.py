"""Export a stable-baselines3 checkpoint (TD3, SAC or PPO) to a `model.pt` policy file.

Only two things are read from the SB3 zip, and neither is unpickled: the ``data`` entry as plain
JSON (timesteps, seed, the readable part of ``policy_kwargs``) and ``policy.pth`` with
``torch.load(weights_only=True)`` (tensors only).  The actor's layers are copied into
`network.PolicyNetwork`, which is what the TorchScript file holds:

* TD3 (and DDPG): ``actor.mu.{0,2,...}`` Linear layers ending in a tanh;
* SAC: ``actor.latent_pi.*`` then ``actor.mu``; the deterministic action is tanh(mu);
* PPO: ``mlp_extractor.policy_net.*`` then ``action_net``; the deterministic action is the mean,
  clipped to [-1, 1] as SB3's ``predict`` clips it.

The env settings a policy depends on (action scale, control rate) are not in an SB3 zip: they
come from the training run's ``run.json`` (written by `lander-hil train` next to its checkpoints),
or from explicit arguments.
"""

from __future__ import annotations

import io
import json
import re
import zipfile
from pathlib import Path
from typing import Any, Mapping

from lander_hil.core.feedforward import PadFeedforward
from lander_hil.core.observation import (HISTORY_FRAMES_MAX, POLICY_INPUT_LAYOUTS, THRUST_FILTER_TAU_S,
                                         policy_input_bounds,
                                         policy_input_layout)
from lander_hil.policy.model_file import PolicyFileError, PolicyMetadata, TrainingInfo, save_policy
from lander_hil.policy.network import PolicyNetwork

#: File that `lander-hil train` writes in its output folder: the run's env and algorithm settings.
RUN_FILE = "run.json"

_ACTOR_PREFIXES: dict[str, tuple[str, str | None, str]] = {
    # algorithm: (hidden-layer prefix, head prefix or None if the head is the last hidden entry, bound)
    "td3": ("actor.mu.", None, "tanh"),
    "sac": ("actor.latent_pi.", "actor.mu.", "tanh"),
    "ppo": ("mlp_extractor.policy_net.", "action_net.", "clip"),
}


class ExportError(PolicyFileError):
    """A checkpoint that cannot be turned into a policy file (says why)."""


def find_run_file(checkpoint: Path) -> Path | None:
    """`run.json` in the checkpoint's folder or the one above it (runs/NAME/checkpoints/x.zip)."""
    for folder in (checkpoint.parent, checkpoint.parent.parent):
        candidate = folder / RUN_FILE
        if candidate.is_file():
            return candidate
    return None


def _read_checkpoint(checkpoint: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(data JSON, policy state dict) of an SB3 zip, without unpickling anything."""
    import torch

    if not checkpoint.is_file():
        raise ExportError(f"no checkpoint at {checkpoint}")
    if not zipfile.is_zipfile(checkpoint):
        raise ExportError(f"{checkpoint} is not a stable-baselines3 checkpoint (not a zip archive)")
    with zipfile.ZipFile(checkpoint) as zf:
        names = set(zf.namelist())
        if "policy.pth" not in names or "data" not in names:
            raise ExportError(f"{checkpoint} is not a stable-baselines3 checkpoint "
                              f"(no policy.pth/data entries; it has {sorted(names)[:5]})")
        try:
            data = json.loads(zf.read("data"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ExportError(f"{checkpoint}: its 'data' entry is not JSON: {exc}") from None
        buf = io.BytesIO(zf.read("policy.pth"))
    try:
        state = torch.load(buf, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - weights_only refuses anything but tensors
        raise ExportError(f"{checkpoint}: policy.pth is not a plain tensor state dict: {exc}") from None
    if not isinstance(state, Mapping):
        raise ExportError(f"{checkpoint}: policy.pth holds {type(state).__name__}, not a state dict")
    return data, dict(state)


def detect_algorithm(state: Mapping[str, Any]) -> str:
    """'td3', 'sac' or 'ppo' from the actor's parameter names."""
    # SAC's head is also called actor.mu, so look for its latent_pi first; TD3's mu is a Sequential.
    for algo, marker in (("sac", "actor.latent_pi.0.weight"), ("ppo", "mlp_extractor.policy_net.0.weight"),
                         ("td3", "actor.mu.0.weight")):
        if marker in state:
            return algo
    raise ExportError("the checkpoint's policy has no TD3, SAC or PPO actor "
                      f"(parameters start with {sorted({k.split('.')[0] for k in state})})")


def _layers(state: Mapping[str, Any], algo: str) -> list[tuple[Any, Any]]:
    prefix, head, _ = _ACTOR_PREFIXES[algo]
    idx = sorted({int(m.group(1)) for k in state if (m := re.match(re.escape(prefix) + r"(\d+)\.weight$", k))})
    layers = [(state[f"{prefix}{i}.weight"], state[f"{prefix}{i}.bias"]) for i in idx]
    if head is not None:
        layers.append((state[f"{head}weight"], state[f"{head}bias"]))
    return layers


def _activation_ok(data: Mapping[str, Any], algo: str) -> None:
    kwargs = data.get("policy_kwargs") or {}
    act = kwargs.get("activation_fn") if isinstance(kwargs, Mapping) else None
    name = str(act) if act is not None else ("Tanh (PPO's default)" if algo == "ppo" else "ReLU")
    if "ReLU" not in name:
        raise ExportError(f"the checkpoint's actor uses {name} activations; the policy file's network "
                          "is the paper's ReLU MLP (train with `lander-hil train`, which sets ReLU)")


def checkpoint_steps(checkpoint: str | Path) -> int:
    """The env steps a stable-baselines3 checkpoint was trained for (its num_timesteps)."""
    return int(_read_checkpoint(Path(checkpoint))[0].get("num_timesteps") or 0)


def network_from_checkpoint(checkpoint: str | Path) -> tuple[PolicyNetwork, dict[str, Any]]:
    """The actor as a PolicyNetwork, and facts about the checkpoint (algorithm, timesteps, seed)."""
    import torch

    checkpoint = Path(checkpoint)
    data, state = _read_checkpoint(checkpoint)
    algo = detect_algorithm(state)
    _activation_ok(data, algo)
    layers = _layers(state, algo)
    from lander_hil.policy.input_gain import GAINS_KEY

    if algo == "ppo" and GAINS_KEY in state and layers:
        # trained with input gains (policy/input_gain.py): fold them into the first layer, so that the
        # file reads the raw observation
        w, b = layers[0]
        gains = state[GAINS_KEY].float()
        if gains.shape[0] != w.shape[1]:
            raise ExportError(f"{checkpoint}: {gains.shape[0]} input gains for a {w.shape[1]}-input first layer")
        layers[0] = (w.float() * gains[None, :], b)
    if len(layers) < 2:
        raise ExportError(f"{checkpoint}: the {algo} actor has {len(layers)} layer(s); expected an MLP")
    sizes = [int(w.shape[0]) for w, _ in layers[:-1]]
    in_size = int(layers[0][0].shape[1])
    out_size = int(layers[-1][0].shape[0])
    frames = sorted({len(layout) for layout in POLICY_INPUT_LAYOUTS})
    if not any(in_size % f == 0 and in_size // f <= HISTORY_FRAMES_MAX for f in frames) or out_size != 3:
        raise ExportError(f"{checkpoint}: the actor maps {in_size} inputs to {out_size} outputs; a landing "
                          f"policy maps {' or '.join(map(str, frames))} observations (or up to {HISTORY_FRAMES_MAX} "
                          "frames of them) to 3 actions")
    net = PolicyNetwork(hidden_sizes=sizes, observation_size=in_size, output_bound=_ACTOR_PREFIXES[algo][2])
    with torch.no_grad():
        for lin, (w, b) in zip(net.linear_layers(), layers):
            if tuple(lin.weight.shape) != tuple(w.shape):
                raise ExportError(f"{checkpoint}: layer shape {tuple(w.shape)} does not chain "
                                  f"(expected {tuple(lin.weight.shape)})")
            lin.weight.copy_(w.float())
            lin.bias.copy_(b.float())
    facts = {"algorithm": algo, "steps": int(data.get("num_timesteps") or 0),
             "seed": data.get("seed"), "hidden_sizes": sizes, "observation_size": in_size}
    return net.eval(), facts


def export_checkpoint(checkpoint: str | Path, out: str | Path, *, run_file: str | Path | None = None,
                      action_scale_m: float | None = None, control_rate_hz: float | None = None,
                      notes: str = "", pad_feedforward: PadFeedforward | None | str = "run") -> Path:
    """Write `out` (a policy file) from an SB3 checkpoint; return its path.

    Settings come from `run_file` (default: the run's run.json found next to the checkpoint);
    explicit `action_scale_m`/`control_rate_hz` override it, and are required without one; so does
    `pad_feedforward` (a PadFeedforward or None; "run": the run's own).
    """
    checkpoint = Path(checkpoint)
    net, facts = network_from_checkpoint(checkpoint)
    run: dict[str, Any] = {}
    rf = Path(run_file) if run_file is not None else find_run_file(checkpoint)
    if rf is not None:
        try:
            run = json.loads(Path(rf).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ExportError(f"cannot read the run settings {rf}: {exc}") from None
    env = run.get("env", {})
    scale = action_scale_m if action_scale_m is not None else env.get("action_scale_m")
    rate = control_rate_hz if control_rate_hz is not None else env.get("policy_rate_hz")
    if scale is None or rate is None:
        raise ExportError(f"no {RUN_FILE} next to {checkpoint} says which action scale and policy rate the "
                          "policy was trained with; pass --action-scale-m and --control-rate-hz")
    seed = run.get("seed", facts["seed"])
    init = run.get("init_from") or {}
    steps = facts["steps"] + int(init.get("steps", 0))
    auto_notes = f"exported from {checkpoint.name}"
    if init:
        auto_notes += (f"; fine-tuned for {facts['steps']} steps from {init.get('checkpoint')} "
                       f"({init.get('steps')} steps, trained by: {init.get('command')})")
    from lander_hil.policy.env import RANDOMISATION_KEYS

    randomisation = {k: env[k] for k in RANDOMISATION_KEYS if k in env} or None
    training = TrainingInfo(algorithm=run.get("algorithm", facts["algorithm"]),
                            command=run.get("command", f"(checkpoint {checkpoint.name})"),
                            seed=int(seed) if seed is not None else -1, steps=steps,
                            notes=(notes + "; " if notes else "") + auto_notes, randomisation=randomisation)
    observes_offset = bool(env.get("observe_setpoint_offset", False))
    frames = int(env.get("history_frames", 1))
    observes_thrust = bool(env.get("observe_thrust", False))
    layout = policy_input_layout(observes_offset, frames, observes_thrust)
    if len(layout) != facts["observation_size"]:
        raise ExportError(f"{checkpoint}: the actor takes {facts['observation_size']} inputs, but its run settings "
                          f"say the policy observes {len(layout)} (observe_setpoint_offset: {observes_offset}, "
                          f"history_frames: {frames}, observe_thrust: {observes_thrust}): wrong run.json for "
                          "this checkpoint?")
    meta = PolicyMetadata(action_scale_m=float(scale), control_rate_hz=float(rate), training=training,
                          observation_layout=layout,
                          observation_bounds=tuple(float(b) for b in policy_input_bounds(layout)),
                          action_filter_tau_s=float(env.get("action_filter_tau_s", 0.0)),
                          pad_feedforward=_pad_feedforward(env) if pad_feedforward == "run" else pad_feedforward,
                          thrust_filter_tau_s=float(env.get("thrust_filter_tau_s", THRUST_FILTER_TAU_S))
                          if observes_thrust else None,
                          hidden_sizes=tuple(facts["hidden_sizes"]),
                          output_bound=_ACTOR_PREFIXES[facts["algorithm"]][2])
    return save_policy(net, out, meta)


def _pad_feedforward(env: dict[str, Any]) -> PadFeedforward | None:
    """The run's pad feedforward from its env settings (a run before format 5 has none)."""
    try:
        return PadFeedforward.from_settings(env.get("pad_feedforward_gain_s2", 0.0), env.get("pad_feedforward_window_s"),
                                            env.get("pad_feedforward_max_accel_mps2"))
    except ValueError as exc:
        raise ExportError(f"run settings: {exc}") from None
