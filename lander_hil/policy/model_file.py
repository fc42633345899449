"""`model.pt`: a TorchScript actor that carries its own contract, and its safe loader.

A policy file is a TorchScript archive (`torch.jit.save`) of `policy.network.PolicyNetwork`, with
one JSON document in the archive's extra files (`extra/lander_hil_policy.json`):

* ``format_version`` - this module's `FORMAT_VERSION` (or one of `READABLE_FORMAT_VERSIONS`); any
  other is refused, so an older lander-hil never flies a file whose contract it does not know;
* ``observation_layout`` and ``observation_bounds`` - the names and clip bounds the policy was
  trained on; they must be a layout `core.observation.policy_input_structure` knows, with its bounds,
  or the policy would see wrongly scaled inputs: the paper's 15 entries, or (version 3) those
  followed by the setpoint offset the controller is flying (``offset_x/y/z``, the action filter's
  state), (version 6) either frame ending in the firmware's ``thrust`` (its collective thrust
  command as a fraction of full scale, low-passed: the drone must report ``stabilizer.thrust``), and
  (version 4) followed by the frames of the policy's earlier decisions (``<entry>@t-<j>``, newest
  first: an observation history, the controller keeps it);
* ``action_scale_m`` - setpoint = drone position + action_scale_m * action (m per unit action);
* ``control_rate_hz`` - how often the policy was queried in training (setpoints held between);
* ``action_filter_tau_s`` (version 2) - the time constant (s) of the first-order low-pass its
  setpoint offset ``action_scale_m * action`` goes through, every control tick (100 Hz), before it is
  added to the drone's latest position; 0 = no filter, the setpoint held between evaluations as in
  version 1.  The policy was trained with this filter in its loop, so it is part of the policy: a
  slow-motor, heavy drone's attitude loop is not stirred by the 25 Hz steps of the raw action;
* ``pad_feedforward`` (version 5) - ``{gain_s2, window_s, max_accel_mps2}``: the setpoint also leads
  the pad by gain_s2 times its acceleration fitted over the last window_s of its poses, clamped
  (core/feedforward.py); absent = none.  An older lander-hil refuses such a file rather than fly
  it without the lead it was chosen (or trained) with;
* ``thrust_filter_tau_s`` (version 6, with a layout that observes the thrust, and only then) - the
  time constant (s) of the low-pass the controller runs the firmware's thrust reports through before
  the policy sees them: part of what it was trained on;
* ``hidden_sizes``, ``output_bound`` - the network's shape (for the fast inference path);
* ``training`` - how it was made: command, algorithm, seed, steps, date, and free-form notes.

Why TorchScript and not a pickle: `torch.jit.load` rebuilds a graph and tensors, it never runs
Python code from the file, whereas `torch.load(weights_only=False)` unpickles arbitrary objects.
A plain `torch.save` file, an SB3 zip or a state_dict is detected and refused with a message that
says what it is and how to export a real policy file.

Inference: `LoadedPolicy.act` evaluates the MLP with numpy on one thread from the weights it read
out of the TorchScript module; the loader checks on probe inputs that this agrees with the
TorchScript graph itself, and falls back to running the graph if it does not (a file whose graph
is not the plain MLP its parameters suggest).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import threading
import time
import warnings
import zipfile
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from lander_hil.core.feedforward import PadFeedforward
from lander_hil.core.observation import (OBSERVATION_BOUNDS, OBSERVATION_LAYOUT, THRUST_FILTER_TAU_MAX_S,
                                         policy_input_bounds,
                                         policy_input_structure)

__all__ = ["FORMAT_VERSION", "READABLE_FORMAT_VERSIONS", "METADATA_NAME", "SHIPPED_MODEL_PATH", "SHIPPED_POLICIES", "PolicyFileError", "TrainingInfo", "PolicyMetadata",
           "LoadedPolicy", "load_policy", "save_policy", "with_pad_feedforward"]

#: Newest version of the policy-file contract (2: ``action_filter_tau_s``; 3: the setpoint offset
#: may be part of the observation; 4: earlier frames may be too).  A file is written with the lowest
#: version that describes it.  5: ``pad_feedforward``.  6: the firmware's thrust may be observed.
FORMAT_VERSION = 6
#: Versions this code reads: a version-1 file (no action filter) flies as it always did.
READABLE_FORMAT_VERSIONS = (1, 2, 3, 4, 5, 6)
#: Name of the metadata entry in the TorchScript archive's extra files.
METADATA_NAME = "lander_hil_policy.json"
#: The trained policy shipped in the package (`lander-hil fly --policy` without a file uses it).
SHIPPED_MODEL_PATH = Path(__file__).resolve().parents[1] / "data" / "model.pt"
#: The policies shipped in the package, by the names `--policy` takes as well as a path:
#: "shipped" (the default: trained over the spread of airframes with the action filter and the pad
#: feedforward; the most precise on the nominal drone too, and lands heavy, weak, slow drones alone;
#: see README, Robustness), "robust" (the same file, its name before it became the default) and
#: "ppo-s6" (the nominal-drone policy that was the default until session 13: the robust recipe's
#: starting point and the baseline of README's older tables).
SHIPPED_POLICIES: dict[str, Path] = {"shipped": SHIPPED_MODEL_PATH,
                                     "robust": SHIPPED_MODEL_PATH,
                                     "ppo-s6": SHIPPED_MODEL_PATH.with_name("model_ppo_s6.pt")}
#: Largest |difference| tolerated between the numpy path and the TorchScript graph on probes.
_PROBE_TOLERANCE = 1e-4
#: Relative tolerance when comparing the file's observation bounds with this code's.
_BOUNDS_RTOL = 1e-6
#: Timed inferences on probe inputs (after the checks): their p99 is compared with the flight's
#: controller budget (safety.controller_budget_s); timing stops early once that p99 is certainly over.
PROBE_TIMING_CALLS = 50
#: Timing rounds: a model is refused only if every round's p99 is over the budget (a busy machine
#: can stretch one round; a slow model is slow every time).
PROBE_TIMING_ROUNDS = 3
#: Each probe inference must answer within this (s): a model that loops for ever is refused instead
#: of hanging the command (the probes run in a thread the command does not wait for).
PROBE_TIMEOUT_S = 10.0

#: Probe threads that never came back (see `probes_stuck`).
_stuck_probes: list[threading.Thread] = []


def probes_stuck() -> bool:
    """Whether a model's probe inference never returned: the process should end with os._exit, as
    the interpreter's shutdown would tear torch down under that thread (an abort)."""
    return any(t.is_alive() for t in _stuck_probes)


