"""Training the landing policy with stable-baselines3: TD3 (the paper's), SAC or PPO.

A run lives in one folder (``runs/NAME``)::

    run.json                 algorithm, command, seed, env settings, hyperparameters (export reads it)
    latest.zip               the newest checkpoint (resume point); checkpoints/step_N.zip older ones
    best.zip                 the checkpoint with the best periodic evaluation so far
    vecnormalize.pkl         PPO's reward-normalisation statistics (training only, our own pickle)
    replay_buffer.pkl        TD3/SAC replay buffer, saved with each checkpoint (resume)
    learning_curve.csv       periodic evaluation: steps, wall time, per-scenario success and precision
    progress.csv             steps, steps/s, recent episode return / success, every few seconds
    monitor/                 SB3 Monitor files: one line per training episode

Budget (measured on the shared 2-core machine): the env alone runs ~1,100 steps/s in one process
(`python tools/bench_policy.py --env-steps 3000`, 45x real time at 25 Hz); SB3 TD3 with the
paper's settings is update-bound at 20-80 steps/s (5M steps: 17-70 h); PPO with 4 env processes
trains at 300-650 steps/s and landed in 100 % of evaluation trials after 250k steps (~10 min), so
PPO is the default here and TD3 keeps the paper's settings for whoever has the time (or a GPU).

Why the PPO settings: the actor is the paper's network (exported); the critic is smaller
(256-256) because it is never exported and its size costs update time; 5 epochs over 2048-sample
rollouts; the reward is normalised (VecNormalize, reward only: the observation is already the
paper's normalised one, and must stay exactly that for the exported policy); initial action
std 0.37 (log std -1), i.e. setpoint noise of about +-0.18 m at the 0.5 m action scale; discount
0.995 per 40 ms step (a 8 s horizon): at 0.99 a second's delay costs 22 % of the landing bonus, and
the first runs landed in 2 s but 2-5 cm off the centre, less precisely than the tracker, which
takes 3.5 s.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import platform
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lander_hil.policy.env import EnvConfig, LanderEnv
from lander_hil.provenance import file_sha256

log = logging.getLogger("lander_hil.train")

ALGORITHMS = ("td3", "sac", "ppo")
#: The paper's network (actor); critics use it too for TD3/SAC as in the paper.
PAPER_NET = [512, 512, 256, 128]


@dataclass
class TrainConfig:
    """One training run (what `lander-hil train` parses)."""

    algo: str = "ppo"
    steps: int = 10_000_000
    envs: int = 4
    seed: int = 0
    out: Path = Path("runs/ppo")
    resume: bool = False
    init_from: Path | None = None     # start a new run from these weights (fine-tuning): SB3 zip or model.pt
    #: Train the critic only (the actor and its action noise are held): the value warm-up after
    #: initialising the actor from a policy file, whose critic is gone.
    freeze_actor: bool = False
    #: PPO's reward-normaliser statistics to start from (the previous stage's vecnormalize.pkl).
    normalizer_from: Path | None = None
    checkpoint_every: int = 200_000
    eval_every: int = 250_000
    eval_episodes: int = 50           # per scenario
    progress_every_s: float = 30.0
    hyper: dict[str, Any] = field(default_factory=dict)   # overrides of the algorithm defaults
    env: EnvConfig = field(default_factory=EnvConfig)
    command: str = ""
    #: After the last step, evaluate once more (same gate as the periodic evaluations) unless an
    #: evaluation just ran at that step, so a run always ends judged (sweeps rank trials by it).
    evaluate_at_end: bool = False
    #: How env worker processes start: None = fork on Linux; "spawn" where forking is unsafe (inside
    #: a Ray worker, whose gRPC threads a fork would copy mid-call).
    vec_env_start_method: str | None = None

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; choose one of {', '.join(ALGORITHMS)}")
        for name in ("steps", "envs", "checkpoint_every", "eval_every", "eval_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)!r}")
        self.out = Path(self.out)


def default_hyperparameters(algo: str, n_envs: int) -> dict[str, Any]:
    """Constructor arguments per algorithm (JSON-able; activation and noise are added at build)."""
    if algo == "td3":
        # the paper: MlpPolicy, lr 1e-4, buffer 1e6, learning starts 100, batch 100, ReLU 512-512-256-128
        return {"learning_rate": 1e-4, "buffer_size": 1_000_000, "learning_starts": 100, "batch_size": 100,
                "gamma": 0.99, "train_freq": 1, "gradient_steps": 1, "action_noise_std": 0.1,
                "net_arch": PAPER_NET}
    if algo == "sac":
        return {"learning_rate": 3e-4, "buffer_size": 1_000_000, "learning_starts": 10_000, "batch_size": 256,
                "gamma": 0.99, "train_freq": 8, "gradient_steps": 2, "net_arch": PAPER_NET}
    return {"learning_rate": 3e-4, "n_steps": max(64, 2048 // n_envs), "batch_size": 256, "n_epochs": 5,
            "gamma": 0.995, "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0, "max_grad_norm": 0.5,
            "log_std_init": -1.0, "net_arch": {"pi": PAPER_NET, "vf": [256, 256]}, "normalize_reward": True,
            # < 1: the entries of earlier frames (a history policy) reach the first layer scaled by it,
            # so that the frames' weights together do not learn n times as fast (policy/input_gain.py)
            "history_input_gain": 1.0,
            # > 1: the firmware's thrust (format 6) reaches the first layer scaled by it, so a column
            # widened from zero learns in a fine-tune's budget (policy/input_gain.py)
            "thrust_input_gain": 1.0}


def _make_env(config: EnvConfig, rank: int, seed: int, monitor_dir: Path | None):
    def thunk():
        import multiprocessing

        from stable_baselines3.common.monitor import Monitor

        if multiprocessing.parent_process() is not None:
            # an env worker process: Ctrl-C reaches the whole process group, and the run stops at its
            # next env step only if its envs are still there to answer (the run closes them after)
            signal.signal(signal.SIGINT, signal.SIG_IGN)

        env = LanderEnv(config)
        env.reset(seed=seed + 1000 * rank)
        filename = str(monitor_dir / f"env{rank}") if monitor_dir is not None else None
        # append: a resumed run keeps the episodes of its earlier sessions
        return Monitor(env, filename=filename, info_keywords=("is_success", "scenario"), override_existing=False)
    return thunk


def _build_vec_env(cfg: TrainConfig, monitor_dir: Path | None):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    thunks = [_make_env(cfg.env, i, cfg.seed, monitor_dir) for i in range(cfg.envs)]
    if cfg.envs == 1:
        return DummyVecEnv(thunks)
    method = cfg.vec_env_start_method or ("fork" if sys.platform.startswith("linux") else "spawn")
    return SubprocVecEnv(thunks, start_method=method)


def _build_model(cfg: TrainConfig, venv, hyper: dict[str, Any]):
    import torch
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    hp = dict(hyper)
    net_arch = hp.pop("net_arch")
    policy_kwargs: dict[str, Any] = {"net_arch": net_arch, "activation_fn": torch.nn.ReLU}
    common = {"seed": cfg.seed, "device": "cpu", "verbose": 0}
    if cfg.algo == "td3":
        std = hp.pop("action_noise_std")
        noise = NormalActionNoise(np.zeros(3), std * np.ones(3))
        return TD3("MlpPolicy", venv, action_noise=noise, policy_kwargs=policy_kwargs, **hp, **common)
    if cfg.algo == "sac":
        return SAC("MlpPolicy", venv, policy_kwargs=policy_kwargs, **hp, **common)
    hp.pop("normalize_reward", None)
    policy_kwargs["log_std_init"] = hp.pop("log_std_init")
    gain = float(hp.pop("history_input_gain", 1.0))
    thrust_gain = float(hp.pop("thrust_input_gain", 1.0))
    if (gain != 1.0 and cfg.env.history_frames > 1) or (thrust_gain != 1.0 and cfg.env.observe_thrust):
        from lander_hil.policy.input_gain import InputGain, input_gains   # (else every gain would be 1)

        policy_kwargs["features_extractor_class"] = InputGain
        policy_kwargs["features_extractor_kwargs"] = {"gains": input_gains(_layout_of(cfg.env), gain, thrust_gain)}
    return PPO("MlpPolicy", venv, policy_kwargs=policy_kwargs, **hp, **common)


def _algo_class(algo: str):
    from stable_baselines3 import PPO, SAC, TD3

    return {"td3": TD3, "sac": SAC, "ppo": PPO}[algo]


# ---------------------------------------------------------------------- evaluation
class SB3Policy:
    """An SB3 model seen as a LoadedPolicy (act + metadata), for the eval runner's PolicyController."""

    def __init__(self, model, env_config: EnvConfig) -> None:
        from types import SimpleNamespace

        self.model = model
        self.metadata = SimpleNamespace(action_scale_m=env_config.action_scale_m,
                                        control_rate_hz=env_config.policy_rate_hz,
                                        action_filter_tau_s=env_config.action_filter_tau_s,
                                        pad_feedforward=env_config.pad_feedforward(),
                                        observation_layout=env_config.input_layout(),
                                        thrust_filter_tau_s=env_config.thrust_filter_tau_s)

    def act(self, observation: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(observation, deterministic=True)
        return np.asarray(action, dtype=np.float64)


def evaluate(model, env_config: EnvConfig, episodes_per_scenario: int, seed: int = 10_000) -> dict[str, dict[str, float]]:
    """The deterministic policy on the shipped scenarios through `lander-hil eval`'s own runner.

    Same episode seeds (`evaluation.runner.episode_seed(seed, scenario, trial)`), rig, Pilot loop
    and judge as `lander-hil eval --controller policy --seed SEED`, so the learning curve's numbers
    are eval numbers (on `episodes_per_scenario` trials).
    """
    from lander_hil.config.flight import load_flight
    from lander_hil.core.controllers import PolicyController
    from lander_hil.evaluation.judge import WorldFacts, judge_episode
    from lander_hil.evaluation.runner import episode_seed, run_episode_in_rig
    from lander_hil.sim.rig import SimRig

    policy = SB3Policy(model, env_config)
    out: dict[str, dict[str, float]] = {}
    from lander_hil.config.drone import with_drone

    for scenario in dict.fromkeys(env_config.scenarios):   # a repeated one (weighting) once
        flight = with_drone(load_flight(scenario), env_config.drone)
        wins, precisions = 0, []
        for trial in range(episodes_per_scenario):
            rig = SimRig(flight, episode_seed(seed, scenario, trial), airborne_start=True)
            try:
                run = run_episode_in_rig(rig, flight, PolicyController(policy))
                result = judge_episode(run.trace, WorldFacts(rig.world.pad_half_size_m, flight.episode_s))
            finally:
                rig.close()
            if result.success:
                wins += 1
                precisions.append(result.precision_m)
        out[scenario] = {"success_rate": wins / episodes_per_scenario,
                         "precision_mean_m": float(np.mean(precisions)) if precisions else math.nan}
    return out


# ---------------------------------------------------------------------- the run
class _RunCallback:
    """Progress lines, checkpoints, periodic evaluation, best model (an SB3 BaseCallback inside)."""

    def __new__(cls, cfg: TrainConfig, venv, started_steps: int, planned_steps: int | None = None,
                stop: "_DeferredStop | None" = None):
        total = planned_steps if planned_steps is not None else cfg.steps
        from stable_baselines3.common.callbacks import BaseCallback

        class Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.t0 = time.monotonic()
                self.steps0 = started_steps
                self.last_print = self.t0
                self.last_print_steps = started_steps
                self.next_ckpt = (started_steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                self.next_eval = (started_steps // cfg.eval_every + 1) * cfg.eval_every
                self.best = _read_best(cfg.out)
                self.last_evaluated_steps: int | None = None

            def _on_step(self) -> bool:
                if stop is not None and stop.requested:
                    return False              # learn() returns here, between two env steps
                n = self.num_timesteps
                now = time.monotonic()
                if now - self.last_print >= cfg.progress_every_s:
                    rate = (n - self.last_print_steps) / (now - self.last_print)
                    self.last_print, self.last_print_steps = now, n
                    buf = list(self.model.ep_info_buffer)
                    ret = float(np.mean([e["r"] for e in buf])) if buf else math.nan
                    succ = float(np.mean([float(e.get("is_success", 0.0)) for e in buf])) if buf else math.nan
                    eta_s = max(0, total - n) / rate if rate > 0 else math.inf
                    log.info("step %d/%d  %.0f steps/s  recent return %.1f  success %.0f%%  ETA %s",
                             n, total, rate, ret, 100 * succ, format_duration(eta_s))
                    _append_csv(cfg.out / "progress.csv",
                                {"steps": n, "wall_s": round(now - self.t0, 1), "steps_per_s": round(rate, 1),
                                 "return_recent": round(ret, 3), "success_recent": round(succ, 3)})
                if n >= self.next_ckpt:
                    self.next_ckpt += cfg.checkpoint_every
                    save_checkpoint(self.model, cfg, venv, tag=f"step_{n}")
                if n >= self.next_eval:
                    self.next_eval += cfg.eval_every
                    self._evaluate(n, now)
                return True

            def _evaluate(self, n: int, now: float) -> None:
                self.last_evaluated_steps = n
                t = time.monotonic()
                res = evaluate(self.model, cfg.env, cfg.eval_episodes)
                row: dict[str, Any] = {"steps": n, "wall_s": round(now - self.t0, 1)}
                for s, m in res.items():
                    row[f"{s}_success"] = m["success_rate"]
                    row[f"{s}_precision_m"] = None if math.isnan(m["precision_mean_m"]) else round(m["precision_mean_m"], 4)
                succ, neg_prec = gate_score(res)
                row["mean_success"] = round(succ, 3)
                row["trials_per_scenario"] = cfg.eval_episodes
                _append_csv(cfg.out / "learning_curve.csv", row)
                log.info("eval at %d steps (%.0f s): %s", n, time.monotonic() - t,
                         ", ".join(f"{s} {100 * m['success_rate']:.0f}%" +
                                   (f" {m['precision_mean_m']:.3f} m" if not math.isnan(m['precision_mean_m']) else "")
                                   for s, m in res.items()))
                score = (succ, neg_prec)
                if self.best is None or score > tuple(self.best):
                    self.best = list(score)
                    self.model.save(cfg.out / "best.zip")
                    (cfg.out / "best.json").write_text(json.dumps({"steps": n, "score": self.best, "eval": res}, indent=2))
                    log.info("new best policy at %d steps -> %s", n, cfg.out / "best.zip")

        return Callback()


def gate_score(res: dict[str, dict[str, float]]) -> tuple[float, float]:
    """How evaluations rank checkpoints (best.zip) and sweep trials: mean success over the
    scenarios first, then minus the mean of their precisions (m; -inf when nothing landed)."""
    succ = float(np.mean([m["success_rate"] for m in res.values()]))
    prec = [m["precision_mean_m"] for m in res.values() if not math.isnan(m["precision_mean_m"])]
    return succ, (-float(np.mean(prec)) if prec else -math.inf)


def _read_best(out: Path) -> list[float] | None:
    try:
        return json.loads((out / "best.json").read_text())["score"]
    except (OSError, ValueError, KeyError):
        return None


def _append_csv(path: Path, row: dict[str, Any]) -> None:
    """Append a row; if it brings new columns (a resumed run with other settings), rewrite the header."""
    rows: list[dict[str, Any]] = []
    fields = list(row)
    if path.exists():
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            old_fields = list(reader.fieldnames or [])
            if set(fields) - set(old_fields):
                rows = list(reader)
                fields = old_fields + [f for f in fields if f not in old_fields]
            else:
                fields = old_fields
    if rows or not path.exists():
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
    with open(path, "a", newline="") as fh:
        csv.DictWriter(fh, fieldnames=fields).writerow(row)


def save_checkpoint(model, cfg: TrainConfig, venv, tag: str | None = None) -> Path:
    """latest.zip (+ normaliser, replay buffer), and checkpoints/<tag>.zip if tagged; atomic."""
    out = cfg.out
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    tmp = out / "latest.tmp.zip"
    model.save(tmp)
    os.replace(tmp, out / "latest.zip")
    if tag:
        model.save(out / "checkpoints" / f"{tag}.zip")
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(venv, VecNormalize):
        venv.save(str(out / "vecnormalize.pkl"))
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        model.save_replay_buffer(out / "replay_buffer.pkl")
    return out / "latest.zip"


def _git_state() -> str:
    """The checkout's commit (and '+dirty' with local changes), so a run can be reproduced; '' outside git."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "lander_hil"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return head + ("+dirty" if dirty else "")


def _check_init_from(cfg: TrainConfig) -> dict[str, Any]:
    """The checkpoint to fine-tune from: same algorithm, and what it was (steps, its run's command)."""
    from lander_hil.policy.export import find_run_file, network_from_checkpoint

    path = Path(cfg.init_from)  # type: ignore[arg-type]
    # the bytes' digest too: a recipe resumed after its starting file moved (a renamed shipped policy,
    # a worktree gone) still knows which weights its stages started from
    digest = file_sha256(path)
    if path.suffix == ".pt":
        return _check_policy_file(cfg, path) | {"sha256": digest}
    _, facts = network_from_checkpoint(path)
    if facts["algorithm"] != cfg.algo:
        raise ValueError(f"--init-from {path} holds a {facts['algorithm']} policy, not {cfg.algo}")
    info: dict[str, Any] = {"checkpoint": str(path), "sha256": digest, "steps": facts["steps"]}
    rf = find_run_file(path)
    if rf is not None:
        old = json.loads(rf.read_text())
        info["command"] = old.get("command")
        info["code"] = old.get("code", "")
        if old.get("init_from"):
            info["from"] = old["init_from"]                               # the whole chain of fine-tunes
        info["steps"] += int(old.get("init_from", {}).get("steps", 0))
    return info


def _check_policy_file(cfg: TrainConfig, path: Path) -> dict[str, Any]:
    """A model.pt to initialise a PPO actor from: same network shape, PPO's clipped output."""
    from lander_hil.policy.model_file import load_policy

    policy = load_policy(path)
    meta = policy.metadata
    if cfg.algo != "ppo" or meta.output_bound != "clip":
        raise ValueError(f"--init-from {path}: a policy file initialises a PPO actor only (this one has a "
                         f"{meta.output_bound} output, trained by {meta.training.algorithm}; asked for {cfg.algo})")
    if abs(meta.action_scale_m - cfg.env.action_scale_m) > 1e-9 or abs(meta.control_rate_hz - cfg.env.policy_rate_hz) > 1e-9:
        raise ValueError(f"--init-from {path}: trained at action scale {meta.action_scale_m} m and "
                         f"{meta.control_rate_hz} Hz, this run uses {cfg.env.action_scale_m} m and {cfg.env.policy_rate_hz} Hz")
    return {"checkpoint": str(path), "policy_file": True, "steps": meta.training.steps,
            "command": meta.training.command, "hidden_sizes": list(meta.hidden_sizes)}


def _load_actor_from_policy_file(model, path: Path, layout: tuple[str, ...]) -> None:
    """Copy a policy file's MLP into a PPO actor (mlp_extractor.policy_net + action_net); the
    critic stays freshly initialised (warm it up with `freeze_actor`)."""
    import torch

    from lander_hil.policy.model_file import _quiet_torchscript_deprecation

    with _quiet_torchscript_deprecation():
        module = torch.jit.load(str(path), map_location="cpu")
    src = [(p[0], p[1]) for p in zip(*[iter(list(module.parameters()))] * 2)]  # (weight, bias) in order
    pol = model.policy
    dst = [m for m in pol.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)] + [pol.action_net]
    shapes_ok = len(src) == len(dst) and all(
        tuple(w.shape) == tuple(d.weight.shape) or (i == 0 and _widens(tuple(w.shape), tuple(d.weight.shape), layout))
        for i, ((w, _), d) in enumerate(zip(src, dst)))
    if not shapes_ok:
        raise ValueError(f"--init-from {path}: its network ({[tuple(w.shape) for w, _ in src]}) does not match "
                         f"the PPO actor ({[tuple(d.weight.shape) for d in dst]})")
    gains = _gains_of(pol.state_dict(), dst[0].weight.shape[1])
    with torch.no_grad():
        for i, ((w, b), d) in enumerate(zip(src, dst)):
            # a policy file reads the raw observation: the first layer of a run with input gains reads
            # it scaled, so its weights are the file's divided by the gains (zero columns stay zero)
            d.weight.copy_(_widened(w, d.weight) / gains if i == 0 else w)
            d.bias.copy_(b)


def _gains_of(state, width: int):
    """The input gains of a PPO policy's state dict (all ones without an InputGain extractor)."""
    import torch

    from lander_hil.policy.input_gain import GAINS_KEY

    gains = state.get(GAINS_KEY)
    return torch.ones(width) if gains is None else gains.detach().clone().float()


#: First-layer weights of SB3's PPO MLP policy (actor and critic): the only tensors whose shape
#: follows the observation's.  Not TD3's or SAC's: their critics read [observation, action], where new
#: observation columns would not go at the end; such a checkpoint is refused by shape.
_INPUT_LAYERS = ("mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight")


def _layout_of(env: EnvConfig) -> tuple[str, ...]:
    return env.input_layout()


def _widens(old: tuple[int, ...], new: tuple[int, ...], layout: tuple[str, ...]) -> bool:
    """Whether a first-layer weight of shape `old` fits into `new` by zero columns appended (new
    inputs): the inputs it read must be the first ones of this run's `layout` (the paper's 15 start
    every layout; an 18-input policy's offset starts only a layout that observes the offset)."""
    from lander_hil.core.observation import HISTORY_FRAMES_MAX, policy_input_layout

    if not (len(old) == len(new) == 2 and old[0] == new[0] and old[1] < new[1] == len(layout)):
        return False
    known = (policy_input_layout(o, k, th) for o in (False, True) for th in (False, True)
             for k in range(1, HISTORY_FRAMES_MAX + 1))
    return any(len(k) == old[1] and tuple(layout[:old[1]]) == k for k in known)


def _widened(weight, like):
    """`weight` with zero columns appended to `like`'s width: the new inputs start without any effect,
    so the widened network computes exactly what the checkpoint's did."""
    import torch

    if tuple(weight.shape) == tuple(like.shape):
        return weight
    out = torch.zeros_like(like)
    out[:, :weight.shape[1]] = weight
    return out


def _set_parameters(model, path: Path, layout: tuple[str, ...]) -> bool:
    """Load a checkpoint's weights into `model`; a checkpoint that observed fewer inputs (the paper's
    15, for an 18-input run) has its first layers widened with zero weights (`_widened`).  Returns
    whether it was widened (then the optimiser starts afresh: its moments have the old shapes)."""
    import torch
    from stable_baselines3.common.save_util import load_from_zip_file

    from lander_hil.policy.input_gain import GAINS_KEY

    _, params, _ = load_from_zip_file(str(path), device="cpu")
    state = params["policy"]
    own = model.policy.state_dict()
    width = own[_INPUT_LAYERS[0]].shape[1]
    src_gains = _gains_of(state, state[_INPUT_LAYERS[0]].shape[1])
    # what the source's first-layer columns are multiplied by so that W_own x g_own = W_src x g_src
    scale = torch.ones(width)
    scale[:src_gains.shape[0]] = src_gains / _gains_of(own, width)[:src_gains.shape[0]]
    regained = (GAINS_KEY in state) != (GAINS_KEY in own) or not bool(torch.all(scale == 1.0))
    widened = False
    for key, tensor in list(state.items()):
        if key.endswith("features_extractor.gains"):
            continue                                   # this run's own gains, set below
        if key in own and tuple(own[key].shape) != tuple(tensor.shape):
            if key in _INPUT_LAYERS:
                if _widens(tuple(tensor.shape), tuple(own[key].shape), layout):
                    state[key] = _widened(tensor, own[key])
                    widened = True
                    continue
            raise ValueError(f"--init-from {path}: {key} has shape {tuple(tensor.shape)}, this run's network "
                             f"{tuple(own[key].shape)} (another network or observation)")
    if not widened and not regained:
        model.set_parameters(params, exact_match=True, device="cpu")   # the optimiser's state too
        return False
    if regained:   # the same function of the raw observation
        for key in _INPUT_LAYERS:
            state[key] = state[key] * scale
    for key in [k for k in state if k.endswith("features_extractor.gains")]:
        del state[key]
    for key in [k for k in own if k.endswith("features_extractor.gains")]:
        state[key] = own[key]
    model.policy.load_state_dict(state, strict=True)
    return True


def _freeze_actor(model) -> None:
    """Hold the PPO actor and its log std: only the critic learns (Adam skips grad-less tensors)."""
    pol = model.policy
    for p in list(pol.mlp_extractor.policy_net.parameters()) + list(pol.action_net.parameters()) + [pol.log_std]:
        p.requires_grad_(False)


def _write_run_file(cfg: TrainConfig, hyper: dict[str, Any], init_info: dict[str, Any] | None = None) -> None:
    import stable_baselines3
    import torch

    env = cfg.env.as_dict()
    doc = {"algorithm": cfg.algo, "command": cfg.command, "seed": cfg.seed, "steps_target": cfg.steps,
           "envs": cfg.envs, "hyperparameters": hyper, "env": env, "randomisation": cfg.env.randomisation(),
           "freeze_actor": cfg.freeze_actor,
           **({"init_from": init_info} if init_info else {}),
           "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "code": _git_state(),
           "versions": {"python": platform.python_version(), "torch": torch.__version__,
                        "stable_baselines3": stable_baselines3.__version__}}
    path = cfg.out / "run.json"
    if path.exists():  # a resume: the run keeps its original command; each resume is listed
        old = json.loads(path.read_text())
        doc["resumed"] = old.get("resumed", []) + [{"at": doc["started"], "command": cfg.command,
                                                     "steps_target": cfg.steps}]
        doc["started"] = old.get("started", doc["started"])
        doc["command"] = old.get("command", cfg.command)
        if "init_from" in old:
            doc["init_from"] = old["init_from"]
    path.write_text(json.dumps(doc, indent=2, default=str))


def _reward_normaliser_from(path: Path, venv, gamma: float):
    """The previous stage's reward normaliser around `venv` (training on); where that stage observed
    another number of inputs, a fresh wrapper that keeps its reward statistics (only rewards are
    normalised here)."""
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    with open(path, "rb") as fh:
        old = pickle.load(fh)
    if old.observation_space.shape == venv.observation_space.shape:
        norm = VecNormalize.load(str(path), venv)
    else:
        norm = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=gamma)
        norm.ret_rms = old.ret_rms
    norm.training = True
    return norm


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) a training run; return the path of latest.zip."""
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)   # a shared 2-core machine: one thread trains, the env workers use the rest
    out = cfg.out
    latest = out / "latest.zip"
    if latest.exists() and not cfg.resume:
        raise FileExistsError(f"{out} already holds a run (latest.zip); pass --resume to continue it, "
                              "or choose another --out")
    if cfg.resume and not latest.exists():
        raise FileNotFoundError(f"--resume: no {latest} to resume from")
    if cfg.init_from is not None and cfg.resume:
        raise ValueError("--init-from starts a new run; --resume continues one: use one of them")
    init_info = _check_init_from(cfg) if cfg.init_from is not None else None
    out.mkdir(parents=True, exist_ok=True)
    lock = _lock_run_folder(out)  # noqa: F841 - held (open) until this function returns
    (out / "monitor").mkdir(exist_ok=True)
    hyper = default_hyperparameters(cfg.algo, cfg.envs)
    unknown = set(cfg.hyper) - set(hyper)
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) for {cfg.algo}: {sorted(unknown)}; known: {sorted(hyper)}")
    hyper.update(cfg.hyper)
    if cfg.algo == "ppo":
        from lander_hil.policy.input_gain import input_gains

        input_gains(_layout_of(cfg.env), hyper["history_input_gain"],   # refused before run.json is written
                    hyper.get("thrust_input_gain", 1.0))
    if cfg.resume:
        old = json.loads((out / "run.json").read_text())
        if old.get("algorithm") != cfg.algo:
            raise ValueError(f"{out} was trained with {old.get('algorithm')}, not {cfg.algo}")
        hyper = old["hyperparameters"]
        cfg.env = _env_from(old["env"])
    _write_run_file(cfg, hyper, init_info)
    monitor_dir = out / "monitor"
    venv = _build_vec_env(cfg, monitor_dir)
    if cfg.algo == "ppo" and hyper.get("normalize_reward"):
        if cfg.resume and (out / "vecnormalize.pkl").exists():
            venv = VecNormalize.load(str(out / "vecnormalize.pkl"), venv)
        elif cfg.normalizer_from is not None and Path(cfg.normalizer_from).exists():
            venv = _reward_normaliser_from(Path(cfg.normalizer_from), venv, hyper["gamma"])
        else:
            venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=hyper["gamma"])
    if cfg.resume:
        model = _algo_class(cfg.algo).load(latest, env=venv, device="cpu")
        if (out / "replay_buffer.pkl").exists() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(out / "replay_buffer.pkl")
        log.info("resuming %s at %d steps from %s", cfg.algo, model.num_timesteps, latest)
    else:
        model = _build_model(cfg, venv, hyper)
        if cfg.init_from is not None and init_info.get("policy_file"):
            _load_actor_from_policy_file(model, Path(cfg.init_from), _layout_of(cfg.env))
            log.info("actor initialised from the policy file %s (%d steps); the critic is new",
                     cfg.init_from, init_info["steps"])
        elif cfg.init_from is not None:
            widened = _set_parameters(model, Path(cfg.init_from), _layout_of(cfg.env))
            log.info("initialised from %s (%d steps)%s", cfg.init_from, init_info["steps"],
                     "; it observed fewer inputs: the new ones start with zero weights, the optimiser afresh"
                     if widened else "")
    if cfg.freeze_actor:
        if cfg.algo != "ppo":
            raise ValueError("freeze_actor (the value warm-up) is for PPO only")
        _freeze_actor(model)
        log.info("actor held: this stage trains the critic only (value warm-up)")
    done = int(model.num_timesteps)
    remaining = cfg.steps - done
    unit = steps_per_iteration(cfg.algo, hyper, cfg.envs)
    planned = done + math.ceil(remaining / unit) * unit if remaining > 0 else done
    if planned != cfg.steps and remaining > 0:
        log.info("%s collects %d env steps per iteration (%s): --steps %d runs to %d steps",
                 cfg.algo, unit, _iteration_words(cfg.algo, hyper, cfg.envs), cfg.steps, planned)
    stop = _DeferredStop()
    callback = _RunCallback(cfg, venv, done, planned, stop)
    previous_handlers = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    t_start = time.monotonic()
    try:
        if remaining > 0:
            log.info("training %s for %d more steps (%s) into %s", cfg.algo, planned - done,
                     _plural(cfg.envs, "env"), out)
            model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=False,
                        progress_bar=False)
        else:
            log.info("%s already has %d >= %d steps: nothing to train", out, done, cfg.steps)
        if stop.requested:
            raise KeyboardInterrupt
        if cfg.evaluate_at_end and remaining > 0 and callback.last_evaluated_steps != model.num_timesteps:
            callback._evaluate(int(model.num_timesteps), time.monotonic())
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted at %d steps: saving a checkpoint to resume from", model.num_timesteps)
    else:
        interrupted = False
    finally:
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
        path = save_checkpoint(model, cfg, venv)
        log.info("saved %s at %d steps; continue with --resume", path, model.num_timesteps)
    _close_envs(venv, interrupted)
    wall = time.monotonic() - t_start
    trained = int(model.num_timesteps) - done
    best = _read_best(out)
    log.info("%s: %d steps this run in %s (%.0f steps/s), %d in all%s; best evaluated policy: %s",
             "interrupted" if interrupted else "done", trained, format_duration(wall),
             trained / wall if wall > 0 else 0.0, int(model.num_timesteps),
             "" if interrupted else f" (target {cfg.steps})",
             f"{out / 'best.zip'} (score {best})" if best is not None else "none yet (no evaluation ran)")
    return path


def steps_per_iteration(algo: str, hyper: dict[str, Any], envs: int) -> int:
    """Env steps one learn() iteration collects: learn() only stops between iterations, so a run
    ends on a multiple of this (PPO: n_steps per env; TD3/SAC: train_freq per env)."""
    if algo == "ppo":
        return int(hyper["n_steps"]) * envs
    freq = hyper.get("train_freq", 1)
    return (int(freq[0]) if isinstance(freq, (list, tuple)) else int(freq)) * envs


def _iteration_words(algo: str, hyper: dict[str, Any], envs: int) -> str:
    per = hyper["n_steps"] if algo == "ppo" else hyper.get("train_freq", 1)
    return f"{per} per env x {_plural(envs, 'env')}"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def format_duration(seconds: float) -> str:
    """'45 s', '12.5 min', '3.2 h' (unknown: '?')."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _close_envs(venv, interrupted: bool) -> None:
    """Close the env workers.  After an interrupt the pipes may be mid-exchange (a close() would then
    wait for answers that never come), so the worker processes are terminated instead."""
    inner = venv.venv if hasattr(venv, "venv") else venv       # under VecNormalize
    processes = getattr(inner, "processes", None)
    if interrupted and processes:
        for proc in processes:
            proc.terminate()
        for proc in processes:
            proc.join(timeout=5)
        inner.closed = True
        return
    try:
        venv.close()
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass  # env workers already gone


def _lock_run_folder(out: Path):
    """An exclusive lock on out/.lock: two processes training into one folder would overwrite each
    other's checkpoints.  Released when the returned file object is closed (or the process dies)."""
    import fcntl

    fh = open(out / ".lock", "a+")
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        raise FileExistsError(f"{out} is being trained by {holder}; stop it first (kill -INT PID saves a "
                              "checkpoint), then --resume") from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}\n")
    fh.flush()
    return fh