@contextmanager
def _quiet_torchscript_deprecation():
    """torch 2.13 marks torch.jit as deprecated; TorchScript is still our file format on purpose."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*torch\.jit\.")
        yield


class PolicyFileError(ValueError):
    """A model file that must not fly: unreadable, not TorchScript, incompatible or corrupt."""


@dataclass(frozen=True, slots=True)
class TrainingInfo:
    """How a policy was made, so a flight log can say exactly which policy flew."""

    algorithm: str
    command: str
    seed: int
    steps: int
    date: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    notes: str = ""
    #: The domain-randomisation ranges it was trained over (`policy.env.RANDOMISATION_KEYS`), when
    #: known; files without it still load (an optional key: no new format version).
    randomisation: dict[str, Any] | None = None


@dataclass(frozen=True, slots=True)
class PolicyMetadata:
    """The contract a policy file carries (see the module docstring)."""

    action_scale_m: float
    control_rate_hz: float
    training: TrainingInfo
    observation_layout: tuple[str, ...] = OBSERVATION_LAYOUT
    observation_bounds: tuple[float, ...] = tuple(float(b) for b in OBSERVATION_BOUNDS)
    hidden_sizes: tuple[int, ...] = (512, 512, 256, 128)
    output_bound: str = "tanh"
    action_size: int = 3
    #: Low-pass time constant (s) of the setpoint offset, 0 = none (see the module docstring).
    action_filter_tau_s: float = 0.0
    #: The setpoint's lead on the pad's acceleration (None: none; format 5).
    pad_feedforward: PadFeedforward | None = None
    #: Time constant (s) of the low-pass on the firmware's thrust it observes (format 6; None: it
    #: observes no thrust).  The policy was trained with it: a file that observes the thrust states it.
    thrust_filter_tau_s: float | None = None
    format_version: int = FORMAT_VERSION

    def to_json(self) -> str:
        doc = asdict(self)
        if self.pad_feedforward is None:
            del doc["pad_feedforward"]
        if self.thrust_filter_tau_s is None:
            del doc["thrust_filter_tau_s"]
        doc["observation_layout"] = list(self.observation_layout)
        doc["observation_bounds"] = list(self.observation_bounds)
        doc["hidden_sizes"] = list(self.hidden_sizes)
        return json.dumps(doc, indent=2, sort_keys=True)

    @staticmethod
    def from_json(text: str, source: str = "<model>") -> "PolicyMetadata":
        """Parse and validate; every problem names the key."""
        try:
            doc = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise PolicyFileError(f"{source}: metadata is not valid JSON: {exc}") from None
        if not isinstance(doc, dict):
            raise PolicyFileError(f"{source}: metadata must be a JSON object")
        version = doc.get("format_version")
        if isinstance(version, bool) or version not in READABLE_FORMAT_VERSIONS:
            readable = ", ".join(str(v) for v in READABLE_FORMAT_VERSIONS)
            raise PolicyFileError(f"{source}: policy file format_version {version!r} is not supported "
                                  f"by this lander-hil (it reads versions {readable}); "
                                  "re-export the policy with this version's `lander-hil export`")
        required = ("action_scale_m", "control_rate_hz", "training", "observation_layout",
                    "observation_bounds", "hidden_sizes", "output_bound", "action_size")
        missing = [k for k in required if k not in doc]
        if missing:
            raise PolicyFileError(f"{source}: metadata lacks {', '.join(missing)}")
        optional = (({"action_filter_tau_s"} if version >= 2 else set()) | ({"pad_feedforward"} if version >= 5 else set())
                    | ({"thrust_filter_tau_s"} if version >= 6 else set()))
        unknown = set(doc) - set(required) - {"format_version"} - optional
        if unknown:
            raise PolicyFileError(f"{source}: metadata has unknown key(s) {sorted(unknown)}")

        def number(key: str, lo: float, hi: float) -> float:
            v = doc[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo < v <= hi:
                raise PolicyFileError(f"{source}: metadata {key}={v!r} must be a number in ({lo:g}, {hi:g}]")
            return float(v)

        scale = number("action_scale_m", 0.0, 2.0)
        rate = number("control_rate_hz", 0.0, 1000.0)
        tau = doc.get("action_filter_tau_s", 0.0)
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not math.isfinite(tau) or not 0.0 <= tau <= 1.0:
            raise PolicyFileError(f"{source}: metadata action_filter_tau_s={tau!r} must be a number of "
                                  "seconds in [0, 1] (0: no filter)")
        thrust_tau = None
        if "thrust_filter_tau_s" in doc:
            thrust_tau = number("thrust_filter_tau_s", 0.0, THRUST_FILTER_TAU_MAX_S)
        feedforward = None
        if "pad_feedforward" in doc:
            ff = doc["pad_feedforward"]
            keys = {"gain_s2", "window_s", "max_accel_mps2"}
            if not (isinstance(ff, dict) and set(ff) == keys
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in ff.values())):
                raise PolicyFileError(f"{source}: metadata pad_feedforward must be an object with the numbers "
                                      f"{sorted(keys)}, got {ff!r}")
            try:
                feedforward = PadFeedforward(float(ff["gain_s2"]), float(ff["window_s"]), float(ff["max_accel_mps2"]))
            except ValueError as exc:
                raise PolicyFileError(f"{source}: metadata {exc}") from None
        layout = doc["observation_layout"]
        bounds = doc["observation_bounds"]
        if not (isinstance(layout, list) and all(isinstance(n, str) for n in layout)):
            raise PolicyFileError(f"{source}: metadata observation_layout must be a list of names")
        if not (isinstance(bounds, list) and len(bounds) == len(layout)
                and all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) and b > 0
                        for b in bounds)):
            raise PolicyFileError(f"{source}: metadata observation_bounds must be {len(layout)} positive numbers")
        hidden = doc["hidden_sizes"]
        if not (isinstance(hidden, list) and hidden and all(isinstance(h, int) and h > 0 for h in hidden)):
            raise PolicyFileError(f"{source}: metadata hidden_sizes must be a list of positive integers")
        if doc["output_bound"] not in ("tanh", "clip"):
            raise PolicyFileError(f"{source}: metadata output_bound {doc['output_bound']!r} must be 'tanh' or 'clip'")
        if doc["action_size"] != 3:
            raise PolicyFileError(f"{source}: metadata action_size {doc['action_size']!r}: "
                                  "a landing policy outputs 3 values (dx, dy, dz)")
        tr = doc["training"]
        try:
            training = TrainingInfo(algorithm=str(tr["algorithm"]), command=str(tr["command"]),
                                    seed=int(tr["seed"]), steps=int(tr["steps"]), date=str(tr["date"]),
                                    notes=str(tr.get("notes", "")),
                                    randomisation=tr.get("randomisation") if isinstance(tr.get("randomisation"), dict) else None)
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"{source}: metadata training must have algorithm, command, seed, "
                                  f"steps and date ({exc!r})") from None
        return PolicyMetadata(action_scale_m=scale, control_rate_hz=rate, training=training,
                              observation_layout=tuple(layout), observation_bounds=tuple(float(b) for b in bounds),
                              hidden_sizes=tuple(hidden), output_bound=doc["output_bound"], action_size=3,
                              action_filter_tau_s=float(tau), pad_feedforward=feedforward,
                              thrust_filter_tau_s=thrust_tau, format_version=int(version))


def check_compatible(meta: PolicyMetadata, source: str = "<model>") -> None:
    """Refuse a policy trained on another observation than the one this code builds."""
    layout = tuple(meta.observation_layout)
    try:
        policy_input_structure(layout)
    except ValueError as exc:
        raise PolicyFileError(f"{source}: trained on an observation layout this lander-hil does not build: {exc}; "
                              "the policy would read the wrong inputs") from None
    if meta.format_version < _version_for_layout(layout):
        what = (f"the paper's {len(OBSERVATION_LAYOUT)} entries only" if meta.format_version < 3
                else "one frame only (earlier frames came with format 4)" if meta.format_version < 4
                else "no thrust (the firmware's thrust came with format 6)")
        raise PolicyFileError(f"{source}: a format-{meta.format_version} policy file observes {what}, but declares "
                              f"{len(layout)} entries: the file is damaged")
    observes_thrust = policy_input_structure(layout)[2]
    if observes_thrust and meta.thrust_filter_tau_s is None:
        raise PolicyFileError(f"{source}: the policy observes the firmware's thrust but the file does not say over "
                              "what time constant it was low-passed (thrust_filter_tau_s): re-export it")
    if not observes_thrust and meta.thrust_filter_tau_s is not None:
        raise PolicyFileError(f"{source}: thrust_filter_tau_s is given but the policy observes no thrust: "
                              "the file is damaged")
    ours = np.asarray(policy_input_bounds(layout), dtype=float)
    theirs = np.asarray(meta.observation_bounds, dtype=float)
    if not np.allclose(theirs, ours, rtol=_BOUNDS_RTOL, atol=0.0):
        diff = [f"{n}: {t:g} vs {o:g}" for n, t, o in zip(layout, theirs, ours) if not math.isclose(t, o, rel_tol=_BOUNDS_RTOL)]
        raise PolicyFileError(f"{source}: trained with other observation bounds ({'; '.join(diff)}): "
                              "the policy would see wrongly scaled inputs")


def _version_for_layout(layout: tuple[str, ...]) -> int:
    offset, frames, thrust = policy_input_structure(layout)
    return 6 if thrust else 4 if frames > 1 else 3 if offset else 1


def required_format_version(meta: PolicyMetadata) -> int:
    """The lowest format that describes `meta`: 4 for a policy that observes earlier frames, 3 for
    one that observes the setpoint offset, else 2 (version 1 has no ``action_filter_tau_s``, which
    every file now states); 5 for one with a pad feedforward; 6 for one that observes the thrust."""
    by_layout = max(2, _version_for_layout(tuple(meta.observation_layout)))
    return max(5, by_layout) if meta.pad_feedforward is not None else by_layout


def save_policy(network: Any, path: str | Path, metadata: PolicyMetadata) -> Path:
    """Script `network` (a PolicyNetwork) and write it with `metadata` as a policy file.

    The file carries the lowest format version that describes it (`required_format_version`), so
    a lander-hil that predates a feature the policy does not use still flies it.  The result is
    loaded back through `load_policy` before this returns, so a file that this function wrote is
    one the flight service accepts.
    """
    import dataclasses

    import torch

    metadata = dataclasses.replace(metadata, format_version=required_format_version(metadata))
    check_compatible(metadata, "export")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _quiet_torchscript_deprecation():
        scripted = torch.jit.script(network.eval())
    return _publish(scripted, path, metadata)


def _publish(module: Any, path: Path, metadata: PolicyMetadata) -> Path:
    """Write the TorchScript `module` with `metadata` to `path` through a temporary file that is
    loaded back first: a file that this module wrote is one the flight service accepts."""
    import torch

    tmp = path.with_name(path.name + ".tmp")
    with _quiet_torchscript_deprecation():
        torch.jit.save(module, str(tmp), _extra_files={METADATA_NAME: metadata.to_json()})
    try:
        load_policy(tmp)  # refuse to publish a file we would not fly
    except PolicyFileError:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)
    return path


def with_pad_feedforward(src: str | Path, out: str | Path, feedforward: PadFeedforward | None,
                         note: str = "") -> Path:
    """Write `src`'s policy (its network unchanged, byte for byte in its weights) to `out` with
    `feedforward` in its contract (None: none), `note` appended to its training notes.  How a
    feedforward chosen for an already trained policy goes into its file (`lander-hil export
    POLICY.pt OUT.pt --pad-feedforward GAIN`); loaded back through `load_policy` before it is kept."""
    import dataclasses

    policy = load_policy(src)
    meta = policy.metadata
    training = meta.training
    if note:
        training = dataclasses.replace(training, notes=(training.notes + "; " if training.notes else "") + note)
    meta = dataclasses.replace(meta, pad_feedforward=feedforward, training=training)
    meta = dataclasses.replace(meta, format_version=required_format_version(meta))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return _publish(policy._module, out, meta)


def _archive_kind(path: Path) -> str:
    """'torchscript', 'pickle' (torch.save/SB3/state_dict zip), 'legacy' (old torch.save), 'other'."""
    with open(path, "rb") as fh:
        head = fh.read(8)
    if not zipfile.is_zipfile(path):
        # torch.save before PyTorch 1.6 wrote a raw pickle stream: protocol 2 starts with 0x80 0x02.
        return "legacy" if head[:1] == b"\x80" else "other"
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
    if any("/code/" in n for n in names) and any(n.endswith("constants.pkl") for n in names):
        return "torchscript"
    if any(n.endswith("data.pkl") for n in names):
        return "pickle"
    if "policy.pth" in names or "data" in names:
        return "sb3"
    return "other"


class LoadedPolicy:
    """A checked policy, ready to run: `act(observation (15,) or (18,)) -> action (3,) in [-1, 1]`."""

    def __init__(self, module: Any, metadata: PolicyMetadata, path: Path) -> None:
        self.metadata = metadata
        self.path = path
        self._module = module
        self._layers: list[tuple[np.ndarray, np.ndarray]] | None = None
        self.uses_fast_path = False
        self._size = len(metadata.observation_layout)
        #: p99 (s) of `act` on the loader's timed probes, and how many were timed
        self.inference_p99_s: float | None = None
        self.inference_probes = 0
        self.calls_answered = 0       # inferences that returned (the loader watches its probes' progress)

    # -- inference ---------------------------------------------------------------------
    def act(self, observation: np.ndarray) -> np.ndarray:
        """Action in [-1, 1]^3 for one normalised observation of the file's layout (core/observation.py).

        Raises ValueError for a wrong shape or a non-finite entry: nothing silent reaches a drone.
        """
        obs = np.asarray(observation, dtype=np.float32)
        if obs.shape != (self._size,):
            raise ValueError(f"policy input must be a ({self._size},) observation, got shape {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("policy input has non-finite entries")
        if self._layers is not None:
            out = self._numpy_forward(obs)
        else:
            out = self._graph_forward(obs[None, :])[0]
        return out

    def _numpy_forward(self, x: np.ndarray) -> np.ndarray:
        layers = self._layers
        assert layers is not None
        for w, b in layers[:-1]:
            x = w @ x
            x += b
            np.maximum(x, 0.0, out=x)
        w, b = layers[-1]
        y = w @ x + b
        self.calls_answered += 1
        return np.tanh(y) if self.metadata.output_bound == "tanh" else np.clip(y, -1.0, 1.0)

    def _graph_forward(self, batch: np.ndarray) -> np.ndarray:
        import torch

        with torch.inference_mode():
            out = self._module(torch.from_numpy(np.ascontiguousarray(batch, dtype=np.float32)))
        self.calls_answered += 1
        return out.numpy().astype(np.float32, copy=False)

    # -- checks --------------------------------------------------------------------------
    def _probe(self) -> None:
        """Check shapes and values on probe inputs, then enable the numpy path if it agrees."""
        src = str(self.path)
        rng = np.random.default_rng(0)
        probes = np.concatenate([np.zeros((1, self._size)), np.ones((1, self._size)),
                                 -np.ones((1, self._size)),
                                 rng.uniform(-1, 1, (5, self._size))]).astype(np.float32)
        try:
            out = self._graph_forward(probes[:1])
        except Exception as exc:  # noqa: BLE001 - any failure here means the file cannot fly
            raise PolicyFileError(f"{src}: the model does not accept a (1, {self._size}) observation batch: "
                                  f"{str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}") from None
        if out.shape != (1, self.metadata.action_size):
            raise PolicyFileError(f"{src}: the model returns shape {tuple(out.shape)} for a (1, {self._size}) "
                                  f"input; a landing policy must return (1, {self.metadata.action_size})")
        graph = np.concatenate([self._graph_forward(p[None, :]) for p in probes])
        if not np.isfinite(graph).all():
            raise PolicyFileError(f"{src}: the model returns non-finite actions on probe inputs (corrupt weights?)")
        if np.abs(graph).max() > 1.0 + 1e-6:
            raise PolicyFileError(f"{src}: the model returns actions outside [-1, 1] "
                                  f"(max |a| = {np.abs(graph).max():.3g}); it must end in a tanh or a clip")
        layers = self._extract_layers()
        if layers is None:
            return
        self._layers = layers
        fast = np.stack([self._numpy_forward(p.copy()) for p in probes])
        if np.abs(fast - graph).max() <= _PROBE_TOLERANCE:
            self.uses_fast_path = True
        else:
            self._layers = None

    def _time_inference(self, budget_s: float | None) -> None:
        """Time `act` as it will fly on PROBE_TIMING_CALLS probe inputs, up to PROBE_TIMING_ROUNDS
        times while over `budget_s`; the best round's p99 (s) is kept.

        The figure is the calling thread's CPU time, what the model itself costs: on a shared
        machine the wall clock also counts the time other processes had the core, which is the
        flight's deadline's business (the Pilot holds a late tick), not a property of the file."""
        rng = np.random.default_rng(1)
        probes = rng.uniform(-1.0, 1.0, (PROBE_TIMING_CALLS, self._size)).astype(np.float32)
        for _ in range(PROBE_TIMING_ROUNDS):
            took: list[float] = []
            over = 0
            for obs in probes:
                t0 = time.thread_time()
                self.act(obs)
                took.append(time.thread_time() - t0)
                if budget_s is not None and took[-1] > budget_s:
                    over += 1
                    if over >= 2:   # 2 of 50 over: this round's p99 is over whatever the rest take
                        break
            p99 = float(np.percentile(took, 99))
            if self.inference_p99_s is None or p99 < self.inference_p99_s:
                self.inference_p99_s, self.inference_probes = p99, len(took)
            if budget_s is None or self.inference_p99_s <= budget_s:
                return

    def _extract_layers(self) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """(weight, bias) of each Linear, if the parameters look like the metadata's MLP."""
        try:
            params = [(name, p.detach().cpu().numpy().astype(np.float32)) for name, p in self._module.named_parameters()]
        except Exception:  # noqa: BLE001
            return None
        weights = [p for n, p in params if n.endswith("weight")]
        biases = [p for n, p in params if n.endswith("bias")]
        sizes = [self._size, *self.metadata.hidden_sizes, self.metadata.action_size]
        if len(weights) != len(sizes) - 1 or len(biases) != len(weights):
            return None
        out = []
        for (w, b), n_in, n_out in zip(zip(weights, biases), sizes[:-1], sizes[1:]):
            if w.shape != (n_out, n_in) or b.shape != (n_out,):
                return None
            out.append((np.ascontiguousarray(w), np.ascontiguousarray(b)))
        return out

    def __repr__(self) -> str:
        t = self.metadata.training
        return (f"LoadedPolicy({self.path.name}: {t.algorithm}, {t.steps} steps, seed {t.seed}, "
                f"scale {self.metadata.action_scale_m} m, {self.metadata.control_rate_hz:g} Hz"
                + (f", action filter {self.metadata.action_filter_tau_s:g} s" if self.metadata.action_filter_tau_s else "")
                + (f", pad feedforward {self.metadata.pad_feedforward.gain_s2:g} s^2" if self.metadata.pad_feedforward else "")
                + ")")


def _probe_in_thread(policy: LoadedPolicy, budget_s: float | None, timeout_s: float) -> None:
    """Run the probes in a daemon thread: a graph that never returns cannot hang the command."""
    failure: list[BaseException] = []

    def run() -> None:
        try:
            policy._probe()
            if budget_s is not None:
                policy._time_inference(budget_s)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
            failure.append(exc)

    worker = threading.Thread(target=run, name="policy probes", daemon=True)
    worker.start()
    # a slow model still answers each probe: only a single call longer than timeout_s is refused
    seen, progress_at = -1, time.monotonic()
    while worker.is_alive():
        worker.join(0.05)
        if policy.calls_answered != seen:
            seen, progress_at = policy.calls_answered, time.monotonic()
        elif time.monotonic() - progress_at > timeout_s:
            _stuck_probes.append(worker)
            raise PolicyFileError(f"{policy.path}: the model did not answer a probe inference within "
                                  f"{timeout_s:g} s (does its graph loop for ever?)")
    if failure:
        raise failure[0]


def load_policy(path: str | Path, *, inference_budget_s: float | None = None,
                probe_timeout_s: float = PROBE_TIMEOUT_S) -> LoadedPolicy:
    """Open, check and probe a policy file; raise PolicyFileError saying what is wrong.

    `inference_budget_s`: the flight's controller budget (FlightConfig.controller_budget_s): a
    model whose p99 inference time on the probes exceeds it is refused with the measured figure."""
    path = Path(path)
    if not path.exists() and str(path) in SHIPPED_POLICIES:
        path = SHIPPED_POLICIES[str(path)]
    src = str(path)
    if not path.exists():
        raise PolicyFileError(f"no policy file at {src} (the shipped ones by name: {', '.join(SHIPPED_POLICIES)})")
    if not path.is_file():
        raise PolicyFileError(f"{src} is not a file")
    try:
        kind = _archive_kind(path)
    except OSError as exc:
        raise PolicyFileError(f"cannot read policy file {src}: {exc.strerror or exc}") from None
    except zipfile.BadZipFile:
        kind = "other"
    if kind == "pickle":
        raise PolicyFileError(f"{src} is a torch.save() pickle (a state_dict or a pickled module), not a "
                              "TorchScript policy file; lander-hil never unpickles model files. "
                              "Export a policy with `lander-hil export CHECKPOINT model.pt`")
    if kind == "legacy":
        raise PolicyFileError(f"{src} is a Python pickle, not a TorchScript policy file; lander-hil never "
                              "unpickles model files. Export with `lander-hil export CHECKPOINT model.pt`")
    if kind == "sb3":
        raise PolicyFileError(f"{src} is a stable-baselines3 checkpoint, not a policy file; "
                              f"export it with `lander-hil export {src} model.pt`")
    if kind != "torchscript":
        raise PolicyFileError(f"{src} is not a TorchScript policy file (not a TorchScript archive: "
                              "truncated, corrupt or another format)")
    import torch

    extra = {METADATA_NAME: ""}
    try:
        with _quiet_torchscript_deprecation():
            module = torch.jit.load(src, map_location="cpu", _extra_files=extra)
    except Exception as exc:  # noqa: BLE001 - torch raises RuntimeError and friends for corrupt archives
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PolicyFileError(f"{src}: TorchScript archive cannot be loaded (corrupt?): {first}") from None
    text = extra[METADATA_NAME]
    if not text:
        raise PolicyFileError(f"{src}: TorchScript file without lander-hil metadata "
                              f"(extra/{METADATA_NAME}): its observation, action scale and control rate are "
                              "unknown, so it cannot fly. Export policies with `lander-hil export`")
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    meta = PolicyMetadata.from_json(text, src)
    check_compatible(meta, src)
    module.eval()
    policy = LoadedPolicy(module, meta, path)
    _probe_in_thread(policy, inference_budget_s, probe_timeout_s)
    p99 = policy.inference_p99_s
    if inference_budget_s is not None and p99 is not None and p99 > inference_budget_s:
        raise PolicyFileError(f"{src}: the model takes {p99 * 1e3:.1f} ms of CPU per inference (p99 of "
                              f"{policy.inference_probes} timed probes), over the controller budget of "
                              f"{inference_budget_s * 1e3:.1f} ms a tick (safety.controller_budget_s); it would "
                              "hold the drone instead of flying it")
    return policy


def metadata_of(path: str | Path) -> Mapping[str, Any]:
    """The raw metadata document of a policy file (for `lander-hil export --show` and logs)."""
    policy = load_policy(path)
    return json.loads(policy.metadata.to_json())