class _DeferredStop:
    """Ctrl-C (SIGINT, also how Ray cancels a sweep's trial) and `kill PID` (SIGTERM) stop a run at
    its next env step, where its state is whole, and a checkpoint is saved before it exits.  Raised
    at once, an interrupt could land inside a gradient update and save an optimiser whose state is
    half made (Adam's moments), which no resume can load.  A second signal stops at once.  (A
    process started in the background by a non-interactive shell ignores SIGINT: use plain `kill`.)"""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        log.warning("stop asked for (signal %d): stopping at the next env step, then saving a checkpoint; "
                    "send it again to stop at once", signum)


def _env_from(doc: dict[str, Any]) -> EnvConfig:
    """EnvConfig of a run.json; settings added since that run was started keep their old behaviour."""
    doc = dict(doc)
    doc.setdefault("start_offset_m", 0.0)          # before the randomised hand-over
    for key in ("scenarios", "mocap_noise_m", "mocap_latency_s", "mocap_drop_probability", "start_manoeuvre_s",
                "motor_tau_s", "rotor_drag_factor", "battery_sag"):
        if doc.get(key) is not None:
            doc[key] = tuple(doc[key])
    doc["reward"] = _reward_from(doc["reward"])
    return EnvConfig(**doc)


def _reward_from(doc: dict[str, Any]):
    """RewardParams of a run.json; a run from before the exponential landing bonus keeps its linear one."""
    from lander_hil.policy.reward import RewardParams

    doc = dict(doc)
    doc.setdefault("landing_bonus_shape", "linear")
    return RewardParams(**doc)
